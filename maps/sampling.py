"""Sample map states along a road network: locations every ``spacing`` metres, one state per direction.

Each road segment (an edge of :class:`maps.roads.RoadNetwork`) of length L is cut
into ``k = max(1, round(L / spacing))`` equal pieces and a location is placed at
the centre of each piece, so no location sits on a node (a junction or a dead
end). Every allowed direction of travel at a location is a separate *state*
with the compass heading of the polyline tangent there.

State order (stable ids): edges in their given order; within an edge first the
``u → v`` states in travel order, then (unless one-way) the ``v → u`` states in
travel order.

Successors: the next location along the same directed segment; from the last
location of a directed segment arriving at node ``b``, the first location of
every directed segment leaving ``b`` (in directed-segment order), except the
reverse of the segment arrived on (a U-turn) unless ``allow_uturns``, or ``b``
is a dead end (no other way out) and ``uturn_at_dead_ends``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from maps._sampling_kernel import place_samples, polyline_lengths
from maps.errors import DataError
from maps.roads import RoadNetwork


@dataclass(frozen=True, eq=False)
class SampledStates:
    """The states of a sampled road network (see the module docstring).

    Attributes
    ----------
    xy
        (N, 2) positions in metres.
    heading
        (N,) compass heading of travel in degrees, in [0, 360).
    succ_indptr, succ_indices
        Successors in CSR form (int64 offsets, int32 targets).
    edge_id
        (N,) road segment each state lies on.
    offset_m
        (N,) distance travelled along the *directed* segment to the state.
    direction
        (N,) int8, +1 for travel ``u → v``, -1 for ``v → u``.
    latlon
        (N, 2) latitude/longitude, or None when the network has no ``to_latlon``.
    """

    xy: np.ndarray
    heading: np.ndarray
    succ_indptr: np.ndarray
    succ_indices: np.ndarray
    edge_id: np.ndarray
    offset_m: np.ndarray
    direction: np.ndarray
    latlon: np.ndarray | None = None

    @property
    def n_states(self) -> int:
        """Number of states."""
        return int(self.heading.shape[0])


def _compass(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """Compass bearing (0 = north, clockwise) of the vector (dx east, dy north), in [0, 360)."""
    return np.mod(np.degrees(np.arctan2(dx, dy)), 360.0)


def sample_locations(roads: RoadNetwork, spacing: float = 10.0, allow_uturns: bool = False,
                     uturn_at_dead_ends: bool = True) -> SampledStates:
    """Place states every ``spacing`` metres along ``roads`` and link them into a directed graph.

    Parameters
    ----------
    roads
        The road network (metric coordinates).
    spacing
        Target distance between consecutive locations along a road, metres (> 0).
    allow_uturns
        Allow turning back onto the segment just travelled at every node.
    uturn_at_dead_ends
        Allow the U-turn where it is the only way on (a dead end).

    Returns
    -------
    SampledStates
        Positions, headings, successors and the segment of every state.

    Raises
    ------
    DataError
        If ``spacing`` is not a positive number or the network has no road.
    """
    if not np.isfinite(spacing) or spacing <= 0:
        raise DataError(f"spacing {spacing!r}: expected a positive distance in metres")
    m = roads.n_edges
    if m == 0:
        raise DataError(f"{roads.name}: the road network has no road segments")
    oneway = np.asarray(roads.oneway, dtype=bool)
    eu = np.asarray(roads.edge_u, dtype=np.int64)
    ev = np.asarray(roads.edge_v, dtype=np.int64)

    # ---- locations along every polyline at once: k = max(1, round(L / spacing)) at the centres of k equal parts
    pts, gptr, seg, seg_len, cum, length, k = _pieces(roads, spacing)
    sample_ptr = np.concatenate([[0], np.cumsum(k)])
    n_samples = int(sample_ptr[-1])
    piece = np.empty(n_samples, dtype=np.int64)
    tangent = np.empty(n_samples, dtype=np.int64)
    frac, s_along = np.empty(n_samples), np.empty(n_samples)
    place_samples(gptr, seg_len, cum, length, k, sample_ptr, piece, frac, tangent, s_along)
    del cum
    sample_xy = pts[piece] + frac[:, None] * seg[piece]
    del piece, frac
    sample_head = np.where(tangent >= 0, _compass(seg[tangent, 0], seg[tangent, 1]), 0.0)  # 0 on a zero-length road
    del tangent, seg, seg_len, pts

    # ---- directed segments: per edge forward, then backward unless one-way; their states in travel order
    two_way = ~oneway
    n_dirs = 1 + two_way.astype(np.int64)
    n_ds = int(n_dirs.sum())
    ds_edge_a = np.repeat(np.arange(m, dtype=np.int64), n_dirs)
    ds_dir_a = np.ones(n_ds, dtype=np.int64)
    ds_dir_a[np.cumsum(n_dirs)[two_way] - 1] = -1
    fwd = ds_dir_a > 0
    ds_from_a = np.where(fwd, eu[ds_edge_a], ev[ds_edge_a])
    ds_to_a = np.where(fwd, ev[ds_edge_a], eu[ds_edge_a])
    count = k[ds_edge_a]
    first = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
    last = first + count - 1
    n = int(count.sum())
    # sample of each state: forward states run along the polyline's samples, backward ones against them
    seg_id = np.repeat(np.arange(n_ds, dtype=np.int64), count)
    pos = np.arange(n, dtype=np.int64) - first[seg_id]
    back = ds_dir_a[seg_id] < 0
    sample = sample_ptr[ds_edge_a[seg_id]] + np.where(back, count[seg_id] - 1 - pos, pos)
    edge_id = ds_edge_a[seg_id]
    direction = ds_dir_a[seg_id].astype(np.int8)
    del pos
    xy = sample_xy[sample]
    heading = np.mod(np.where(back, np.mod(sample_head[sample] + 180.0, 360.0), sample_head[sample]), 360.0)
    offset_m = np.where(back, length[edge_id] - s_along[sample], s_along[sample])
    del sample, back, sample_xy, sample_head, s_along

    # reverse directed segment of each (same edge, other direction), -1 for one-way
    rev = np.full(n_ds, -1, dtype=np.int64)
    key = ds_edge_a * 2 + (ds_dir_a < 0)
    lookup = np.full(2 * m, -1, dtype=np.int64)
    lookup[key] = np.arange(n_ds)
    rev[:] = lookup[ds_edge_a * 2 + (ds_dir_a > 0)]

    # directed segments leaving each node, CSR in directed-segment order
    k_nodes = np.asarray(roads.node_xy).shape[0]
    order = np.argsort(ds_from_a, kind="stable")
    out_indptr = np.concatenate([[0], np.cumsum(np.bincount(ds_from_a, minlength=k_nodes))])
    out_ds = order

    # ---- junction transitions: last state of d -> first state of every d' leaving to[d]
    deg = out_indptr[ds_to_a + 1] - out_indptr[ds_to_a]
    rep = np.repeat(np.arange(n_ds), deg)
    within = np.arange(rep.size) - np.repeat(np.cumsum(deg) - deg, deg)
    cand = out_ds[out_indptr[ds_to_a[rep]] + within]
    is_uturn = cand == rev[rep]
    dead_end = deg == 1  # the only way out is the way back (when it is the reverse)
    keep = ~is_uturn | allow_uturns | (uturn_at_dead_ends & dead_end[rep])
    j_dst = first[cand[keep]]
    n_junction = np.bincount(rep[keep], minlength=n_ds)
    del within, cand, is_uturn, keep

    # ---- successors in CSR: a state inside a directed segment has one (the next along it), the last state
    # of a segment has its junction targets (in directed-segment order); the rows come out in state order
    inner = np.ones(n, dtype=bool)
    inner[last] = False
    out_deg = inner.astype(np.int64)
    out_deg[last] = n_junction
    indptr = np.concatenate([[0], np.cumsum(out_deg)]).astype(np.int64)
    del out_deg
    indices = np.empty(int(indptr[-1]), dtype=np.int32)
    along = np.zeros(indices.shape[0], dtype=bool)
    along[indptr[:-1][inner]] = True
    indices[along] = np.flatnonzero(inner) + 1
    indices[~along] = j_dst

    latlon = None
    if roads.to_latlon is not None:
        latlon = np.asarray(roads.to_latlon(xy), dtype=np.float64)
    return SampledStates(xy=xy, heading=heading, succ_indptr=indptr, succ_indices=indices,
                         edge_id=edge_id, offset_m=offset_m, direction=direction, latlon=latlon)


def _pieces(roads: RoadNetwork, spacing: float) -> tuple[np.ndarray, ...]:
    """Points, offsets, pieces, piece lengths, cumulative lengths, polyline lengths and locations per polyline."""
    pts, gptr = _pack_polylines(roads.edge_geometry)
    seg = pts[1:] - pts[:-1]  # pieces across two polylines are never read
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.empty(pts.shape[0])
    length = np.empty(gptr.shape[0] - 1)
    polyline_lengths(gptr, seg_len, cum, length)
    # Python's round() of the original per-edge code rounds half to even, as np.rint does
    k = np.maximum(1, np.rint(length / spacing)).astype(np.int64)
    return pts, gptr, seg, seg_len, cum, length, k


def count_states(roads: RoadNetwork, spacing: float = 10.0) -> int:
    """Number of states :func:`sample_locations` makes of ``roads`` at ``spacing``, without making them.

    Raises
    ------
    DataError
        If ``spacing`` is not a positive number.
    """
    if not np.isfinite(spacing) or spacing <= 0:
        raise DataError(f"spacing {spacing!r}: expected a positive distance in metres")
    if roads.n_edges == 0:
        return 0
    k = _pieces(roads, spacing)[-1]
    return int((k * (1 + ~np.asarray(roads.oneway, dtype=bool))).sum())


def _pack_polylines(geometry: Any) -> tuple[np.ndarray, np.ndarray]:
    """All polylines as one (P, 2) float64 point array and (M + 1,) offsets into it.

    ``geometry`` is a list of (P_i, 2) arrays or one (M, P, 2) array (all
    polylines of P points, as the synthetic city makes them).
    """
    if isinstance(geometry, np.ndarray) and geometry.ndim == 3:
        m, p = geometry.shape[:2]
        return np.ascontiguousarray(geometry, dtype=np.float64).reshape(-1, 2), np.arange(m + 1, dtype=np.int64) * p
    parts = [np.asarray(g, dtype=np.float64).reshape(-1, 2) for g in geometry]
    counts = np.fromiter((len(g) for g in parts), dtype=np.int64, count=len(parts))
    return np.concatenate(parts), np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
