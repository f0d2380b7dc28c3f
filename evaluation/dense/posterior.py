"""Is the dense trial's posterior what it says it is: the probability it reports, and its "localised" flag, checked.

A dense-map filter reports, at every observation, the most probable state and
the *mode probability*: the posterior mass within ``mode_radius_m`` of that
state (``mapfilter localise`` prints it as ``mode_probability``). Read as a
probability, it says "the truth lies within ``mode_radius_m`` of the reported
state with this probability". :func:`posterior_record` checks that on routes
with ground truth, and the precision of the *localised* flag (the rule
:func:`localised_flags`, the one ``localise`` raises): among the observations
it flags, how many estimates are within 5 m / within the mode radius.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from evaluation.calibration.reliability import posterior_calibration
from evaluation.dense.scores import SUCCESS_M
from evaluation.dense.sequence import TrialSequence
from maps.geodesy import haversine_m
from maps.location_graph import LocationGraph

#: the localised flag: the best mode held at least this much of the posterior ...
LOCALISED_MASS = 0.5
#: ... for this many observations in a row
LOCALISED_HOLD = 5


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


def posterior_record(runs: Sequence[Any], sequences: Sequence[TrialSequence], graph: LocationGraph,
                     mode_radius_m: float, estimates_latlon: Sequence[np.ndarray] | None = None) -> dict[str, Any]:
    """``per_step``, ``posterior_calibration`` and ``localised_flag`` of a trial's runs (JSON-ready).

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
    return {
        "per_step": {"estimate": [s.tolist() for s in states], "probability": _rounded(mass),
                     "what": f"estimate: the most probable state; probability: its mode's mass "
                             f"(within {mode_radius_m:g} m)"},
        "posterior_calibration": calibration,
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
