"""Dense-map trials: real (or simulated) observation sequences localised on a 1–2 m map.

Images and map locations no longer correspond one to one: the user observes
at continuous positions 8–16 m apart, the map has a state every 1–2 m, the
filter moves by odometry (the measured distance between observations), and
each estimate is scored by its distance to the truth (≤ 5 m counts), as in
the thesis §6.3.3.

The pieces:

* :class:`TrialSequence` — one route: true lat/lon, what each observation
  model observed and what each transition model measured between observations;
* :func:`truth_graph` and :func:`simulate_sequence` — simulated sensors (a
  compass, a heading-change sensor, odometry) at the true poses, through the
  models' own ``simulate``;
* the filters of :mod:`mapfilter` (histogram and particle filter moved by
  :class:`mapfilter.odometry.OdometryMotion`);
* :func:`score` — errors, share within 5 m per step, distance travelled to
  localise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from maps.errors import DataError
from maps.geodesy import haversine_m, local_xy
from maps.location_graph import LocationGraph

SUCCESS_M = 5.0
HOLD_STEPS = 5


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
    """

    estimate_latlon: np.ndarray
    estimate_state: np.ndarray
    seconds: float
    reinitialised: int = 0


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
        (L,) true heading of travel (degrees), when known.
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


def localise_sequence(filt: Any, sequence: TrialSequence, mode_radius_m: float = 10.0) -> TrialRun:
    """Run one sequence through a filter (``reset``, then ``step`` per observation) and collect its estimates.

    The estimate after each observation is the posterior mean of the best
    mode (:meth:`mapfilter.belief.Belief.mode_position`).
    """
    import time

    filt.reset()
    n = sequence.length
    est = np.empty((n, 2))
    states = np.empty(n, dtype=np.int64)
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
        resets += int(belief.reinitialised)
    return TrialRun(estimate_latlon=est, estimate_state=states, seconds=time.perf_counter() - t0,
                    reinitialised=resets)


def score(runs: Sequence[TrialRun], sequences: Sequence[TrialSequence], success_m: float = SUCCESS_M,
          hold: int = HOLD_STEPS) -> dict[str, Any]:
    """Per-step share within ``success_m``, median error, and distance travelled to localise.

    A route is *localised* at the first observation from which the estimate is
    within ``success_m`` and stays so for the next ``hold`` observations; the
    distance travelled up to that observation is reported as percentiles (None
    when fewer routes than the percentile ever localise).
    """
    if not runs:
        raise DataError("trial: no route to score")
    n_steps = min(s.length for s in sequences)
    errors = np.stack([haversine_m(r.estimate_latlon[:n_steps], s.truth_latlon[:n_steps])
                       for r, s in zip(runs, sequences)])
    within = errors <= success_m
    travelled = np.full(len(runs), np.inf)  # distance travelled when each route is first localised
    for i, s in enumerate(sequences):
        for m in range(n_steps - hold):
            if within[i, m:m + hold + 1].all():
                travelled[i] = s.travelled_m[m]
                break

    def pct(q: float) -> float | None:
        # the distance by which q % of all routes are localised; None if fewer ever are
        ranked = np.sort(travelled)
        v = ranked[min(int(np.ceil(q / 100.0 * len(ranked))) - 1, len(ranked) - 1)]
        return round(float(v), 2) if np.isfinite(v) else None

    return {
        "route_length": list(range(1, n_steps + 1)),
        "within_5m": [round(float(v), 6) for v in within.mean(axis=0)],
        "median_error_m": [round(float(v), 3) for v in np.median(errors, axis=0)],
        "distance_to_localise_m": {"p50": pct(50), "p80": pct(80),
                                   "localised_share": round(float(np.isfinite(travelled).mean()), 6)},
        "errors_m": errors,
        "travelled_m": np.stack([s.travelled_m[:n_steps] for s in sequences]),
        "localised_at_m": travelled,
    }
