"""Routes spread over workers for ``evaluate`` and ``trial`` (``--scheduler``): the same results as the local run.

Both commands localise routes that do not depend on one another, so the
routes are cut into chunks and each chunk runs on a worker of a
``dask.distributed`` cluster through :class:`evaluation.experiments.runner.Runner`
(the one fan-out of the project; ``experiment`` uses it too):

* :func:`run_method` — a method of :mod:`evaluation.methods` on chunks of an
  :class:`~evaluation.methods.EvaluationTask`'s routes, concatenated in route
  order. Every method localises each route on its own; the particle filter's
  counter-based generator is keyed by the route's index in the whole task
  (``options["first_route"]``), so a chunk draws what the whole batch would.
* :func:`localise_all` — :func:`evaluation.trial.localise_sequence` over the
  trial's sequences with the filter shipped once to every worker (a filter
  restarts from its prior and its seed for every sequence).

Without a scheduler both run here, exactly as before.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from evaluation.methods import EvaluationTask, MethodOutput, get_method
from evaluation.trial import TrialRun, TrialSequence, localise_sequence

#: chunks per worker: small enough to balance uneven routes, large enough that shipping the task stays cheap
CHUNKS_PER_WORKER = 4


def chunk_slices(n: int, n_chunks: int) -> list[slice]:
    """``n`` items in ``n_chunks`` contiguous slices of near-equal size (fewer when ``n`` is small)."""
    n_chunks = max(1, min(int(n_chunks), n))
    edges = np.linspace(0, n, n_chunks + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in itertools.pairwise(edges) if b > a]


def task_chunk(task: EvaluationTask, rows: slice) -> EvaluationTask:
    """The routes ``rows`` of ``task`` (observations and measurements sliced through their models)."""
    obs = None
    if task.observed is not None:
        models = task.observation_models or [None] * len(task.observed)
        obs = [np.asarray(b)[rows] if m is None else m.select(b, rows) for m, b in zip(models, task.observed)]
    between = [m.select(b, rows) for m, b in zip(task.transition_models, task.between)]
    options = {**task.options, "first_route": int(rows.start) + int(task.options.get("first_route", 0))}
    return dataclasses.replace(task, routes=task.routes[rows], turns=task.turns[rows], observed=obs,
                               between=between, options=options)


def _method_chunk(task: EvaluationTask, method: str) -> tuple[MethodOutput, str]:
    """Run ``method`` on one chunk; its printout (the calibration line) comes back to be shown once."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        result = get_method(method)(task)
    return result, out.getvalue()


def _merge_extra(extras: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One ``extra`` for the whole task: values every chunk agrees on, counts summed (e.g. reinitialised steps)."""
    merged: dict[str, Any] = {}
    for key in extras[0]:
        values = [e.get(key) for e in extras]
        if all(v == values[0] for v in values):
            merged[key] = values[0]
        elif all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in values):
            merged[key] = int(sum(values))
        else:
            merged[key] = values
    return merged


def run_method(task: EvaluationTask, method: str, runner: Any) -> MethodOutput:
    """``get_method(method)(task)`` with the routes spread over ``runner``'s workers (the same output).

    ``seconds`` is the sum over the chunks (the work, not the wall time).
    """
    n_routes = task.routes.shape[0]
    jobs = [(task_chunk(task, rows), method) for rows in chunk_slices(n_routes, CHUNKS_PER_WORKER * runner.n_workers)]
    results = runner.map(_method_chunk, jobs, desc=f"{method} (routes)")
    outputs = [r for r, _ in results]
    print(results[0][1], end="")
    best = None
    if outputs[0].best_routes is not None:
        best = np.concatenate([o.best_routes for o in outputs])
    return MethodOutput(estimates=np.concatenate([o.estimates for o in outputs]), best_routes=best,
                        seconds=float(sum(o.seconds for o in outputs)), extra=_merge_extra([o.extra for o in outputs]))


def _localise_chunk(filt: Any, sequences: Sequence[TrialSequence], keep: Sequence[int],
                    mode_radius_m: float) -> list[TrialRun]:
    own = filt.copy()  # the worker's threads share the filter sent to it: each job steps a belief of its own
    return [localise_sequence(own, s, mode_radius_m, keep_top=k) for s, k in zip(sequences, keep)]


def localise_all(filt: Any, sequences: Sequence[TrialSequence], runner: Any = None, keep_top: int = 0,
                 keep_index: int = 0, mode_radius_m: float = 10.0, progress: bool = True,
                 desc: str = "trial") -> list[TrialRun]:
    """:func:`~evaluation.trial.localise_sequence` over every sequence, here or on ``runner``'s cluster.

    ``keep_top`` states of the posterior are kept per step for the sequence
    ``keep_index`` only (the viewer's route). With a ``runner`` that has a
    scheduler, the filter is sent to every worker once and the sequences go
    in chunks; the runs come back in order, equal to the local ones.
    """
    keep = [keep_top if k == keep_index else 0 for k in range(len(sequences))]
    if runner is None or not runner.distributed:
        from tqdm import tqdm

        return [localise_sequence(filt, s, mode_radius_m, keep_top=k)
                for s, k in zip(tqdm(sequences, desc=desc, unit="route", disable=not progress), keep)]
    shared = runner.share(filt)
    slices = chunk_slices(len(sequences), CHUNKS_PER_WORKER * runner.n_workers)
    jobs = [(shared, list(sequences[s]), keep[s], mode_radius_m) for s in slices]
    return [run for chunk in runner.map(_localise_chunk, jobs, desc=f"{desc} (chunks)") for run in chunk]
