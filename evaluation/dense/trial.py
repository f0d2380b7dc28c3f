"""Dense-map trials: real (or simulated) observation sequences localised on a 1–2 m map.

Images and map locations no longer correspond one to one: the user observes
at continuous positions 8–16 m apart, the map has a state every 1–2 m, the
filter moves by odometry (the measured distance between observations), and
each estimate is scored by its distance to the truth (≤ 5 m counts), as in
the thesis §6.3.3.

The pieces:

* :class:`TrialSequence` — one route: true lat/lon (and heading), what each
  observation model observed and what each transition model measured between
  observations;
* :func:`truth_graph` and :func:`simulate_sequence` — simulated sensors (a
  compass, a heading-change sensor, odometry) at the true poses, through the
  models' own ``simulate``;
* :func:`localise_sequence` — one sequence through a filter of :mod:`mapfilter`
  (histogram or particle filter moved by :class:`mapfilter.odometry.OdometryMotion`);
  the metric smoother of :mod:`mapfilter.smoothing` refines its estimates;
* :func:`score_estimates` — for any (R, L, 2) lat/lon estimates: errors, the
  share within 5 / 10 / 25 m per step, the error along and across the truth's
  road, distance travelled to localise; :func:`score` — the same for filter
  runs (and their smoothed estimate when they carry one);
* :func:`format_scores` — the printout.
"""


from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from evaluation.parallel import CHUNKS_PER_WORKER, chunk_slices
from maps.errors import DataError
from maps.geodesy import EARTH_RADIUS_M, haversine_m, local_xy
from maps.location_graph import LocationGraph
from observation_models.odometry import OdometryModel

SUCCESS_M = 5.0
HOLD_STEPS = 5
WITHIN_M = (5.0, 10.0, 25.0, 50.0)
REPORT_AT = 40
NEAR_M = 25.0  # along/across errors are also summarised over the routes this close: the metric precision


def _offset_m(origin_latlon: np.ndarray, latlon: np.ndarray) -> np.ndarray:
    """(…, 2) metres east, north of ``latlon`` from ``origin_latlon`` (local equirectangular)."""
    o = np.asarray(origin_latlon, dtype=np.float64)
    p = np.asarray(latlon, dtype=np.float64)
    dlon = (p[..., 1] - o[..., 1] + 180.0) % 360.0 - 180.0
    east = np.radians(dlon) * EARTH_RADIUS_M * np.cos(np.radians(0.5 * (o[..., 0] + p[..., 0])))
    north = np.radians(p[..., 0] - o[..., 0]) * EARTH_RADIUS_M
    return np.stack([east, north], axis=-1)


def travel_heading_deg(latlon: np.ndarray) -> np.ndarray:
    """(L,) compass heading of travel along a track of (L, 2) lat/lon.

    Central differences inside (from the previous to the next position),
    forward / backward at the ends; where that displacement is zero the
    nearest non-zero one is used. NaN for a track that never moves.
    """
    ll = np.asarray(latlon, dtype=np.float64)
    n = len(ll)
    if n < 2:
        return np.full(n, np.nan)
    nxt = np.minimum(np.arange(n) + 1, n - 1)
    prv = np.maximum(np.arange(n) - 1, 0)
    d = _offset_m(ll[prv], ll[nxt])
    moving = np.hypot(d[:, 0], d[:, 1]) > 1e-6
    if not moving.any():
        return np.full(n, np.nan)
    idx = np.flatnonzero(moving)
    nearest = idx[np.argmin(np.abs(np.arange(n)[:, None] - idx[None, :]), axis=1)]
    d = d[nearest]
    return np.degrees(np.arctan2(d[:, 0], d[:, 1])) % 360.0


def along_across_m(estimate_latlon: np.ndarray, truth_latlon: np.ndarray, truth_heading_deg: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Signed error components along the truth's direction of travel (+ ahead) and across it (+ to the right).

    The error vector is taken in a local east/north frame at the truth
    (equirectangular: exact to well under 1 % for errors below a few km), so
    ``hypot(along, across)`` matches :func:`haversine_m` closely.
    """
    d = _offset_m(truth_latlon, estimate_latlon)
    h = np.radians(np.asarray(truth_heading_deg, dtype=np.float64))
    return d[..., 0] * np.sin(h) + d[..., 1] * np.cos(h), d[..., 0] * np.cos(h) - d[..., 1] * np.sin(h)


@dataclass(frozen=True)
class TrialSequence:
    """One observed route.

    Attributes
    ----------
    truth_latlon
        (L, 2) true positions (degrees).
    observations
        One array (L, ...) per observation model of the trial, in the models' order.
    between
        One array (L-1, ...) per transition model: what was measured between consecutive observations.
    travelled_m
        (L,) true distance travelled up to each observation (0 at the first).
    name
        Identifier (e.g. the test-route index).
    truth_heading_deg
        (L,) true compass heading of travel (e.g. the panoramas' yaw), or None:
        then :meth:`heading` estimates it from consecutive truth positions.
    """

    truth_latlon: np.ndarray
    observations: list[np.ndarray]
    between: list[np.ndarray]
    travelled_m: np.ndarray
    name: str = ""
    truth_heading_deg: np.ndarray | None = None

    @property
    def length(self) -> int:
        return int(self.truth_latlon.shape[0])

    def heading(self) -> np.ndarray:
        """(L,) the true heading of travel: ``truth_heading_deg``, or :func:`travel_heading_deg` of the truth."""
        if self.truth_heading_deg is None:
            return travel_heading_deg(self.truth_latlon)
        h = np.asarray(self.truth_heading_deg, dtype=np.float64)
        if h.shape != (len(self.truth_latlon),) or not np.all(np.isfinite(h)):
            raise DataError(f"route {self.name!r}: truth_heading_deg: expected {len(self.truth_latlon)} finite "
                            f"compass degrees, got shape {h.shape}")
        return h


def truth_graph(latlon: np.ndarray, heading: np.ndarray, like: LocationGraph | None = None,
                matched: np.ndarray | None = None) -> LocationGraph:
    """The true poses of a sequence as a location graph (a chain), so any model can simulate at the truth.

    Each observation is one state: its true position and heading. Map-derived
    attributes (BSD bits, raw measurements) are copied from the ``matched``
    states of ``like`` (the map state at the truth) where given, else zero.
    """
    from maps.location_graph import csr_from_lists

    n = latlon.shape[0]
    ip, ix = csr_from_lists([[i + 1] for i in range(n - 1)] + [[]])
    bsd = np.zeros((n, 4), dtype=np.uint8)
    raw: dict[str, np.ndarray] = {}
    if like is not None and matched is not None:
        ok = matched >= 0
        bsd[ok] = like.bsd[matched[ok]]
        for key, values in like.raw.items():
            col = np.full(n, np.nan)
            col[ok] = values[matched[ok]]
            raw[key] = col
    return LocationGraph(xy=local_xy(latlon), heading=np.asarray(heading, dtype=np.float64) % 360.0,
                         succ_indptr=ip, succ_indices=ix, bsd=bsd, latlon=latlon, raw=raw, name="truth")


def simulate_sequence(truth: LocationGraph, steps_m: np.ndarray, observation_models: Sequence[Any],
                      transition_models: Sequence[Any], rng: np.random.Generator) -> tuple[list[Any], list[Any]]:
    """What the models' sensors observe along a true sequence (a chain graph from :func:`truth_graph`).

    Observations are simulated at every true pose; transition measurements
    along every true move (from one pose to the next, length ``steps_m``).
    """
    from evaluation.simulate import simulate_between, simulate_observations
    from observation_models.base import Moves

    n = truth.n_states
    states = np.arange(n)[None, :]
    obs = [o[0] for o in simulate_observations(observation_models, truth, states, rng)]
    moves = Moves(truth, np.arange(n - 1), np.arange(1, n), np.asarray(steps_m, dtype=np.float64))
    between = [b[0] for b in simulate_between(transition_models, moves, (1, n - 1), rng)]
    return obs, between


def localise_sequence(filt: Any, sequence: TrialSequence, mode_radius_m: float = 10.0,
                      keep_top: int = 0) -> TrialRun:
    """Run one sequence through a filter (``reset``, then ``step`` per observation) and collect its estimates.

    The estimate after each observation is the posterior mean of the best
    mode (:meth:`mapfilter.belief.Belief.mode_position`); the run also keeps
    the mode's mass, which the metric smoother needs (:func:`smooth_run`),
    and with ``keep_top`` the posterior's ``keep_top`` heaviest states per
    step (for the viewer and GeoJSON outputs).
    """
    import time

    filt.reset()
    n = sequence.length
    est = np.empty((n, 2))
    states = np.empty(n, dtype=np.int64)
    mass = np.empty(n)
    top: list[tuple[np.ndarray, np.ndarray]] = []
    resets = 0
    single_obs = len(sequence.observations) == 1
    single_between = len(sequence.between) == 1
    t0 = time.perf_counter()
    for m in range(n):
        obs = [o[m] for o in sequence.observations]
        between = None if m == 0 or not sequence.between else [b[m - 1] for b in sequence.between]
        belief = filt.step(obs[0] if single_obs else obs,
                           between[0] if between is not None and single_between else between)
        est[m], states[m] = belief.mode_position(mode_radius_m), belief.argmax
        mass[m] = belief.mode(mode_radius_m)[1]
        resets += int(belief.reinitialised)
        if keep_top:
            top.append(belief.top_k(keep_top))
    return TrialRun(estimate_latlon=est, estimate_state=states, seconds=time.perf_counter() - t0,
                    reinitialised=resets, mode_mass=mass, posterior_top=top or None)


def odometry_reach(sequences: Sequence[TrialSequence], odometry: OdometryModel, spacing_m: float,
                   index: int = 0) -> float:
    """How far an odometry motion must reach so that no measured step is truncated by the map's reach.

    The filter's odometry model gives weight up to ``cutoff_sigmas`` σ beyond
    each measurement; the reach covers that for the longest measured step
    (``sequence.between[index]``), plus one map spacing.
    """
    longest = max(float(np.max(s.between[index], initial=0.0)) for s in sequences)
    return longest + odometry.cutoff_sigmas * odometry.sigma(longest) + max(float(spacing_m), 1.0)


def smooth_run(run: TrialRun, sequence: TrialSequence, graph: LocationGraph, odometry: int = 0,
               compass: tuple[int, float] | None = None, heading_change: tuple[int, float] | None = None,
               dominant_mass: float = 0.5, **smoother_options: Any) -> np.ndarray:
    """(L, 2) lat/lon of the fixed-lag metric smoother fed with a run (causal: what a live user sees).

    Each step gives the smoother the run's best-mode position, the heading of
    its most probable state (the road's direction), the measured odometry
    (``sequence.between[odometry]``) and, where given as (index, σ), the
    compass reading (``sequence.observations[index]``) and the measured
    heading change (``sequence.between[index]``). Smoothing runs while the
    mode holds at least ``dominant_mass`` of the posterior.
    """
    from mapfilter.smoothing import LocalFrame, StepInput, smooth_track

    if graph.latlon is None:
        raise DataError(f"{graph.name}: smoothing needs a map with lat/lon")
    frame = LocalFrame(tuple(np.mean(graph.latlon, axis=0)))
    xy = frame.to_xy(run.estimate_latlon)
    mass = run.mode_mass if run.mode_mass is not None else np.ones(len(xy))
    inputs = []
    for k in range(len(xy)):
        extra: dict[str, Any] = {}
        if compass is not None:
            extra.update(compass_deg=float(sequence.observations[compass[0]][k]), compass_sigma_deg=compass[1])
        if heading_change is not None and k > 0:
            extra.update(heading_change_deg=float(sequence.between[heading_change[0]][k - 1]),
                         heading_change_sigma_deg=heading_change[1])
        inputs.append(StepInput(xy=xy[k], road_heading_deg=float(graph.heading[run.estimate_state[k]]),
                                odometry_m=None if k == 0 else float(sequence.between[odometry][k - 1]),
                                dominant=bool(mass[k] >= dominant_mass), **extra))
    return frame.to_latlon(smooth_track(inputs, causal=True, **smoother_options))


@dataclass
class TrialRun:
    """Estimates along one observation sequence.

    Attributes
    ----------
    estimate_latlon
        (L, 2) estimated position after each observation.
    estimate_state
        (L,) the most probable state after each observation.
    seconds
        Wall time of the filtering.
    reinitialised
        How often the belief collapsed and was re-initialised.
    mode_mass
        (L,) posterior mass of the best mode after each observation.
    smoothed_latlon
        (L, 2) the metric smoother's estimate after each observation, when run.
    posterior_top
        Per step, the (states, probabilities) of the posterior's heaviest states, when kept.
    """

    estimate_latlon: np.ndarray
    estimate_state: np.ndarray
    seconds: float
    reinitialised: int = 0
    mode_mass: np.ndarray | None = None
    smoothed_latlon: np.ndarray | None = None
    posterior_top: list[tuple[np.ndarray, np.ndarray]] | None = None


@dataclass(frozen=True)
class TrialScores:
    """Scores of one estimate over a set of routes.

    Attributes
    ----------
    summary
        JSON-ready figures (lists and rounded floats, None where undefined).
    errors_m, along_m, across_m
        (R, L) distance to the truth, and its signed components along the
        truth's direction of travel (+ ahead) and across it (+ right).
    travelled_m
        (R, L) true distance travelled up to each observation.
    localised_at_m
        (R,) distance travelled when each route is first localised (inf if never).
    """

    summary: dict[str, Any]
    errors_m: np.ndarray
    along_m: np.ndarray
    across_m: np.ndarray
    travelled_m: np.ndarray
    localised_at_m: np.ndarray


def _num(v: float, digits: int) -> float | None:
    return round(float(v), digits) if np.isfinite(v) else None


def _median(values: np.ndarray) -> float:
    """Median of the finite values; NaN when none (no warning)."""
    v = values[np.isfinite(values)]
    return float(np.median(v)) if len(v) else float("nan")


def _columns(fn: Any, a: np.ndarray, mask: np.ndarray | None = None, digits: int = 3) -> list[float | None]:
    out = []
    for m in range(a.shape[1]):
        col = a[:, m] if mask is None else a[mask[:, m], m]
        out.append(_num(fn(col), digits))
    return out


def _key(k: float) -> str:
    return f"within_{k:g}m"


def _stack_estimates(estimates: np.ndarray | Sequence[np.ndarray], n_routes: int, n_steps: int) -> np.ndarray:
    if len(estimates) != n_routes:
        raise DataError(f"estimates: expected one track per route ({n_routes}), got {len(estimates)}")
    out = np.empty((n_routes, n_steps, 2))
    for i, e in enumerate(estimates):
        e = np.asarray(e, dtype=np.float64)
        if e.ndim != 2 or e.shape[1] != 2 or len(e) < n_steps:
            raise DataError(f"estimates[{i}]: expected ({n_steps}, 2) lat/lon, got shape {e.shape}")
        if not np.all(np.isfinite(e[:n_steps])):
            raise DataError(f"estimates[{i}]: NaN or infinite lat/lon at step "
                            f"{int(np.flatnonzero(~np.isfinite(e[:n_steps]).all(axis=1))[0])}")
        out[i] = e[:n_steps]
    return out


def score_estimates(estimates_latlon: np.ndarray | Sequence[np.ndarray], sequences: Sequence[TrialSequence],
                    success_m: float = SUCCESS_M, hold: int = HOLD_STEPS, within_m: Sequence[float] = WITHIN_M,
                    report_at: int = REPORT_AT, near_m: float = NEAR_M) -> TrialScores:
    """Score lat/lon estimates, one track per route, against the routes' truth.

    Parameters
    ----------
    estimates_latlon
        (R, L, 2) array, or R arrays of (≥ L, 2): the estimate after each observation.
    sequences
        The R routes; all are scored over the shortest one's L observations.
    success_m, hold
        A route is *localised* at the first observation from which the
        estimate is within ``success_m`` and stays so for the next ``hold``
        observations; the distance travelled up to it is reported as the
        distance by which 50 % / 80 % of all routes are localised (None when
        fewer ever are) and the share of routes ever localised.
    within_m
        Distances for the per-step shares ``within_<k>m``.
    report_at
        The route length of the ``at_route_length`` summary (the last
        observation when the routes are shorter).
    near_m
        Along/across errors are summarised over all routes and, as
        ``*_near_m``, over the routes within this distance at that step.

    Returns
    -------
    TrialScores
        ``summary`` holds, per route length: ``within_<k>m`` shares,
        ``median_error_m``, ``median_along_road_m`` / ``median_across_road_m``
        (median absolute components) and their ``*_near_m`` versions; the
        ``at_route_length`` digest; ``distance_to_localise_m``.
    """
    if not sequences:
        raise DataError("trial: no route to score")
    if not (np.isfinite(success_m) and success_m > 0) or hold < 0 or report_at < 1:
        raise DataError(f"score: expected success_m > 0, hold >= 0 and report_at >= 1, got "
                        f"{success_m}, {hold}, {report_at}")
    n_steps = min(s.length for s in sequences)
    est = _stack_estimates(estimates_latlon, len(sequences), n_steps)
    truth = np.stack([np.asarray(s.truth_latlon, dtype=np.float64)[:n_steps] for s in sequences])
    heading = np.stack([s.heading()[:n_steps] for s in sequences])
    errors = haversine_m(est, truth)
    along, across = along_across_m(est, truth, heading)
    travelled = np.stack([np.asarray(s.travelled_m, dtype=np.float64)[:n_steps] for s in sequences])

    within = errors <= success_m
    first = np.full(len(sequences), np.inf)  # distance travelled when each route is first localised
    for i in range(len(sequences)):
        for m in range(n_steps - hold):
            if within[i, m:m + hold + 1].all():
                first[i] = travelled[i, m]
                break

    def pct(q: float) -> float | None:
        # the distance by which q % of all routes are localised; None if fewer ever are
        ranked = np.sort(first)
        return _num(ranked[min(int(np.ceil(q / 100.0 * len(ranked))) - 1, len(ranked) - 1)], 2)

    near = errors <= near_m
    abs_along, abs_across = np.abs(along), np.abs(across)
    summary: dict[str, Any] = {"route_length": list(range(1, n_steps + 1))}
    for k in within_m:
        summary[_key(k)] = [round(float(v), 6) for v in (errors <= k).mean(axis=0)]
    summary["median_error_m"] = _columns(_median, errors)
    summary["median_along_road_m"] = _columns(_median, abs_along)
    summary["median_across_road_m"] = _columns(_median, abs_across)
    summary["near_m"] = near_m
    summary["median_along_road_near_m"] = _columns(_median, abs_along, near)
    summary["median_across_road_near_m"] = _columns(_median, abs_across, near)
    at = min(report_at, n_steps) - 1
    nr = near[:, at]
    summary["at_route_length"] = {
        "route_length": at + 1,
        **{_key(k): round(float(np.mean(errors[:, at] <= k)), 6) for k in within_m},
        "median_error_m": summary["median_error_m"][at],
        "median_along_road_m": summary["median_along_road_m"][at],
        "median_across_road_m": summary["median_across_road_m"][at],
        "near_share": round(float(nr.mean()), 6),
        "median_along_road_near_m": summary["median_along_road_near_m"][at],
        "median_across_road_near_m": summary["median_across_road_near_m"][at],
        "median_signed_along_road_near_m": _num(_median(along[nr, at]), 3),  # < 0: the estimate lags behind
        "rms_along_road_near_m": _num(np.sqrt(np.mean(along[nr, at] ** 2)) if nr.any() else np.nan, 3),
        "rms_across_road_near_m": _num(np.sqrt(np.mean(across[nr, at] ** 2)) if nr.any() else np.nan, 3),
    }
    summary["distance_to_localise_m"] = {"p50": pct(50), "p80": pct(80),
                                         "localised_share": round(float(np.isfinite(first).mean()), 6)}
    return TrialScores(summary=summary, errors_m=errors, along_m=along, across_m=across, travelled_m=travelled,
                       localised_at_m=first)


class HasEstimate(Protocol):
    """What :func:`score` reads from a run: its estimate, and optionally a smoothed one."""

    estimate_latlon: np.ndarray


def smoothed_estimates(runs: Sequence[Any]) -> list[np.ndarray] | None:
    """The runs' ``smoothed_latlon`` tracks when every run carries one, None when none does."""
    tracks = [getattr(r, "smoothed_latlon", None) for r in runs]
    if all(t is None for t in tracks):
        return None
    if any(t is None for t in tracks):
        raise DataError("runs: some carry a smoothed estimate (smoothed_latlon) and some do not")
    return tracks  # type: ignore[return-value]


def score(runs: Sequence[HasEstimate], sequences: Sequence[TrialSequence], success_m: float = SUCCESS_M,
          hold: int = HOLD_STEPS) -> dict[str, Any]:
    """:func:`score_estimates` of filter runs, as a dict (the pre-smoothing interface).

    The filtered estimate's summary is at the top level, with its (R, L)
    ``errors_m`` and ``travelled_m`` and (R,) ``localised_at_m`` arrays (pop
    them before writing JSON). When the runs carry ``smoothed_latlon``, the
    smoothed estimate's summary is under ``"smoothed"`` (JSON-ready).
    """
    if not runs:
        raise DataError("trial: no route to score")
    filtered = score_estimates([r.estimate_latlon for r in runs], sequences, success_m, hold)
    out: dict[str, Any] = dict(filtered.summary)
    smoothed = smoothed_estimates(runs)
    if smoothed is not None:
        out["smoothed"] = score_estimates(smoothed, sequences, success_m, hold).summary
    out.update(errors_m=filtered.errors_m, travelled_m=filtered.travelled_m, localised_at_m=filtered.localised_at_m)
    return out


def format_scores(summary: dict[str, Any], steps: Sequence[int] = (10, 20, 40), label: str = "") -> list[str]:
    """The printout of one summary (and of its ``"smoothed"`` one when present), one line per figure."""
    n = len(summary["route_length"])
    at_steps = [s for s in steps if s <= n] or [n]
    lead = f"  {label}" if label else "  "
    lines = []
    for key in sorted((k for k in summary if k.startswith("within_")), key=lambda k: float(k[7:-1])):
        lines.append(f"{lead}within {key[7:-1]} m (% of routes) at L="
                     + ", ".join(f"{s}: {100 * summary[key][s - 1]:.1f}" for s in at_steps))
    lines.append(f"{lead}median error (m) at L=" + ", ".join(f"{s}: {_fmt(summary['median_error_m'][s - 1])}"
                                                             for s in at_steps))
    a = summary["at_route_length"]
    lines.append(f"{lead}at L={a['route_length']}: median |along| {_fmt(a['median_along_road_m'])} m, |across| "
                 f"{_fmt(a['median_across_road_m'])} m; of the {100 * a['near_share']:.1f} % within "
                 f"{summary['near_m']:g} m: along {_fmt(a['median_along_road_near_m'])} m, across "
                 f"{_fmt(a['median_across_road_near_m'])} m")
    d = summary["distance_to_localise_m"]
    lines.append(f"{lead}distance travelled to localise: p50 {_fmt(d['p50'])} m, p80 {_fmt(d['p80'])} m "
                 f"({100 * d['localised_share']:.1f} % of routes ever localised)")
    if "smoothed" in summary:
        lines += format_scores(summary["smoothed"], steps, label="smoothed: ")
    return lines


def _fmt(v: float | None) -> str:
    return "—" if v is None else f"{v:.1f}"


def _localise_chunk(filt: Any, sequences: Sequence[TrialSequence], keep: Sequence[int],
                    mode_radius_m: float) -> list[TrialRun]:
    own = filt.copy()  # the worker's threads share the filter sent to it: each job steps a belief of its own
    return [localise_sequence(own, s, mode_radius_m, keep_top=k) for s, k in zip(sequences, keep)]


def localise_all(filt: Any, sequences: Sequence[TrialSequence], runner: Any = None, keep_top: int = 0,
                 keep_index: int = 0, mode_radius_m: float = 10.0, progress: bool = True,
                 desc: str = "trial") -> list[TrialRun]:
    """:func:`~evaluation.dense.trial.localise_sequence` over every sequence, here or on ``runner``'s cluster.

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
