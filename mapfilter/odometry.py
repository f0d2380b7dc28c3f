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

A road map draws a junction as one node where the centrelines cross, but a
junction is an area: a car turning from a street into a wide avenue takes
the near lanes and never passes the node, a walker cuts the corner, and a
panorama taken mid-turn lies nearer the other road's centreline before the
node than after it. With ``junction_area_m`` > 0 every state within that
distance of a junction connects directly to every state within it that
heads another way (a turn of 30°–150°), the move as long as the straight
line between them; without it such turns are impossible moves and kill the
true track at about every second turn of the StreetLearn routes.

The histogram filter does not step the pairs: it asks :meth:`OdometryMotion.road_moves`
for the same moves grouped along the roads (a kernel per run of states, the
crossings by length; :mod:`mapfilter.along_road`), which it steps as a
convolution along each run. The particle filter, which draws one move per
particle, and ``along_road=False`` use the pairwise :meth:`~OdometryMotion.chain`.
"""

from __future__ import annotations

import weakref
from collections.abc import Hashable

import numpy as np
import scipy.sparse
from numba import njit
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from mapfilter.along_road import RoadMoves, build_road_moves, runs_of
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


TURN_AREA_DEG = (30.0, 150.0)  # a move inside a junction area turns by this much: not straight on, not a U-turn


def junction_centres(graph: LocationGraph, merge_m: float | None = None) -> np.ndarray:
    """(J, 2) metric positions of the junctions of a location graph: where its roads branch or merge.

    A junction is where a state has several successors or several
    predecessors; such states lie within one spacing of the road node, so
    branching states closer than ``merge_m`` (default: twice the median edge
    length, at least 1 m) are one junction, at their mean position.
    """
    n = graph.n_states
    out_deg = graph.out_degree()
    in_deg = np.bincount(graph.succ_indices, minlength=n)
    marks = np.flatnonzero((out_deg >= 2) | (in_deg >= 2))
    if marks.size == 0:
        return np.zeros((0, 2))
    if merge_m is None:
        src = graph.edge_sources()
        step = np.linalg.norm(graph.xy[graph.succ_indices] - graph.xy[src], axis=1)
        merge_m = max(2.0 * float(np.median(step)) if step.size else 1.0, 1.0)
    xy = graph.xy[marks]
    pairs = cKDTree(xy).query_pairs(merge_m, output_type="ndarray")
    adj = scipy.sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(marks),) * 2)
    n_comp, label = connected_components(adj, directed=False)
    counts = np.bincount(label, minlength=n_comp)
    return np.stack([np.bincount(label, weights=xy[:, k], minlength=n_comp) / counts for k in (0, 1)], axis=1)


def junction_area_successors(graph: LocationGraph, area_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The successor CSR of ``graph`` plus a direct edge between every two states of a junction area that turn.

    States within ``area_m`` of a junction centre (:func:`junction_centres`)
    form its area; a state connects to every other state of the area whose
    heading differs by 30°–150° (:data:`TURN_AREA_DEG`). Edges keep
    their straight-line length (the filters measure moves from positions).
    """
    n = graph.n_states
    src = graph.edge_sources().astype(np.int64)
    dst = graph.succ_indices.astype(np.int64)
    centres = junction_centres(graph)
    extra_src, extra_dst = [src], [dst]
    if area_m > 0 and len(centres):
        lo, hi = TURN_AREA_DEG
        for members in cKDTree(graph.xy).query_ball_point(centres, area_m):
            members = np.asarray(members, dtype=np.int64)
            if members.size < 2:
                continue
            h = graph.heading[members]
            turn = np.abs((h[None, :] - h[:, None] + 180.0) % 360.0 - 180.0)
            i, j = np.nonzero((turn >= lo) & (turn <= hi))
            extra_src.append(members[i])
            extra_dst.append(members[j])
    pairs = np.unique(np.stack([np.concatenate(extra_src), np.concatenate(extra_dst)], axis=1), axis=0)
    indptr = np.concatenate([[0], np.cumsum(np.bincount(pairs[:, 0], minlength=n))]).astype(np.int64)
    return indptr, pairs[:, 1].astype(np.int32)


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
    junction_area_m
        Radius of a junction's area (metres; 0: turns only at the road node): inside it the walker may turn
        from any state to any state of another road (:func:`junction_area_successors`).
    along_road
        Give the histogram filter the moves grouped along the roads (:meth:`road_moves`,
        :mod:`mapfilter.along_road`: the same moves, a fraction of the memory and time); False: the pairwise
        chain for every filter (the reference the along-road step is tested against).

    Examples
    --------
    >>> from maps.synthetic import synthetic_city
    >>> chain = OdometryMotion(max_distance_m=25.0).chain(synthetic_city(seed=0, spacing=2.0))
    >>> bool(chain.moves.length_m.max() <= 25.0)
    True
    """

    def __init__(self, max_distance_m: float = 30.0, jump_probability: float = 0.0,
                 junction_area_m: float = 0.0, along_road: bool = True) -> None:
        super().__init__(jump_probability)
        if not (np.isfinite(max_distance_m) and max_distance_m > 0):
            raise DataError(f"OdometryMotion: max_distance_m must be a distance > 0, got {max_distance_m}")
        if not (np.isfinite(junction_area_m) and junction_area_m >= 0):
            raise DataError(f"OdometryMotion: junction_area_m must be a distance >= 0, got {junction_area_m}")
        self.max_distance_m = float(max_distance_m)
        self.junction_area_m = float(junction_area_m)
        self.along_road = bool(along_road)
        # the along-road moves of the last graph, held only while a filter's setup holds them: they are consumed
        # into its tables (on a 10⁶-state 2 m map 170 MiB that would otherwise stay resident beside them)
        self._roads: tuple[LocationGraph, weakref.ref[RoadMoves]] | None = None

    def __getstate__(self) -> dict[str, object]:
        state = dict(self.__dict__)
        state["_roads"] = None  # a cache by weak reference (which cannot be pickled): rebuilt where it is needed
        return state

    def build_chain(self, graph: LocationGraph) -> Chain:
        if not graph.positions_known:
            raise DataError(f"{graph.name}: odometry motion needs metric positions for every state")
        indptr, indices = self._successors(graph)
        n = graph.n_states
        ptr, dst, length = _reachable(indptr, indices, graph.xy, self.max_distance_m, np.arange(n, dtype=np.int64))
        counts = np.diff(ptr)
        src = np.repeat(np.arange(n, dtype=np.int32), counts)
        weight = 1.0 / np.repeat(np.maximum(counts, 1), counts).astype(np.float64)
        return Chain(loc=np.arange(n, dtype=np.int64), start=np.ones(n, dtype=bool), indptr=ptr,
                     indices=dst.astype(np.int64), weight=weight, moves=Moves(graph, src, dst, length))

    def road_moves(self, graph: LocationGraph) -> RoadMoves | None:
        """The moves of :meth:`chain` grouped along the roads (built once per graph while someone holds them), or
        None with ``along_road`` False."""
        if not self.along_road:
            return None
        moves = self._roads[1]() if self._roads is not None and self._roads[0] is graph else None
        if moves is None:
            if not graph.positions_known:
                raise DataError(f"{graph.name}: odometry motion needs metric positions for every state")
            indptr, indices = self._successors(graph)
            moves = build_road_moves(indptr, indices, graph, self.max_distance_m, _reachable)
            self._roads = (graph, weakref.ref(moves))
        return moves

    def road_key(self) -> Hashable | None:
        """The reach and junction areas, which are all :meth:`road_moves` depends on (None for a subclass, which
        may move otherwise, and with ``along_road`` False)."""
        if type(self) is not OdometryMotion or not self.along_road:
            return None
        return OdometryMotion, self.max_distance_m, self.junction_area_m

    def road_size_estimate(self, graph: LocationGraph, sample: int = 2000) -> tuple[int, int] | None:
        """States and crossing moves of :meth:`road_moves` (moves that leave their run, extrapolated from
        ``sample`` states drawn evenly, seed 0), or None with ``along_road`` False."""
        n = graph.n_states
        if not self.along_road:
            return None
        if not graph.positions_known or n == 0:
            return n, 0
        picks = (np.arange(n, dtype=np.int64) if n <= sample else
                 np.sort(np.random.default_rng(0).choice(n, sample, replace=False)).astype(np.int64))
        indptr, indices = self._successors(graph)
        run_start = runs_of(indptr, indices, graph.heading)
        run_end = run_start[np.searchsorted(run_start, picks, side="right")]
        ptr, dst, _ = _reachable(indptr, indices, graph.xy, self.max_distance_m, picks)
        src = np.repeat(picks, np.diff(ptr))
        along = (dst >= src) & (dst < np.repeat(run_end, np.diff(ptr)))
        return n, int(np.ceil((~along).sum() / picks.size * n))

    def _successors(self, graph: LocationGraph) -> tuple[np.ndarray, np.ndarray]:
        """The successor CSR the reachability walks: the graph's, plus the junction areas' shortcuts."""
        if self.junction_area_m > 0:
            return junction_area_successors(graph, self.junction_area_m)
        return graph.succ_indptr, graph.succ_indices

    def size_estimate(self, graph: LocationGraph, sample: int = 2000) -> tuple[int, int]:
        """States and reachable pairs, the pairs extrapolated from ``sample`` states drawn evenly (seed 0)."""
        n = graph.n_states
        if not graph.positions_known or n == 0:
            return n, 0
        if n <= sample:
            picks = np.arange(n, dtype=np.int64)
        else:
            picks = np.sort(np.random.default_rng(0).choice(n, sample, replace=False)).astype(np.int64)
        indptr, indices = self._successors(graph)
        ptr, _, _ = _reachable(indptr, indices, graph.xy, self.max_distance_m, picks)
        return n, int(np.ceil(ptr[-1] / picks.size * n))

    def __repr__(self) -> str:
        jump = f", jump_probability={self.jump_probability:g}" if self.jump_probability else ""
        area = f", junction_area_m={self.junction_area_m:g}" if self.junction_area_m else ""
        pairs = "" if self.along_road else ", along_road=False"
        return f"OdometryMotion(max_distance_m={self.max_distance_m:g}{jump}{area}{pairs})"
