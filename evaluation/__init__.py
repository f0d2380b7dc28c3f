"""Evaluation, arranged by job: the command line, the sparse benchmark, dense trials, LDD, experiments, studies.

Shared pieces at this level: :mod:`evaluation.cli` (the ``mapfilter`` command
line) with one module per command in :mod:`evaluation.commands`,
:mod:`evaluation.exits` (the one exit path), :mod:`evaluation.arguments` (checked
argument types, settings as flags), :mod:`evaluation.outputs` (outputs planned
before the work), :mod:`evaluation.parallel` (the Runner: processes or Dask),
:mod:`evaluation.sensors` (models by name), :mod:`evaluation.simulate` (virtual
users through the models) and :mod:`evaluation.calibration` (shipped fits, the
leakage rule). The rooms: :mod:`evaluation.routes`, :mod:`evaluation.dense`,
:mod:`evaluation.ldd`, :mod:`evaluation.experiments`, :mod:`evaluation.studies`,
:mod:`evaluation.benchmarks`.
"""
