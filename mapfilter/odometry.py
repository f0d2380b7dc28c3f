"""Odometry motion on a dense location graph: every state reachable within a distance along the roads.

On a dense map (1–2 m between locations) one observation step moves the user
several locations. :class:`OdometryMotion` is the motion model whose moves
are, for every state, the states reachable along the successors within
``max_distance_m`` (the state itself included), each with its path length.
With :class:`observation_models.odometry.OdometryModel` as a transition model
the filter then moves a belief by the travelled distance:

    p(t | s, d̂) ∝ exp(-(len(s→t) - d̂)² / 2σ²),   σ = max(σ_rel · d̂, σ_min),

normalised over the states reachable from ``s``; the turn and heading-change
models weigh the same moves by the heading at ``s`` and ``t``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mapfilter.motion import Chain, MotionModel
from maps.errors import DataError
from maps.location_graph import LocationGraph
from observation_models.base import Moves


@njit(cache=True)
def _reachable(indptr: np.ndarray, indices: np.ndarray, xy: np.ndarray, max_dist: float, sources: np.ndarray):
    """CSR of the states reachable from each of ``sources`` within ``max_dist`` metres (shortest path length)."""
    n = indptr.shape[0] - 1
    n_src = sources.shape[0]
    out_ptr = np.zeros(n_src + 1, dtype=np.int64)
    cap = 16 * n_src + 16
    out_dst = np.empty(cap, dtype=np.int32)
    out_len = np.empty(cap, dtype=np.float32)
    best = np.full(n, np.inf)
    touched = np.empty(n, dtype=np.int32)
    stack = np.empty(1024, dtype=np.int32)
    k = 0
    for si in range(n_src):
        s = sources[si]
        # depth-first relaxation: the road graph branches rarely, so this is near linear
        n_touched = 0
        top = 0
        best[s] = 0.0
        touched[n_touched] = s
        n_touched += 1
        stack[top] = s
        top += 1
        while top > 0:
            top -= 1
            u = stack[top]
            for e in range(indptr[u], indptr[u + 1]):
                w = indices[e]
                dx = xy[w, 0] - xy[u, 0]
                dy = xy[w, 1] - xy[u, 1]
                d = best[u] + np.sqrt(dx * dx + dy * dy)
                if d <= max_dist and d < best[w]:
                    if best[w] == np.inf:
                        touched[n_touched] = w
                        n_touched += 1
                    best[w] = d
                    if top == stack.shape[0]:  # a state can be pushed again when a shorter path reaches it
                        bigger = np.empty(2 * top, dtype=np.int32)
                        bigger[:top] = stack
                        stack = bigger
                    stack[top] = w
                    top += 1
        if k + n_touched > cap:
            cap = max(2 * cap, k + n_touched)
            nd = np.empty(cap, dtype=np.int32)
            nl = np.empty(cap, dtype=np.float32)
            nd[:k] = out_dst[:k]
            nl[:k] = out_len[:k]
            out_dst, out_len = nd, nl
        lengths = np.empty(n_touched)
        for i in range(n_touched):
            lengths[i] = best[touched[i]]
        for i in np.argsort(lengths):  # nearest first, so kernels can stop at a cut-off length
            t = touched[i]
            out_dst[k] = t
            out_len[k] = best[t]
            k += 1
        for i in range(n_touched):
            best[touched[i]] = np.inf
        out_ptr[si + 1] = k
    return out_ptr, out_dst[:k].copy(), out_len[:k].copy()


class OdometryMotion(MotionModel):
    """Moves to any state within ``max_distance_m`` along the roads, uniform a priori.

    Pair it with :class:`observation_models.odometry.OdometryModel` (the measured
    distance) and optionally turn / heading-change models; without them the
    walker moves anywhere within reach with equal probability.

    Parameters
    ----------
    max_distance_m
        Longest move considered in one step (covers the largest odometry plus its noise).
    jump_probability
        See :class:`~mapfilter.motion.MotionModel`.

    Examples
    --------
    >>> from maps.synthetic import synthetic_city
    >>> chain = OdometryMotion(max_distance_m=25.0).chain(synthetic_city(seed=0, spacing=2.0))
    >>> bool(chain.moves.length_m.max() <= 25.0)
    True
    """

    def __init__(self, max_distance_m: float = 30.0, jump_probability: float = 0.0) -> None:
        super().__init__(jump_probability)
        if not (np.isfinite(max_distance_m) and max_distance_m > 0):
            raise DataError(f"OdometryMotion: max_distance_m must be a distance > 0, got {max_distance_m}")
        self.max_distance_m = float(max_distance_m)

    def build_chain(self, graph: LocationGraph) -> Chain:
        if not graph.positions_known:
            raise DataError(f"{graph.name}: odometry motion needs metric positions for every state")
        n = graph.n_states
        ptr, dst, length = _reachable(graph.succ_indptr, graph.succ_indices, graph.xy, self.max_distance_m,
                                      np.arange(n, dtype=np.int64))
        counts = np.diff(ptr)
        src = np.repeat(np.arange(n, dtype=np.int32), counts)
        weight = 1.0 / np.repeat(np.maximum(counts, 1), counts).astype(np.float64)
        return Chain(loc=np.arange(n, dtype=np.int64), start=np.ones(n, dtype=bool), indptr=ptr,
                     indices=dst.astype(np.int64), weight=weight, moves=Moves(graph, src, dst, length))

    def size_estimate(self, graph: LocationGraph, sample: int = 2000) -> tuple[int, int]:
        """States and reachable pairs, the pairs extrapolated from ``sample`` states drawn evenly (seed 0)."""
        n = graph.n_states
        if not graph.positions_known or n == 0:
            return n, 0
        if n <= sample:
            picks = np.arange(n, dtype=np.int64)
        else:
            picks = np.sort(np.random.default_rng(0).choice(n, sample, replace=False)).astype(np.int64)
        ptr, _, _ = _reachable(graph.succ_indptr, graph.succ_indices, graph.xy, self.max_distance_m, picks)
        return n, int(np.ceil(ptr[-1] / picks.size * n))

    def __repr__(self) -> str:
        jump = f", jump_probability={self.jump_probability:g}" if self.jump_probability else ""
        return f"OdometryMotion(max_distance_m={self.max_distance_m:g}{jump})"
