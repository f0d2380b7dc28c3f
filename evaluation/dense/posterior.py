"""Is the dense trial's posterior what it says it is: the probability it reports, and its "localised" flag, checked.

A dense-map filter reports, at every observation, the most probable state and
the *mode probability*: the posterior mass within ``mode_radius_m`` of that
state (``mapfilter localise`` prints it as ``mode_probability``). Read as a
probability, it says "the truth lies within ``mode_radius_m`` of the reported
state with this probability". :func:`posterior_record` checks that on routes
with ground truth, and the precision of the *localised* flag (the rule
:func:`localised_flags`, the one ``localise`` raises): among the observations
it flags, how many estimates are within 5 m / within the mode radius.

The truth is a position in the world, the posterior a distribution over the
map's states. Where the world and the map disagree (a panorama off every road
of the extract, or several metres beside its centreline), no filter can be
right, however calibrated. So the same probability is also checked against
the truth's *map state* (``posterior_calibration_on_map``): the state the
trial's fit scores as the true one (:func:`matched_truth`: the nearest state
within 15 m heading the truth's way), steps without one left out and counted.
The difference between the two blocks is what the map costs; what remains in
the second is the filter's and its models'.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from evaluation.calibration.reliability import posterior_calibration
from evaluation.dense.inputs import MATCH_HEADING_DEG, OFF_ROAD_M
from evaluation.dense.scores import SUCCESS_M
from evaluation.dense.sequence import TrialSequence
from maps.geodesy import haversine_m
from maps.location_graph import LocationGraph
from maps.matching import match_states

#: the localised flag: the best mode held at least this much of the posterior ...
LOCALISED_MASS = 0.5
#: ... for this many observations in a row
LOCALISED_HOLD = 5
#: a truth's map state: the nearest state within this distance (m) heading its way within ON_MAP_HEADING_DEG,
#: the limits a panorama is matched by (:func:`evaluation.dense.inputs.matched_states`)
ON_MAP_M, ON_MAP_HEADING_DEG = OFF_ROAD_M, MATCH_HEADING_DEG


def localised_run(run: int, mode_mass: float, mass: float = LOCALISED_MASS) -> int:
    """The run of observations whose mode held ``mass``, after one with ``mode_mass``: the one rule behind the
    *localised* flag, which is raised while the run is at least :data:`LOCALISED_HOLD` (``localise`` steps it
    live; :func:`localised_flags` over a whole route)."""
    return run + 1 if mode_mass >= mass else 0


def localised_flags(mode_mass: np.ndarray, mass: float = LOCALISED_MASS, hold: int = LOCALISED_HOLD) -> np.ndarray:
    """(L,) the localised flag at each observation: the mode's mass was >= ``mass`` for the last ``hold`` ones."""
    flags = np.zeros(len(mode_mass), dtype=bool)
    run = 0
    for m, value in enumerate(np.asarray(mode_mass, dtype=np.float64)):
        run = localised_run(run, float(value), mass)
        flags[m] = run >= hold
    return flags


def _rounded(rows: Sequence[np.ndarray], digits: int = 6) -> list[list[float]]:
    return [[float(f"{v:.{digits}g}") for v in row] for row in rows]


def matched_truth(sequences: Sequence[TrialSequence], graph: LocationGraph) -> list[np.ndarray]:
    """(L,) per sequence: the map state of the truth at each step, the nearest within :data:`ON_MAP_M` heading
    the truth's way (within :data:`ON_MAP_HEADING_DEG`); -1 where no state does (off the map). The trial's fit
    scores these as the true states (:mod:`evaluation.dense.fit`)."""
    if not sequences:
        return []
    latlon = np.concatenate([np.asarray(s.truth_latlon, dtype=np.float64) for s in sequences])
    heading = np.concatenate([s.heading() for s in sequences])
    states = match_states(graph, latlon, heading, ON_MAP_M, ON_MAP_HEADING_DEG).state  # one tree for all
    return np.split(states, np.cumsum([s.length for s in sequences])[:-1])


def _on_map_calibration(mass: np.ndarray, states: np.ndarray, truth: np.ndarray, graph: LocationGraph,
                        mode_radius_m: float) -> dict[str, Any]:
    """The mode probability against "the truth's map state lies within the radius of the estimate"."""
    assert graph.latlon is not None
    on = truth >= 0
    what = (f"probability: as posterior_calibration; correct: the truth's map state (the nearest state within "
            f"{ON_MAP_M:g} m heading the truth's way within {ON_MAP_HEADING_DEG:g} degrees, the state the trial's "
            f"fit scores) lies within {mode_radius_m:g} m of the most probable state; steps whose truth has no "
            "map state are left out")
    if not on.any():
        return {"n": 0, "left_out": int(on.size), "what": what}
    hit = haversine_m(graph.latlon[states[on]], graph.latlon[truth[on]]) <= mode_radius_m
    out = posterior_calibration(mass[on], hit)
    out["left_out"] = int((~on).sum())
    out["what"] = what
    return out


def posterior_record(runs: Sequence[Any], sequences: Sequence[TrialSequence], graph: LocationGraph,
                     mode_radius_m: float, estimates_latlon: Sequence[np.ndarray] | None = None) -> dict[str, Any]:
    """``per_step``, ``posterior_calibration`` (and ``_on_map``) and ``localised_flag`` of a trial's runs (JSON-ready).

    Parameters
    ----------
    runs
        The trial's runs (``estimate_state``, ``mode_mass`` per step).
    sequences
        Their ground truth (``truth_latlon``).
    graph
        The dense map (the states' lat/lon).
    mode_radius_m
        The radius of the mode whose mass is the reported probability.
    estimates_latlon
        The scored estimates (default each run's ``estimate_latlon``), for the flag's precision.
    """
    assert graph.latlon is not None
    states = [np.asarray(r.estimate_state, dtype=np.int64) for r in runs]
    mass = [np.clip(np.asarray(r.mode_mass, dtype=np.float64), 0.0, 1.0) for r in runs]
    truth = [np.asarray(s.truth_latlon, dtype=np.float64) for s in sequences]
    # the claim: the truth lies within mode_radius_m of the reported (most probable) state
    hit = [haversine_m(graph.latlon[st], t) <= mode_radius_m for st, t in zip(states, truth)]
    est = estimates_latlon if estimates_latlon is not None else [r.estimate_latlon for r in runs]
    err = [haversine_m(np.asarray(e, dtype=np.float64), t) for e, t in zip(est, truth)]
    flags = [localised_flags(m) for m in mass]
    flagged = np.concatenate(flags)
    err_all = np.concatenate(err)
    n_flagged = int(flagged.sum())

    def precision(within: float) -> float | None:
        return round(float((err_all[flagged] <= within).mean()), 6) if n_flagged else None

    calibration = posterior_calibration(np.concatenate(mass), np.concatenate(hit))
    calibration["what"] = (f"probability: the posterior mass within {mode_radius_m:g} m of the most probable state "
                           f"(localise's mode_probability); correct: the truth lies within {mode_radius_m:g} m of "
                           "that state")
    within_5 = err_all <= SUCCESS_M
    on_map = _on_map_calibration(np.concatenate(mass), np.concatenate(states),
                                 np.concatenate(matched_truth(sequences, graph)), graph, mode_radius_m)
    return {
        "per_step": {"estimate": [s.tolist() for s in states], "probability": _rounded(mass),
                     "what": f"estimate: the most probable state; probability: its mode's mass "
                             f"(within {mode_radius_m:g} m)"},
        "posterior_calibration": calibration,
        "posterior_calibration_on_map": on_map,
        "localised_flag": {
            "rule": f"the best mode held >= {LOCALISED_MASS:g} of the posterior for {LOCALISED_HOLD} observations "
                    "in a row (as mapfilter localise flags it)",
            "observations": int(flagged.size), "flagged": n_flagged,
            f"precision_within_{SUCCESS_M:g}m": precision(SUCCESS_M),
            f"precision_within_{mode_radius_m:g}m": precision(mode_radius_m),
            f"recall_within_{SUCCESS_M:g}m": (round(float(flagged[within_5].mean()), 6) if within_5.any() else None),
            "routes_ever_flagged": int(sum(bool(f.any()) for f in flags)),
        },
    }
