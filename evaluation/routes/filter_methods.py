"""The Bayes filter, particle filter and Viterbi matcher as ``mapfilter evaluate`` methods.

Observation models:

* virtual users (``--map``): the users' own models (``task.observation_models``),
  so a user's model is evaluated exactly like the project's;
* a StreetLearn area, ``bsd:<net>`` → :class:`MixtureModel` (equal weights) of a
  :class:`RawConfusionBSDModel` (per-bit confusion conditioned on the raw map
  measurement) and a plain :class:`ConfusionBSDModel`; ``es:`` / ``mes:`` →
  :class:`EmbeddingModel` with a fitted scale; ``bsd:all`` / ``fused:...`` → one
  model per component. The fits are the ones shipped with the package
  (:mod:`evaluation.calibration`), picked so that none saw the evaluated
  area's panoramas, or fitted on ``options["calibration"]`` (an area folder,
  refused if it shares panoramas with the evaluated one). ``options["q"]``
  forces the plain :class:`BSDModel` and ``options["bsd_model"]`` picks
  ``"mixture"`` (default), ``"raw"`` or ``"confusion"``.

Transitions: the turn codes (:class:`TurnModel`, error ``options["turn_eps"]``,
default 0: hard, as the published search) and the task's other transition
models. Motion is :class:`NoUTurn` (``options["motion"]``). Where the area has
``highway_flags.mat`` the prior excludes highway locations (pedestrians do not
walk on them; the published test routes avoid them), unless
``options["walkable"]`` is False.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.arguments import boolean, existing_dir, float_in, one_of, positive_int, seed
from evaluation.calibration import Calibration, calibration_on, choose_calibration
from evaluation.routes.methods import EvaluationTask, MethodOutput, register_method
from mapfilter.histogram import HistogramFilter
from mapfilter.motion import motion_by_name
from mapfilter.particle import ParticleFilter
from mapfilter.viterbi import ViterbiMatcher
from maps.errors import DataError
from maps.streetlearn import ObservationTable, StreetLearnArea
from observation_models import BSDModel, EmbeddingModel, MixtureModel, ObservationModel
from observation_models.turns import TurnModel


def _area_folder(task: EvaluationTask) -> Path | None:
    """The StreetLearn folder the task's graph was loaded from, if it was (``graph.source`` may be any text)."""
    try:
        here = Path(task.graph.source) if task.graph.source else None
        return here if here is not None and (here / "graph.mat").is_file() else None
    except OSError:  # a generator description, not a path
        return None


def task_calibration(task: EvaluationTask, source: str) -> Calibration:
    """The fit for ``source`` on the evaluated area: the explicit ``--calibration`` area, else a shipped one."""
    folder = _area_folder(task)
    if folder is None:
        raise DataError(f"{task.graph.name}: {source!r} needs the StreetLearn area folder the graph came from")
    area = StreetLearnArea(folder)
    if task.options.get("calibration"):
        return calibration_on(task.options["calibration"], area)
    return choose_calibration(area, source)


def walkable_prior(task: EvaluationTask) -> np.ndarray | None:
    """(N,) prior excluding highway locations where the evaluated area flags them, else None (uniform)."""
    folder = _area_folder(task)
    if not task.options.get("walkable", True) or folder is None or not (folder / "highway_flags.mat").is_file():
        return None
    flags = StreetLearnArea(folder).highway
    if flags is None or flags.shape != (task.graph.n_states,) or flags.all():
        return None
    return np.where(flags, 0.0, 1.0)


def component_model(table: ObservationTable, task: EvaluationTask) -> tuple[ObservationModel, str]:
    """The observation model of one dataset table and where its calibration came from."""
    opts = task.options
    if table.kind == "bsd":
        if opts.get("q") is not None:
            return BSDModel(float(opts["q"])), f"q={float(opts['q']):g} for every bit (--q)"
        calib = task_calibration(task, table.source)
        kind = str(opts.get("bsd_model", "mixture"))
        choices = {"mixture": lambda: MixtureModel([calib.raw_confusion(table.source), calib.confusion(table.source)]),
                   "raw": lambda: calib.raw_confusion(table.source), "confusion": lambda: calib.confusion(table.source)}
        if kind not in choices:
            raise DataError(f"bsd_model {kind!r}: expected one of {sorted(choices)}")
        return choices[kind](), calib.describe()
    if table.kind == "embedding":
        assert table.map_values is not None
        calib = task_calibration(task, table.source)
        if table.source not in calib.embedding_scale:
            raise DataError(f"calibration {calib.describe()} has no scale for {table.source!r}")
        return EmbeddingModel(table.map_values, calib.embedding_scale[table.source]), calib.describe()
    raise DataError(f"observation table {table.source!r}: unknown kind {table.kind!r}")


def task_model(task: EvaluationTask) -> tuple[list[ObservationModel], list[Any], dict[str, Any]]:
    """The observation models, their observations in the filters' batch form, and a description."""
    obs = [task.observations(k) for k in range(task.n_sources)]
    if task.observation_models is not None:
        models = list(task.observation_models)
        return models, obs, {"model": [repr(m) for m in models], "calibration": "the virtual users' own models"}
    built = [component_model(t, task) for t in task.tables]
    models = [m for m, _ in built]
    calibrations = sorted({c for _, c in built})
    print(f"calibration of {', '.join(t.source for t in task.tables)}: {'; '.join(calibrations)}")
    return models, obs, {"model": type(models[0]).__name__ if len(models) == 1 else f"{len(models)} models",
                         "calibration": calibrations[0] if len(calibrations) == 1 else calibrations}


def task_transitions(task: EvaluationTask) -> tuple[list[Any], list[Any] | None]:
    """Transition models (turns first) and their measurements."""
    models, between = [], []
    if task.turn_mode != "none":
        models.append(TurnModel(task.turn_mode, float(task.options.get("turn_eps", 0.0)), task.turn_threshold))
        between.append(task.turns)
    models += list(task.transition_models)
    between += list(task.between)
    return models, (between or None)


def _active(task: EvaluationTask) -> dict[str, float]:
    """The histogram filter's active-set threshold when ``options["active_threshold"]`` sets it (0: exact)."""
    value = task.options.get("active_threshold")
    return {} if value is None else {"active_threshold": float(value)}


def _motion(task: EvaluationTask):
    return motion_by_name(str(task.options.get("motion", "no-uturn")))


def _filter_inputs(task: EvaluationTask):
    """Observation models, observations, report dict, transition models, measurements and prior of a task."""
    models, obs, info = task_model(task)
    trans, between = task_transitions(task)
    prior = walkable_prior(task)
    info["walkable_prior"] = prior is not None
    return (models[0] if len(models) == 1 else models), (obs[0] if len(obs) == 1 else obs), info, \
        (trans[0] if len(trans) == 1 else trans), (between[0] if between is not None and len(between) == 1 else between), \
        prior


#: the ``--option`` keys of the filter methods (``calibration`` and ``q`` also come from their own flags)
FILTER_OPTIONS = {"q": float_in(0.5, 1.0, what="a classifier accuracy in [0.5, 1]"), "calibration": existing_dir,
                  "bsd_model": one_of("mixture", "raw", "confusion"), "motion": one_of("uniform", "no-uturn"),
                  "turn_eps": float_in(0.0, 1.0, hi_open=True, what="a turn error rate in [0, 1)"),
                  "walkable": boolean,
                  "active_threshold": float_in(0.0, 1.0, hi_open=True, what="an active-set threshold in [0, 1)")}
PARTICLE_OPTIONS = {**FILTER_OPTIONS, "particles": positive_int, "seed": seed}


@register_method("bayes", options=FILTER_OPTIONS)
def bayes_method(task: EvaluationTask) -> MethodOutput:
    """Histogram filter (exact Bayes filter over all states); estimate = most probable current state."""
    model, obs, info, trans, between, prior = _filter_inputs(task)
    hf = HistogramFilter(task.graph, model, trans, _motion(task), prior=prior, **_active(task))
    t0 = time.perf_counter()
    res = hf.run_batch(obs, between)
    seconds = time.perf_counter() - t0
    info["reinitialised_steps"] = int(res.reinitialised.sum())
    return MethodOutput(estimates=res.estimates, best_routes=None, seconds=seconds, extra=info)


@register_method("particle", options=PARTICLE_OPTIONS)
def particle_method(task: EvaluationTask) -> MethodOutput:
    """Particle filter over graph states (``--particles``, ``--seed``); estimate = heaviest state."""
    model, obs, info, trans, between, prior = _filter_inputs(task)
    n_particles = int(task.options.get("particles") or 10000)
    pf = ParticleFilter(task.graph, model, n_particles, trans, _motion(task), seed=int(task.options.get("seed", 0)),
                        prior=prior)
    t0 = time.perf_counter()
    res = pf.run_batch(obs, between, first_route=int(task.options.get("first_route", 0)))
    seconds = time.perf_counter() - t0
    info.update(particles=n_particles, reinitialised_steps=int(res.reinitialised.sum()))
    return MethodOutput(estimates=res.estimates, best_routes=None, seconds=seconds, extra=info)


@register_method("viterbi", options=FILTER_OPTIONS)
def viterbi_method(task: EvaluationTask) -> MethodOutput:
    """Viterbi matcher: the most likely route (no-revisit rule relaxed to no immediate U-turn)."""
    model, obs, info, trans, between, prior = _filter_inputs(task)
    vm = ViterbiMatcher(task.graph, model, trans, _motion(task), prior=prior)
    t0 = time.perf_counter()
    best = vm.match_batch(obs, between)
    seconds = time.perf_counter() - t0
    steps = np.arange(best.shape[1])
    return MethodOutput(estimates=best[:, steps, steps].astype(np.int64), best_routes=best, seconds=seconds,
                        extra=info)
