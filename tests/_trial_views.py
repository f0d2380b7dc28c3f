"""A localised route on the synthetic city for the viewer tests: an exact Bayes filter in a few lines of numpy.

Kept independent of :mod:`mapfilter` on purpose: the viewer takes plain
arrays, and this fixture only needs a posterior that behaves like one
(spread out at first, concentrating as bits arrive).
"""

from __future__ import annotations

import numpy as np

from evaluation.dense.viewer import TrialView
from maps.geodesy import degree_scale
from maps.location_graph import LocationGraph


def _metres(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    scale = degree_scale(float(a[..., 0].mean()))
    return np.hypot(*((a - b) * scale).reshape(-1, 2).T)


def random_route(graph: LocationGraph, length: int, rng: np.random.Generator) -> np.ndarray:
    """A walk along successors (restarting the draw where a walk dead-ends)."""
    while True:
        route = [int(rng.integers(graph.n_states))]
        for _ in range(length - 1):
            nxt = graph.successors(route[-1])
            if len(nxt) == 0:
                break
            route.append(int(rng.choice(nxt)))
        if len(route) == length:
            return np.asarray(route)


def localised_route(graph: LocationGraph, length: int = 30, q: float = 0.85, seed: int = 0,
                    k: int = 300) -> tuple[TrialView, np.ndarray]:
    """(view, route): bits observed with accuracy ``q`` along a random route, filtered exactly."""
    rng = np.random.default_rng(seed)
    route = random_route(graph, length, rng)
    flips = rng.random((length, 4)) > q
    observed = np.where(flips, 1 - graph.bsd[route], graph.bsd[route]).astype(np.uint8)
    src, dst = graph.edge_sources(), np.asarray(graph.succ_indices)
    out_deg = np.maximum(graph.out_degree(), 1)
    belief = np.full(graph.n_states, 1.0 / graph.n_states)
    est, pll, pw = [], [], []
    for i in range(length):
        if i:
            moved = np.zeros_like(belief)
            np.add.at(moved, dst, belief[src] / out_deg[src])
            belief = moved
        h = np.abs(graph.bsd.astype(int) - observed[i]).sum(axis=1)
        belief = belief * q ** (4 - h) * (1 - q) ** h
        belief /= belief.sum()
        est.append(int(np.argmax(belief)))
        top = np.argsort(-belief, kind="stable")[:k]  # the k heaviest states, heaviest first
        ll, w = graph.latlon[top], belief[top]
        pll.append(ll)
        pw.append(w)
    est = np.asarray(est)
    truth = graph.latlon[route]
    estimate = graph.latlon[est]
    smoothed = np.vstack([estimate[:-1] * 0.5 + estimate[1:] * 0.5, estimate[-1:]])
    view = TrialView(estimate_latlon=estimate, posterior_latlon=pll, posterior_weight=pw,
                     map_bits=graph.bsd[est], observed_bits=observed, truth_latlon=truth, smoothed_latlon=smoothed,
                     error_m=_metres(estimate, truth), smoothed_error_m=_metres(smoothed, truth),
                     heading_deg=graph.heading[est], time_s=np.arange(length) * 7.0, title=f"synthetic route {seed}",
                     info={"map": graph.name, "observations": f"bits at q = {q}", "note": "</script> is escaped"})
    return view, route
