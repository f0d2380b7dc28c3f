"""The Bayes filter, particle filter and Viterbi matcher as ``mapfilter evaluate`` methods.

Observation models:

* virtual users (``--map``): the users' own models (``task.observation_models``),
  so a user's model is evaluated exactly like the project's;
* a StreetLearn area, ``bsd:<net>`` → :class:`MixtureModel` (equal weights) of a
  :class:`RawConfusionBSDModel` (per-bit confusion conditioned on the raw map
  measurement) and a plain :class:`ConfusionBSDModel`, :class:`Tempered` by its
  fitted temperature; ``es:`` / ``mes:`` → :class:`EmbeddingModel` with its
  fitted scale; ``bsd:all`` / ``fused:...`` → one model per component, each
  tempered by the combination's joint exponent. The counted models and the
  fits through the filter (:mod:`evaluation.calibration.streetlearn_fit`) are
  the ones shipped with the package, picked so that none saw the evaluated
  area's panoramas; or those of ``options["calibration_file"]`` (the same
  rule); or fitted on another area by the caller (``options["calibration_fit"]``:
  ``evaluate --calibrate-on``). ``options["q"]`` forces the plain
  :class:`BSDModel` and ``options["bsd_model"]`` picks ``"mixture"`` (default,
  the one fitted through the filter), ``"raw"`` or ``"confusion"``.

Transitions: the turn codes (:class:`TurnModel`, error ``options["turn_eps"]``,
else the calibration's fitted rate, else 0: hard, as the published search)
and the task's other transition models. Motion is :class:`NoUTurn`
(``options["motion"]``). Where the area has ``highway_flags.mat`` the prior
excludes highway locations (pedestrians do not walk on them; the published
test routes avoid them), unless ``options["walkable"]`` is False.
:func:`filter_factory` builds the filter of a method from its models: the
calibration fits through exactly that filter.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.arguments import boolean, existing_dir, existing_file, float_in, one_of, positive_int, seed
from evaluation.calibration.leakage import refuse_leakage
from evaluation.calibration.shipped import Calibration, choose_calibration, read_calibrations
from evaluation.routes.methods import EvaluationTask, MethodOutput, register_method
from mapfilter.histogram import HistogramFilter
from mapfilter.motion import motion_by_name
from mapfilter.particle import ParticleFilter
from mapfilter.viterbi import ViterbiMatcher
from maps.errors import DataError
from maps.streetlearn import ObservationTable, StreetLearnArea
from observation_models import BSDModel, EmbeddingModel, MixtureModel, ObservationModel, Tempered
from observation_models.parameters import rebuilt
from observation_models.turns import TurnModel


def _area_folder(task: EvaluationTask) -> Path | None:
    """The StreetLearn folder the task's graph was loaded from, if it was (``graph.source`` may be any text)."""
    try:
        here = Path(task.graph.source) if task.graph.source else None
        return here if here is not None and (here / "graph.mat").is_file() else None
    except OSError:  # a generator description, not a path
        return None


def task_calibration(task: EvaluationTask, source: str) -> Calibration:
    """The fit for ``source`` on the evaluated area.

    In order: a fit already made for this task (``options["calibration_fit"]``:
    ``evaluate --calibrate-on`` fits once, before the routes are spread; an
    explicit other area in ``options["calibration"]`` without that fit is
    refused, as leakage where it shares panoramas with the evaluated area, else
    with how to fit it), the fit of a calibration file
    that left this area out (``options["calibration_file"]``), else the shipped one.
    """
    opts = task.options
    if opts.get("calibration_fit") is not None:
        return opts["calibration_fit"]
    folder = _area_folder(task)
    if folder is None:
        raise DataError(f"{task.graph.name}: {source!r} needs the StreetLearn area folder the graph came from")
    area = StreetLearnArea(folder)
    if opts.get("calibration"):
        # the fit through the filter runs this module's filters, so it is made by the caller, once, before the
        # routes are spread (evaluation.calibration.streetlearn_fit.calibration_on; evaluate --calibrate-on)
        refuse_leakage(area, StreetLearnArea(opts["calibration"]), "calibration")
        raise DataError(f"calibration {opts['calibration']}: fit it first — options['calibration_fit'] = "
                        "evaluation.calibration.streetlearn_fit.calibration_on(folder, area, source), as "
                        "mapfilter evaluate --calibrate-on does")
    if opts.get("calibration_file"):
        return choose_calibration(area, source, read_calibrations(opts["calibration_file"]))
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


def component_model(table: ObservationTable, task: EvaluationTask, calib: Calibration | None = None
                    ) -> tuple[ObservationModel, str, dict[str, Any]]:
    """The observation model of one dataset table, where its calibration came from, and what was fitted.

    The counted model (``bsd``: a mixture of the raw-conditioned and the plain
    confusion, or ``options["bsd_model"]``; an embedding: the exponential
    kernel) with its fit through the filter applied (``Tempered`` by the BSD
    temperature, the embedding's scale), as the calibration holds it.
    """
    opts = task.options
    if table.kind == "bsd" and opts.get("q") is not None:
        return BSDModel(float(opts["q"])), f"q={float(opts['q']):g} for every bit (--q)", {"fitted": "no (--q)"}
    if table.kind not in ("bsd", "embedding"):
        raise DataError(f"observation table {table.source!r}: unknown kind {table.kind!r}")
    calib = calib if calib is not None else task_calibration(task, table.source)
    kind = str(opts.get("bsd_model", "mixture"))
    if table.kind == "bsd":
        choices = {"mixture": lambda: MixtureModel([calib.raw_confusion(table.source), calib.confusion(table.source)]),
                   "raw": lambda: calib.raw_confusion(table.source), "confusion": lambda: calib.confusion(table.source)}
        if kind not in choices:
            raise DataError(f"bsd_model {kind!r}: expected one of {sorted(choices)}")
        model: ObservationModel = Tempered(choices[kind](), 1.0)
    else:
        assert table.map_values is not None
        if table.source not in calib.embedding_scale:
            raise DataError(f"calibration {calib.describe()} has no scale for {table.source!r}")
        model = EmbeddingModel(table.map_values, calib.embedding_scale[table.source],
                               relative=calib.relative_embedding(table.source))
    form = ({} if table.kind == "bsd" else
            {"embedding_distance": "relative to the panorama's nearest tile" if calib.relative_embedding(table.source)
             else "absolute"})
    fit = calib.source_fit(table.source)
    if fit is None or (table.kind == "bsd" and kind != "mixture"):
        why = "the calibration holds none" if fit is None else "the fit is of the mixture"
        return model, calib.describe(), {"fitted": f"counted only, no fit through the filter ({why})", **form}
    try:
        model = rebuilt(model, fit["parameters"])
    except DataError as exc:
        raise DataError(f"{calib.where('through_filter', 'sources', table.source, 'parameters')}: {exc}") from exc
    return model, calib.describe(), {"fitted": dict(fit["parameters"]), "converged": fit["fit"]["converged"]
                                     if isinstance(fit.get("fit"), dict) else None, **form}


def joint_exponents(task: EvaluationTask, calib: Calibration, models: list[ObservationModel]
                    ) -> tuple[list[ObservationModel], dict[str, Any]]:
    """Several sources: each model tempered by its joint exponent from the calibration's fit of the combination.

    A combination without a joint fit keeps exponent 1 (the sources multiplied
    as they are), and says so: printed and recorded.
    """
    sources = [t.source for t in task.tables]
    fit = calib.joint_fit(sources)
    if fit is None:
        note = f"not fitted: {calib.describe()} holds no joint fit of {'+'.join(sources)}; exponents 1"
        print(f"calibration: {note}")
        return models, {"joint_exponents": note}
    where = calib.where("through_filter", "joint", "+".join(sorted(sources)), "exponents")
    out = []
    for table, model in zip(task.tables, models):
        w = fit["exponents"][table.source]
        try:
            out.append(model if w == 1.0 else rebuilt(Tempered(model, 1.0), {"temperature": w}))
        except DataError as exc:
            raise DataError(f"{where}.{table.source}: {exc}") from exc
    converged = fit["fit"]["converged"] if isinstance(fit.get("fit"), dict) else None
    return out, {"joint_exponents": dict(fit["exponents"]), "joint_converged": converged}


def task_model(task: EvaluationTask, quiet: bool = False) -> tuple[list[ObservationModel], list[Any], dict[str, Any]]:
    """The observation models, their observations in the filters' batch form, and a description."""
    obs = [task.observations(k) for k in range(task.n_sources)]
    if task.observation_models is not None:
        models = list(task.observation_models)
        return models, obs, {"model": [repr(m) for m in models], "calibration": "the virtual users' own models"}
    calibs = {t.source: None if (t.kind == "bsd" and task.options.get("q") is not None)
              else task_calibration(task, t.source) for t in task.tables}
    built = [component_model(t, task, calibs[t.source]) for t in task.tables]
    models = [m for m, _, _ in built]
    calibrations = sorted({c for _, c, _ in built})
    info: dict[str, Any] = {"model": repr(models[0]) if len(models) == 1 else f"{len(models)} models",
                            "calibration": calibrations[0] if len(calibrations) == 1 else calibrations,
                            "fitted_through_filter": {t.source: f for t, (_, _, f) in zip(task.tables, built)}}
    first = next((c for c in calibs.values() if c is not None), None)
    if len(models) > 1 and first is not None:
        models, joint = joint_exponents(task, first, models)
        info.update(joint)
    if not quiet:
        print(f"calibration of {', '.join(t.source for t in task.tables)}: {'; '.join(calibrations)}")
        fitted = {s: f["fitted"] for s, f in info["fitted_through_filter"].items()}
        print(f"fitted through the filter: {fitted}"
              + (f"; joint exponents {info['joint_exponents']}" if "joint_exponents" in info else ""))
    return models, obs, info


def task_turn_eps(task: EvaluationTask, calib: Calibration | None = None) -> tuple[float, str]:
    """The turn sensor's error rate and where it came from: ``--option turn_eps``, the calibration's fit, else 0."""
    if task.options.get("turn_eps") is not None:
        return float(task.options["turn_eps"]), "--option turn_eps"
    dataset = task.observation_models is None and bool(task.tables)  # not virtual users: a StreetLearn area
    if calib is None and dataset and not (task.options.get("q") is not None
                                          and all(t.kind == "bsd" for t in task.tables)):
        calib = task_calibration(task, task.tables[0].source)
    fit = None if calib is None else calib.turn_fit()
    if fit is None:
        return 0.0, "0: the hard constraint of the published search (no fitted turn error rate)"
    eps = fit["parameters"].get("eps")
    try:
        TurnModel(task.turn_mode if task.turn_mode != "none" else "binary", eps)
    except (DataError, TypeError) as exc:
        raise DataError(f"{calib.where('through_filter', 'turns', 'parameters', 'eps')}: {exc}") from exc  # type: ignore[union-attr]
    return float(eps), f"fitted through the filter ({calib.describe()})"  # type: ignore[union-attr]


def task_transitions(task: EvaluationTask, calib: Calibration | None = None) -> tuple[list[Any], list[Any] | None]:
    """Transition models (turns first) and their measurements."""
    models, between = [], []
    if task.turn_mode != "none":
        eps, _ = task_turn_eps(task, calib)
        models.append(TurnModel(task.turn_mode, eps, task.turn_threshold))
        between.append(task.turns)
    models += list(task.transition_models)
    between += list(task.between)
    return models, (between or None)


def filter_factory(task: EvaluationTask, method: str = "bayes") -> Callable[[list[Any], list[Any]], Any]:
    """The filter ``method`` runs on ``task``, as a function of its models: what a calibration fits through.

    The graph, motion, prior, active-set threshold (and the particle count and
    seed) are the task's; only the observation and transition models vary.
    """
    motion, prior = _motion(task), walkable_prior(task)
    if method == "bayes":
        return lambda obs, trans: HistogramFilter(task.graph, obs, trans, motion, prior=prior, **_active(task))
    if method == "particle":
        n_particles = int(task.options.get("particles") or 10000)
        seed = int(task.options.get("seed", 0))
        return lambda obs, trans: ParticleFilter(task.graph, obs, n_particles, trans, motion, seed=seed, prior=prior)
    raise DataError(f"filter_factory: expected bayes or particle, got {method!r}")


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
    if task.turn_mode != "none":
        info["turn_eps"], info["turn_eps_from"] = task_turn_eps(task)
    prior = walkable_prior(task)
    info["walkable_prior"] = prior is not None
    return (models[0] if len(models) == 1 else models), (obs[0] if len(obs) == 1 else obs), info, \
        (trans[0] if len(trans) == 1 else trans), (between[0] if between is not None and len(between) == 1 else between), \
        prior


#: the ``--option`` keys of the filter methods (``calibration`` and ``q`` also come from their own flags)
FILTER_OPTIONS = {"q": float_in(0.5, 1.0, what="a classifier accuracy in [0.5, 1]"), "calibration": existing_dir,
                  "calibration_file": existing_file,
                  "bsd_model": one_of("mixture", "raw", "confusion"), "motion": one_of("uniform", "no-uturn"),
                  "turn_eps": float_in(0.0, 1.0, hi_open=True, what="a turn error rate in [0, 1)"),
                  "walkable": boolean,
                  "active_threshold": float_in(0.0, 1.0, hi_open=True, what="an active-set threshold in [0, 1)")}
PARTICLE_OPTIONS = {**FILTER_OPTIONS, "particles": positive_int, "seed": seed}


@register_method("bayes", options=FILTER_OPTIONS)
def bayes_method(task: EvaluationTask) -> MethodOutput:
    """Histogram filter (exact Bayes filter over all states); estimate = most probable current state."""
    model, obs, info, trans, between, prior = _filter_inputs(task)
    hf = filter_factory(task, "bayes")(model, trans)
    t0 = time.perf_counter()
    res = hf.run_batch(obs, between)
    seconds = time.perf_counter() - t0
    info["reinitialised_steps"] = int(res.reinitialised.sum())
    return MethodOutput(estimates=res.estimates, best_routes=None, seconds=seconds, extra=info,
                        probability=res.max_probability)


@register_method("particle", options=PARTICLE_OPTIONS)
def particle_method(task: EvaluationTask) -> MethodOutput:
    """Particle filter over graph states (``--particles``, ``--seed``); estimate = heaviest state."""
    model, obs, info, trans, between, prior = _filter_inputs(task)
    n_particles = int(task.options.get("particles") or 10000)
    pf = filter_factory(task, "particle")(model, trans)
    t0 = time.perf_counter()
    res = pf.run_batch(obs, between, first_route=int(task.options.get("first_route", 0)))
    seconds = time.perf_counter() - t0
    info.update(particles=n_particles, reinitialised_steps=int(res.reinitialised.sum()))
    return MethodOutput(estimates=res.estimates, best_routes=None, seconds=seconds, extra=info,
                        probability=res.max_probability)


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
