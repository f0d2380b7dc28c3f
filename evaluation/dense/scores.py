"""Scores of a dense-map trial: distance to the truth per step, within 5 / 10 / 25 / 50 m, along / across the road.

* :func:`score_estimates` — for any (R, L, 2) lat/lon estimates: errors, the
  share within 5 / 10 / 25 / 50 m per step, the error along and across the
  truth's road, the distance travelled to localise; :func:`score` — the same
  for filter runs (and their smoothed estimate when they carry one);
* :func:`held_within` — the one rule of a *held* estimate: within ``SUCCESS_M``
  for ``HOLD_STEPS`` + 1 observations in a row (localised, and :func:`recovery`);
* :func:`headline`, :func:`format_scores` — the table row and the printout.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from evaluation.dense.sequence import TrialSequence, along_across_m
from maps.errors import DataError
from maps.geodesy import haversine_m

SUCCESS_M = 5.0
HOLD_STEPS = 5
WITHIN_M = (5.0, 10.0, 25.0, 50.0)
REPORT_AT = 40
NEAR_M = 25.0  # along/across errors are also summarised over the routes this close: the metric precision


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


def held_within(errors_m: np.ndarray, within_m: float = SUCCESS_M, hold: int = HOLD_STEPS) -> np.ndarray:
    """(R, L) True at each observation from which the estimate stays within ``within_m`` for the next ``hold``
    observations too (``hold`` + 1 in a row): the one rule of a held estimate, for "localised" and recovery."""
    within = np.atleast_2d(np.asarray(errors_m)) <= within_m
    held = np.zeros_like(within)
    n = within.shape[1]
    if n > hold:
        runs = np.ones((within.shape[0], n - hold), dtype=bool)
        for k in range(hold + 1):
            runs &= within[:, k:n - hold + k]
        held[:, :n - hold] = runs
    return held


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

    held = held_within(errors, success_m, hold)
    localised = held.any(axis=1)  # distance travelled when each route is first localised
    first = np.where(localised, travelled[np.arange(len(sequences)), np.argmax(held, axis=1)], np.inf)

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


def recovery(errors_m: np.ndarray, lost_m: float = 25.0, found_m: float = SUCCESS_M, hold: int = HOLD_STEPS
             ) -> dict[str, int]:
    """How many routes lost a track they had held (error > ``lost_m`` after ``hold`` + 1 steps within ``found_m``),
    and how many of those found it again (``hold`` + 1 steps within ``found_m`` once more)."""
    lost = recovered = 0
    held = held_within(errors_m, found_m, hold)
    for e, h in zip(np.asarray(errors_m), held):
        starts = np.flatnonzero(h)
        if not starts.size:
            continue
        after = np.flatnonzero(e[starts[0]:] > lost_m)
        if not after.size:
            continue
        lost += 1
        k = starts[0] + after[0]
        recovered += int(np.any(starts > k))
    return {"lost": lost, "recovered": recovered}


def score_runs(runs: Sequence[HasEstimate], sequences: Sequence[TrialSequence], smoothed: bool
               ) -> tuple[dict[str, Any], np.ndarray, np.ndarray, np.ndarray | None]:
    """(the payload's scores with ``recovery``, errors (R, L) m, distance travelled, the smoothed estimate's errors
    or None) of runs against their sequences' truth."""
    scores = score(runs, sequences)
    errors, travelled = scores.pop("errors_m"), scores.pop("travelled_m")
    scores.pop("localised_at_m")
    scores["recovery"] = recovery(errors)
    smoothed_errors = (score_estimates([r.smoothed_latlon for r in runs], sequences).errors_m if smoothed else None)
    return scores, errors, travelled, smoothed_errors


def headline(payload: Mapping[str, Any]) -> dict[str, float | None]:
    """The table row of a payload: % within 5 / 10 / 25 / 50 m at L = 40, % ever localised, median error."""
    a = payload["at_route_length"]
    return {"within_5m": round(100 * a["within_5m"], 1), "within_10m": round(100 * a["within_10m"], 1),
            "within_25m": round(100 * a["within_25m"], 1),
            "within_50m": round(100 * a["within_50m"], 1),
            "ever_localised": round(100 * payload["distance_to_localise_m"]["localised_share"], 1),
            "median_error_m": a["median_error_m"]}


def standard_error_pct(share_pct: float, n: int) -> float:
    """Binomial standard error (percentage points) of a share of ``n`` routes."""
    p = share_pct / 100.0
    return round(100.0 * float(np.sqrt(p * (1 - p) / max(n, 1))), 1)
