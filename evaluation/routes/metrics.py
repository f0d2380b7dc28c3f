"""Accuracy metrics of localisation results against true routes.

* :func:`top1_current` — the estimated current state is the true one;
* :func:`last_k_hits` — the published criterion: the best route's last 5 states are the truth's;
* :func:`localisation` — the bootstrapping ("localised") metric of the thesis, for any method.

The bootstrapping metric:

A method's output at step m is *consistent* with step m-1 when

* route-producing methods (``best_routes`` given): the best route after step m
  contains at least ``overlap`` (80 %) of the last ``window`` states of the
  best route after step m-1 (:func:`mapfilter.thesis_matcher.route_overlap`);
* filters (estimates only): the estimate after step m is the estimate after
  step m-1 or one of its successors on the graph, i.e. successive estimates
  form a path, which is what an 80 % overlap of best routes means when the
  "route" is the track of estimates.

The criterion *fires* at the first step from which the output has been
consistent for ``hold`` (5) successive steps; from then on the method counts
as bootstrapped. A route is **localised at step m** when the criterion has fired
at some step ≤ m *and* the estimated current state at m is the true one, so
a fix at the wrong place never counts. ``localised[L-1]`` is then the share of
routes localised within L locations. ``false_fix`` is the share of routes whose
criterion first fired at a wrong estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapfilter.thesis_matcher import first_bootstrapped, route_overlap
from maps.location_graph import LocationGraph

PUBLISHED_OVERLAP = 5  # the published criterion compares the last 5 locations


def top1_current(estimates: np.ndarray, true_routes: np.ndarray) -> np.ndarray:
    """(L,) share of routes whose estimated current state equals the true one at each step."""
    return (np.asarray(estimates) == np.asarray(true_routes)).mean(axis=0)


def last_k_hits(best_routes: np.ndarray, true_routes: np.ndarray, k: int = PUBLISHED_OVERLAP) -> np.ndarray:
    """(R, L) bool: the best route's last ``k`` states equal the truth (whole route while shorter than k).

    ``best_routes`` is (R, L, L) with ``best_routes[r, m, :m+1]`` the best route after m+1 steps.
    """
    n_routes, n_steps = true_routes.shape
    hits = np.zeros((n_routes, n_steps), dtype=bool)
    for m in range(n_steps):
        lo = max(m - k + 1, 0)
        hits[:, m] = np.all(best_routes[:, m, lo : m + 1] == true_routes[:, lo : m + 1], axis=1)
    return hits

OVERLAP = 0.8
HOLD = 5
WINDOW = 15


def route_consistency(best_routes: np.ndarray, overlap: float = OVERLAP, window: int = WINDOW) -> np.ndarray:
    """(R, L) bool: best route at m overlaps the one at m-1 by ≥ ``overlap`` (False at m = 0)."""
    n_routes, n_steps, _ = best_routes.shape
    out = np.zeros((n_routes, n_steps), dtype=bool)
    for r in range(n_routes):
        for m in range(1, n_steps):
            out[r, m] = route_overlap(best_routes[r, m - 1, :m], best_routes[r, m, : m + 1], window) >= overlap
    return out


def estimate_consistency(estimates: np.ndarray, graph: LocationGraph) -> np.ndarray:
    """(R, L) bool: estimate at m equals, or is a successor of, the estimate at m-1 (False at m = 0)."""
    est = np.asarray(estimates, dtype=np.int64)
    n = graph.n_states
    edges = graph.edge_sources().astype(np.int64) * n + graph.succ_indices.astype(np.int64)
    prev, cur = est[:, :-1], est[:, 1:]
    valid = (prev >= 0) & (cur >= 0)
    step = np.isin(prev * n + cur, edges) | (prev == cur)
    out = np.zeros(est.shape, dtype=bool)
    out[:, 1:] = valid & step
    return out


@dataclass(frozen=True)
class Localisation:
    """The bootstrapping metric of one method on one set of routes.

    Attributes
    ----------
    localised
        (L,) share of routes localised at each step (criterion fired by then, estimate correct).
    fired_step
        (R,) step index at which the criterion first fired (-1 never).
    false_fix
        Share of routes whose criterion first fired at a wrong estimate.
    """

    localised: np.ndarray
    fired_step: np.ndarray
    false_fix: float

    def within(self, length: int) -> float:
        """Share of routes localised within ``length`` locations."""
        return float(self.localised[min(length, self.localised.shape[0]) - 1])


def localisation(estimates: np.ndarray, true_routes: np.ndarray, best_routes: np.ndarray | None = None,
                 graph: LocationGraph | None = None, hold: int = HOLD, overlap: float = OVERLAP,
                 window: int = WINDOW) -> Localisation:
    """Apply the bootstrapping criterion to a method's output (routes if given, else estimates + graph)."""
    if best_routes is not None:
        consistent = route_consistency(best_routes, overlap, window)
    elif graph is not None:
        consistent = estimate_consistency(estimates, graph)
    else:
        raise ValueError("localisation: needs best_routes or the graph")
    fired = np.array([first_bootstrapped(c, hold) for c in consistent], dtype=np.int64)
    correct = np.asarray(estimates) == np.asarray(true_routes)
    steps = np.arange(correct.shape[1])
    on = (fired[:, None] >= 0) & (steps[None, :] >= fired[:, None]) & correct
    wrong_fix = np.array([f >= 0 and not correct[r, f] for r, f in enumerate(fired)], dtype=bool)
    return Localisation(localised=on.mean(axis=0), fired_step=fired, false_fix=float(wrong_fix.mean()))
