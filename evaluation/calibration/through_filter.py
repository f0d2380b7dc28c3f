"""Fit models' free parameters by a proper scoring rule, through the filter itself.

The score of a setting θ of the free parameters is the **log score of the
filter's posterior at the truth**, averaged over every step of every route
of the calibration data::

    S(θ) = mean over routes r, steps t (whose truth is known) of  log max(p_θ(x_t = true state | z_1..t), FLOOR)

where ``p_θ`` is what the filter reports: the same filter, motion, transition
models and prior as the evaluation uses (whatever ``make_filter`` builds).
The log score is a proper scoring rule: it is maximised in expectation by the
true posterior, so a fit by it makes the reported probabilities mean what
they say, which no per-model fit (a confusion counted, a mean distance)
does once the filter chains the evidence of many correlated steps. ``FLOOR``
(1e-30, the histogram filter's active-set threshold) bounds the penalty of a
step whose true state the filter dropped.

What is fitted is generic: every free parameter a model declares or has
discovered (:mod:`observation_models.parameters`: a temperature, the
embedding's distance scale, a turn error rate, the heading-change σ and
outlier weight, a compass' σ, the odometry σ...) and, with
``joint_exponents``, one tempering exponent per observation model of a fused
set (a product of likelihoods counts the information the sensors share twice;
the exponents discount it). Nothing here knows a model's class.

Cost: parameters that only rescale a model's log-likelihood are applied to
log-likelihoods computed once (:mod:`evaluation.calibration.cached`), so a
trial is one batch run of the filter; other parameters rebuild their model.
The search runs in log space where declared (bounded Brent for one
parameter, Powell's bounded line searches for several); a fit that stops before its
tolerance says so (``converged`` False and the optimiser's message), and a
value at the edge of its search range is listed in ``at_bounds``. A
parameter whose valid range starts at 0 below a log search (a turn error
rate: 0 is the hard constraint) is also tried at 0, and kept where it
scores at least as well.

Any filter works that has ``run_batch(observations, between, collect=[...])``
(the histogram and particle filters compute
:class:`~mapfilter.collect.StateProbability` in their kernels; any other
goes step by step through ``reset`` / ``step``), over any sequence of
observations: :class:`Episodes` holds one batch per model and the true
states.

Examples
--------
>>> import numpy as np
>>> from evaluation.simulate import virtual_users
>>> from mapfilter import HistogramFilter
>>> from maps.synthetic import synthetic_city
>>> from observation_models import BSDModel
>>> city = synthetic_city(seed=3)
>>> users = virtual_users(city, 20, 15, [BSDModel(0.75)], [], np.random.default_rng(0))
>>> fit = fit_through_filter(lambda obs, trans: HistogramFilter(city, obs, trans), city, [BSDModel(0.9)], [],
...                          Episodes(users.observations, [], users.routes), progress=False)
>>> 0.6 < fit.values["observations[0].q"] < 0.85
True
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from evaluation.calibration.cached import CachedLikelihood, DistinctObservations, distinct_observations
from mapfilter.collect import StateProbability, collect_steps
from maps.errors import DataError
from maps.location_graph import LocationGraph
from observation_models.base import ObservationModel, Tempered, TransitionModel
from observation_models.parameters import FreeParameter, free_parameters, rebuilt

#: the probability a step's log score is floored at (the histogram filter's active-set threshold)
FLOOR = 1e-30
SCORE = ("mean log posterior probability of the true state at every step (an active set's left-out mass counted, "
         "spread like the prior; floored at 1e-30)")
#: the joint tempering exponent of each model of a fused set
EXPONENT = FreeParameter("exponent", 1e-3, 1.0, search=(0.02, 1.0), rescale_power=1.0)
#: tolerances: of the parameters in search units (log: relative), of the score
X_TOL, SCORE_TOL = 0.005, 1e-4
#: a fitted value within this share of its search range (search units) of an edge is reported at the edge
EDGE_SHARE = 0.005
#: cached models are merged into one table over their distinct combinations up to this size
MERGED_BYTES = 1 << 30

FilterFactory = Callable[[list[ObservationModel], list[TransitionModel]], Any]


@dataclass
class Episodes:
    """Calibration data: what the filter sees and the truth.

    Attributes
    ----------
    observations
        One batch (R, L, ...) per observation model (the model's batch form).
    between
        One batch (R, L-1, ...) per transition model.
    truth
        (R, L) the true graph state at each step; -1 where it is not known (a
        real route's position off every road of the map): the filter runs that
        step, and the score leaves it out.
    """

    observations: list[Any]
    between: list[Any]
    truth: np.ndarray

    def __post_init__(self) -> None:
        self.truth = np.asarray(self.truth, dtype=np.int64)
        if self.truth.ndim != 2 or self.truth.size == 0:
            raise DataError(f"calibration episodes: expected (routes, steps) true states, got {self.truth.shape}")
        if self.truth.min() < -1 or not (self.truth >= 0).any():
            raise DataError("calibration episodes: expected true states >= 0 (-1: not known, not scored) and at "
                            f"least one known; got {self.truth.min()} .. {self.truth.max()}")

    @property
    def scored(self) -> np.ndarray:
        """(R, L) whether each step's truth is known (the steps the log score reads)."""
        return self.truth >= 0


@dataclass(frozen=True)
class Target:
    """One parameter a fit moves: of an observation or transition model, or a joint exponent."""

    key: str
    role: str
    index: int
    parameter: FreeParameter
    start: float

    def to_search(self, value: float) -> float:
        return math.log(value) if self.parameter.log else value

    def from_search(self, u: float) -> float:
        return math.exp(u) if self.parameter.log else u

    @property
    def search_bounds(self) -> tuple[float, float]:
        lo, hi = self.parameter.search_range
        return self.to_search(lo), self.to_search(hi)


@dataclass
class FitResult:
    """What a fit found, and how it got there.

    Attributes
    ----------
    values, start
        Fitted and starting value of each target (by key).
    score, start_score
        :data:`SCORE` at the fit and at the start.
    converged, message
        Whether the optimiser met its tolerance, and its message.
    evaluations
        Filter runs made.
    at_bounds
        Keys whose fitted value is at an edge of its search range.
    observation_models, transition_models
        The fitted models (each joint exponent applied as :class:`Tempered`).
    exponents
        The joint exponent of each observation model (None without ``joint_exponents``).
    floored_steps
        Scored steps at the fitted values whose truth the filter gives at most :data:`FLOOR` (each adds log
        FLOOR to the sum: a few such steps can weigh more than every other step's spread).
    """

    targets: list[Target]
    values: dict[str, float]
    start: dict[str, float]
    score: float
    start_score: float
    converged: bool
    message: str
    evaluations: int
    at_bounds: list[str]
    observation_models: list[ObservationModel]
    transition_models: list[TransitionModel]
    exponents: list[float] | None = None
    labels: dict[str, list[str]] = field(default_factory=dict)
    floored_steps: int = 0

    def record(self) -> dict[str, Any]:
        """The fit as JSON: what was fitted, by which score, the values, and whether it converged."""
        return {"score": SCORE, "fitted": [t.key for t in self.targets],
                "values": {k: round(v, 8) for k, v in self.values.items()},
                "start": {k: round(v, 8) for k, v in self.start.items()},
                "log_score": round(self.score, 6), "log_score_at_start": round(self.start_score, 6),
                "converged": self.converged, "message": self.message, "evaluations": self.evaluations,
                "at_bounds": list(self.at_bounds), "floored_steps": self.floored_steps}


def log_score(filt: Any, episodes: Episodes) -> float:
    """:data:`SCORE` of ``filt`` on ``episodes``: one batch run asking the posterior of the true states."""
    return scored_run(filt, episodes)[0]


def floored_steps(filt: Any, episodes: Episodes) -> int:
    """How many scored steps give the truth at most :data:`FLOOR` (the truth dropped: each scores log FLOOR)."""
    return scored_run(filt, episodes)[1]


def scored_run(filt: Any, episodes: Episodes) -> tuple[float, int]:
    """One batch run of ``filt`` on ``episodes``: (:data:`SCORE`, the floored steps among those it reads)."""
    p = truth_probabilities(filt, episodes)[episodes.scored]
    return float(np.mean(np.log(np.maximum(p, FLOOR)))), int((p <= FLOOR).sum())


def truth_probabilities(filt: Any, episodes: Episodes) -> np.ndarray:
    """(R, L) the posterior probability ``filt`` gives the true state at each step (0 where it is unknown)."""
    obs = episodes.observations[0] if len(episodes.observations) == 1 else episodes.observations
    between: Any = None
    if episodes.between:
        between = episodes.between[0] if len(episodes.between) == 1 else episodes.between
    scored = episodes.scored
    asked = StateProbability(np.where(scored, episodes.truth, 0))  # an unknown truth asks state 0, not scored
    result = filt.run_batch(obs, between, collect=[asked])
    if asked.name in result:
        p = np.asarray(result[asked.name])
    else:  # a filter whose batch run ignores the collector: step by step
        n_routes, n_steps = episodes.truth.shape
        per_obs = list(episodes.observations)
        per_between = list(episodes.between) if episodes.between else None
        p = collect_steps(filt, per_obs, per_between, n_routes, n_steps, [asked])[asked.name]
    if p.shape != episodes.truth.shape:
        raise DataError(f"{type(filt).__name__}: posterior of the truth has shape {p.shape}, expected "
                        f"{episodes.truth.shape}")
    return np.where(scored, p, 0.0)


def fit_targets(observation_models: Sequence[Any], transition_models: Sequence[Any],
                joint_exponents: bool | str = False,
                only: Sequence[str] | None = None, labels: dict[str, list[str]] | None = None) -> list[Target]:
    """The parameters a fit moves: every free parameter of every model (or those named in ``only``).

    Keys are ``<label>.<parameter>`` with ``labels["observations"][k]`` /
    ``labels["transitions"][k]`` (default ``observations[k]`` / ``transitions[k]``),
    ``<label>.exponent`` for the joint exponents, and ``exponent`` for one
    exponent shared by every observation model (``joint_exponents="shared"``).
    """
    names = _labels(observation_models, transition_models, labels)
    out: list[Target] = []
    for role, models in (("observation", observation_models), ("transition", transition_models)):
        for k, m in enumerate(models):
            for p in free_parameters(m):
                start = float(getattr(m, p.name))
                out.append(Target(f"{names[role + 's'][k]}.{p.name}", role, k, p, start))
    if joint_exponents == "shared" and len(observation_models) > 1:
        out.append(Target("exponent", "exponent", -1, EXPONENT, 1.0))
    elif joint_exponents and len(observation_models) > 1:
        out += [Target(f"{names['observations'][k]}.exponent", "exponent", k, EXPONENT, 1.0)
                for k in range(len(observation_models))]
    if only is not None:
        known = {t.key for t in out}
        unknown = [k for k in only if k not in known]
        if unknown:
            raise DataError(f"fit: no free parameter {', '.join(unknown)}; the models have {', '.join(sorted(known))}")
        out = [t for t in out if t.key in set(only)]
    return out


def _labels(observation_models: Sequence[Any], transition_models: Sequence[Any],
            labels: dict[str, list[str]] | None) -> dict[str, list[str]]:
    names = {"observations": [f"observations[{k}]" for k in range(len(observation_models))],
             "transitions": [f"transitions[{k}]" for k in range(len(transition_models))]}
    for key, given in (labels or {}).items():
        if key not in names or len(given) != len(names[key]):
            raise DataError(f"fit: labels[{key!r}]: expected {len(names.get(key, []))} names")
        names[key] = list(given)
    return names


@dataclass
class Problem:
    """One calibration area: the filter it runs, its graph, the models at their starting values, its episodes.

    Several problems are fitted together by pooling their steps (one area's
    models are not another's: an embedding model holds its area's map tiles),
    so each names its models with the same ``labels``.
    """

    make_filter: FilterFactory
    graph: LocationGraph
    observation_models: list[Any]
    transition_models: list[Any]
    episodes: Episodes

    def __post_init__(self) -> None:
        self.observation_models, self.transition_models = list(self.observation_models), list(self.transition_models)
        e = self.episodes
        if len(e.observations) != len(self.observation_models) or len(e.between) != len(self.transition_models):
            raise DataError(f"fit: {len(e.observations)} observation and {len(e.between)} transition batches for "
                            f"{len(self.observation_models)} and {len(self.transition_models)} models")

    @property
    def n_steps(self) -> int:
        """The steps the score reads (those with a known truth)."""
        return int(self.episodes.scored.sum())


class _Trials:
    """The filter of one problem at trial values: cached log-likelihoods where the targets only rescale them.

    Several cached models whose observations come together (each step's
    observations are functions of one panorama: the distinct combinations are
    few) are merged into one table over those combinations, so the filter runs
    its one-tabulated-model fast path; each trial sums the rescaled tables.
    """

    def __init__(self, problem: Problem, targets: list[Target]) -> None:
        self.problem, self.targets = problem, targets
        episodes = problem.episodes
        self.cache: list[DistinctObservations | None] = []
        for k, m in enumerate(problem.observation_models):
            own = [t for t in targets if t.role == "observation" and t.index == k]
            cacheable = all(t.parameter.rescale_power is not None for t in own)
            # cached where the table fits (16 BSD patterns; not a compass read at every step of a dense map)
            self.cache.append(distinct_observations(m, episodes.observations[k], problem.graph, MERGED_BYTES)
                              if cacheable else None)
        cached = [k for k, d in enumerate(self.cache) if d is not None]
        self.merged: list[int] = []
        self.rows: np.ndarray | None = None
        merged_ids = None
        if len(cached) > 1:
            stacked = np.stack([self.cache[k].ids.reshape(-1) for k in cached], axis=1)  # type: ignore[union-attr]
            rows, inverse = np.unique(stacked, axis=0, return_inverse=True)
            if rows.shape[0] * problem.graph.n_states * 8 <= MERGED_BYTES:
                self.merged, self.rows = cached, rows
                merged_ids = inverse.reshape(episodes.truth.shape).astype(np.int64)
        observations: list[Any] = [merged_ids] if self.merged else []
        for k in range(len(problem.observation_models)):
            if k in self.merged:
                continue
            d = self.cache[k]
            observations.append(d.ids if d is not None else episodes.observations[k])
        self.cached_episodes = Episodes(observations, list(episodes.between), episodes.truth)

    def _own(self, role: str, k: int, values: dict[str, float]) -> dict[str, float]:
        return {t.parameter.name: values[t.key] for t in self.targets if t.role == role and t.index == k}

    def exponent(self, k: int, values: dict[str, float]) -> float:
        return next((values[t.key] for t in self.targets if t.role == "exponent" and t.index in (k, -1)), 1.0)

    def _factor(self, k: int, values: dict[str, float]) -> float:
        factor = self.exponent(k, values)
        for t in self.targets:
            if t.role == "observation" and t.index == k:
                factor *= t.parameter.factor(values[t.key], t.start)
        return factor

    def models(self, values: dict[str, float], cached: bool) -> tuple[list[Any], list[Any]]:
        """The observation and transition models at ``values`` (with ``cached``: over the cached tables)."""
        obs: list[Any] = []
        if cached and self.merged:
            assert self.rows is not None
            table = np.zeros((self.rows.shape[0], self.problem.graph.n_states))
            for j, k in enumerate(self.merged):
                table += self._factor(k, values) * self.cache[k].log_table[self.rows[:, j]]  # type: ignore[union-attr]
            obs.append(CachedLikelihood(table))
        for k, m in enumerate(self.problem.observation_models):
            if cached and k in self.merged:
                continue
            if cached and self.cache[k] is not None:
                obs.append(CachedLikelihood(self.cache[k].log_table, self._factor(k, values)))  # type: ignore[union-attr]
            else:
                own, w = self._own("observation", k, values), self.exponent(k, values)
                fitted = rebuilt(m, own) if own else m
                obs.append(fitted if w == 1.0 else Tempered(fitted, w))
        trans = [rebuilt(m, own) if (own := self._own("transition", k, values)) else m
                 for k, m in enumerate(self.problem.transition_models)]
        return obs, trans

    def score(self, values: dict[str, float]) -> tuple[float, int]:
        """:data:`SCORE` at ``values`` and the floored steps among those it reads (:func:`scored_run`)."""
        obs, trans = self.models(values, cached=True)
        return scored_run(self.problem.make_filter(obs, trans), self.cached_episodes)


def fit_through_filter(make_filter: FilterFactory, graph: LocationGraph, observation_models: Sequence[Any],
                       transition_models: Sequence[Any], episodes: Episodes, **options: Any) -> FitResult:
    """Maximise :data:`SCORE` over the models' free parameters on one calibration area (see :func:`fit_problems`).

    Parameters
    ----------
    make_filter
        ``(observation models, transition models) -> filter``: builds the filter
        the evaluation uses (graph, motion, prior fixed inside).
    graph
        The calibration area's graph (the cached log-likelihoods are over its states).
    observation_models, transition_models
        The models at their starting values (e.g. the counted fits).
    episodes
        Observations (one batch per observation model), measurements (one
        batch per transition model) and true states of the calibration area.
    options
        ``only``, ``joint_exponents``, ``labels``, ``max_evaluations``, ``progress``, ``desc`` of :func:`fit_problems`.
    """
    return fit_problems([Problem(make_filter, graph, list(observation_models), list(transition_models), episodes)],
                        **options)[0]


def fit_problems(problems: Sequence[Problem], *, only: Sequence[str] | None = None,
                 joint_exponents: bool | str = False,
                 labels: dict[str, list[str]] | None = None, max_evaluations: int = 200, progress: bool = True,
                 desc: str = "fit") -> list[FitResult]:
    """Maximise :data:`SCORE`, pooled over the steps of every problem, over the models' free parameters.

    Parameters
    ----------
    problems
        The calibration areas (one or several, pooled).
    only
        Keys of the targets to fit (:func:`fit_targets`); default: all.
    joint_exponents
        Also fit one tempering exponent per observation model (several models:
        fused sensors); ``"shared"``: one exponent for them all (many exchangeable
        sensors, e.g. six CNNs on the same images).
    labels
        Names of the models in the keys (``{"observations": [...], "transitions": [...]}``).
    max_evaluations
        Optimiser steps at most (each a filter run per problem); a fit stopped by it is not converged.

    Returns
    -------
    list of FitResult
        One per problem, with the same values (its models are that problem's), the pooled score.

    Raises
    ------
    DataError
        Episodes that do not fit the models, problems whose models differ in their parameters, or nothing to fit.
    """
    if not problems:
        raise DataError("fit: expected at least one calibration problem")
    per_problem = [fit_targets(p.observation_models, p.transition_models, joint_exponents, only, labels)
                   for p in problems]
    targets = per_problem[0]
    if any([t.key for t in ts] != [t.key for t in targets] for ts in per_problem):
        raise DataError("fit: the calibration areas' models differ in their free parameters")
    if not targets:
        raise DataError("fit: the models declare no free parameter to fit (give them FREE_PARAMETERS, or a "
                        "temperature / scale constructor argument)")
    names = _labels(problems[0].observation_models, problems[0].transition_models, labels)
    trials = [_Trials(p, ts) for p, ts in zip(problems, per_problem)]
    weights = np.array([p.n_steps for p in problems], dtype=np.float64)
    weights /= weights.sum()
    start = {t.key: min(max(t.start, t.parameter.search_range[0]), t.parameter.search_range[1]) for t in targets}
    seen: dict[tuple[float, ...], float] = {}
    floored: dict[tuple[float, ...], list[int]] = {}  # the floored steps of each problem at each trial
    bar = _progress(max_evaluations, desc, progress)

    def pooled(values: dict[str, float]) -> tuple[float, list[int]]:
        parts = [tr.score(values) for tr in trials]
        return float(sum(w * score for w, (score, _) in zip(weights, parts))), [n for _, n in parts]

    def values_of(u: Sequence[float]) -> dict[str, float]:
        out = {}
        for t, x in zip(targets, u):
            lo, hi = t.search_bounds
            out[t.key] = t.from_search(min(max(float(x), lo), hi))
        return out

    def loss(u: Sequence[float]) -> float:
        key = tuple(round(float(x), 12) for x in u)
        if key not in seen:
            seen[key], floored[key] = pooled(values_of(u))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(score=f"{max(seen.values()):.4f}")
        return -seen[key]

    u0 = [t.to_search(start[t.key]) for t in targets]
    start_score = -loss(u0)
    converged, message = _optimise(loss, targets, u0, max_evaluations)
    best_key = max(seen, key=seen.get)  # type: ignore[arg-type]
    values, best, best_floored = values_of(best_key), seen[best_key], floored[best_key]
    runs = len(seen)
    for t in targets:  # a rate whose hard limit 0 lies below its log search: try the limit itself
        if t.parameter.log and t.parameter.low == 0.0:
            trial = dict(values, **{t.key: 0.0})
            s, n_floored = pooled(trial)
            runs += 1
            if s >= best:
                values, best, best_floored = trial, s, n_floored
    if bar is not None:
        bar.close()
    at_bounds = [t.key for t in targets if values[t.key] != 0.0 and _at_edge(t, values[t.key])]
    out = []
    for tr, ts, n_floored in zip(trials, per_problem, best_floored):
        obs, trans = tr.models(values, cached=False)
        exponents = None
        if joint_exponents and len(obs) > 1:
            exponents = [tr.exponent(k, values) for k in range(len(obs))]
        out.append(FitResult(targets=ts, values=dict(values), start=dict(start), score=best, start_score=start_score,
                             converged=converged, message=message, evaluations=runs, at_bounds=at_bounds,
                             observation_models=obs, transition_models=trans, exponents=exponents, labels=names,
                             floored_steps=n_floored))
    return out


def _at_edge(t: Target, value: float) -> str | None:
    if value <= 0.0:
        return "low"
    lo, hi = t.search_bounds
    u = t.to_search(value)
    if u - lo <= EDGE_SHARE * (hi - lo):
        return "low"
    if hi - u <= EDGE_SHARE * (hi - lo):
        return "high"
    return None


def _optimise(loss: Callable[[Sequence[float]], float], targets: list[Target], u0: list[float],
              max_evaluations: int) -> tuple[bool, str]:
    """Minimise ``loss`` in search units: bounded Brent (one target) or Powell's line searches within the bounds
    (several: each a bounded Brent search, so a start on a bound, a joint exponent of 1, moves off it);
    returns (converged, message)."""
    from scipy.optimize import minimize, minimize_scalar

    bounds = [t.search_bounds for t in targets]
    if len(targets) == 1:
        res = minimize_scalar(lambda x: loss([x]), bounds=bounds[0], method="bounded",
                              options={"xatol": X_TOL, "maxiter": max_evaluations})
        return bool(res.success), str(res.message)
    res = minimize(loss, np.asarray(u0), method="Powell", bounds=bounds,
                   options={"xtol": X_TOL, "ftol": SCORE_TOL, "maxfev": max_evaluations})
    return bool(res.success), str(res.message)


def _progress(total: int, desc: str, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="run", leave=False)
