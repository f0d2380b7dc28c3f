"""Binary semantic descriptors (BSD) of map states: junctions ahead/behind, gaps between buildings left/right.

Definitions (Panphattarasap & Calway 2018; thesis ch. 3 and 5; the quadrant
layout and ray parameters follow the published StreetLearn BSD code):

* Quadrants about the heading h (compass degrees): front ``h ± 45°``, right
  ``h + 45° … h + 135°``, back ``h + 180° ± 45°``, left ``h + 225° … h + 315°``.
* **Junction bits** (front, back): a junction (by default a road node joining
  at least three segments; see :meth:`maps.roads.RoadNetwork.junction_mask`)
  lies in that quadrant at a distance ``d`` with
  ``min_junction_m <= d <= junction_radius_m`` (default ``radius``). The raw
  measurement is the distance to the nearest junction in the quadrant,
  searched up to ``junction_search_m`` (default 100 m, so a junction 32 m
  ahead and one 80 m ahead stay distinguishable; NaN if none).
* **Gap bits** (right, left): rays every ``ray_step_deg`` across the side
  quadrant, boundaries included (46 rays at 2°), each cast up to ``radius``
  (``ray_length_m``)
  against the building footprint outlines. A ray is *free* when it meets no
  building within ``radius``. The side has a gap when some run of consecutive
  free rays is at least ``min_gap_rays`` long (3 rays at 2° ≈ a 6° opening,
  about 3 m at 30 m) *and* shorter than ``max_gap_rays`` (default: all rays
  but two, i.e. a side open over its whole quadrant but at most one boundary
  ray at each end is open space, not a gap between buildings — the published
  code's ``max_rays``, which its labels show to be 43 of its 45 rays). Optionally (``depth_jump_m``), two neighbouring rays that
  hit two different, non-touching buildings whose hit distances differ by at
  least ``depth_jump_m`` also count as a gap (a gap seen obliquely, hidden by
  the nearer building).

The raw measurements are returned so that soft bits are possible.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from scipy.spatial import cKDTree

from maps.errors import DataError
from maps.location_graph import BACK_JUNCTION, FRONT_JUNCTION, LEFT_GAP, RIGHT_GAP
from maps.roads import Buildings

JUNCTION_SEARCH_M = 100.0  # default reach of the raw junction distances (the bits use the BSD radius)
RAW_KEYS: tuple[str, ...] = ("dist_front_junction_m", "dist_back_junction_m", "gap_run_max_right",
                             "gap_run_max_left", "free_rays_right", "free_rays_left",
                             "building_dist_min_right", "building_dist_min_left")


# --------------------------------------------------------------------- geometry index
def building_edges(buildings: Buildings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All footprint outline edges.

    Returns
    -------
    seg
        (E, 4) float64 ``x0, y0, x1, y1`` of every ring edge (rings are closed here).
    owner
        (E,) int32 building of each edge.
    ring_ptr
        (B + 1,) int64: the edges of building ``b`` are ``seg[ring_ptr[b]:ring_ptr[b + 1]]``.
    """
    polys = buildings.polygons
    if isinstance(polys, np.ndarray) and polys.ndim == 3 and polys.shape[1] >= 3 and polys.shape[2] == 2:
        return _array_ring_edges(np.asarray(polys, dtype=np.float64))
    parts, owners, counts = [], [], []
    for b, poly in enumerate(polys):
        p = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
        if p.shape[0] >= 2 and not np.array_equal(p[0], p[-1]):
            p = np.vstack([p, p[:1]])
        if p.shape[0] < 3:
            counts.append(0)
            continue
        parts.append(np.hstack([p[:-1], p[1:]]))
        owners.append(np.full(p.shape[0] - 1, b, dtype=np.int32))
        counts.append(p.shape[0] - 1)
    ring_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    if not parts:
        return np.zeros((0, 4)), np.zeros(0, dtype=np.int32), ring_ptr
    seg = np.vstack(parts)
    _check_finite_edges(seg)
    return seg, np.concatenate(owners), ring_ptr


def _check_finite_edges(seg: np.ndarray) -> None:
    if not np.isfinite(seg).all():
        raise DataError("building footprints contain NaN/inf coordinates")


def _array_ring_edges(polys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`building_edges` of a (B, P, 2) array of rings (P >= 3), without a loop over buildings.

    Each ring is closed unless its last point repeats its first; the edges come
    out in the same order as from the loop (building by building, along each ring).
    """
    b, p = polys.shape[:2]
    closed = np.all(polys[:, 0] == polys[:, -1], axis=1)
    # every edge i -> i + 1 of the P points, then the closing edge P-1 -> 0 of the open rings
    seg = np.empty((b, p, 4))
    seg[:, :-1, :2], seg[:, :-1, 2:] = polys[:, :-1], polys[:, 1:]
    seg[:, -1, :2], seg[:, -1, 2:] = polys[:, -1], polys[:, 0]
    counts = np.where(closed, p - 1, p)
    if closed.any():
        seg = seg.reshape(-1, 4)[(np.arange(p)[None, :] < counts[:, None]).ravel()]
    else:
        seg = seg.reshape(-1, 4)
    _check_finite_edges(seg)
    owner = np.repeat(np.arange(b, dtype=np.int32), counts)
    ring_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return seg, owner, ring_ptr


@nb.njit(cache=True)
def _grid_fill(seg: np.ndarray, x0: float, y0: float, cell: float, nx: int, ny: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """Uniform grid of edges (CSR over cells, ``cell = iy * nx + ix``) by their bounding boxes."""
    counts = np.zeros(nx * ny + 1, dtype=np.int64)
    box = np.empty((seg.shape[0], 4), dtype=np.int64)
    for e in range(seg.shape[0]):
        box[e, 0] = max(0, min(nx - 1, int((min(seg[e, 0], seg[e, 2]) - x0) // cell)))
        box[e, 1] = max(0, min(nx - 1, int((max(seg[e, 0], seg[e, 2]) - x0) // cell)))
        box[e, 2] = max(0, min(ny - 1, int((min(seg[e, 1], seg[e, 3]) - y0) // cell)))
        box[e, 3] = max(0, min(ny - 1, int((max(seg[e, 1], seg[e, 3]) - y0) // cell)))
        for iy in range(box[e, 2], box[e, 3] + 1):
            for ix in range(box[e, 0], box[e, 1] + 1):
                counts[iy * nx + ix + 1] += 1
    for c in range(nx * ny):
        counts[c + 1] += counts[c]
    fill = counts[:-1].copy()
    items = np.empty(counts[-1], dtype=np.int32)
    for e in range(seg.shape[0]):
        for iy in range(box[e, 2], box[e, 3] + 1):
            for ix in range(box[e, 0], box[e, 1] + 1):
                c = iy * nx + ix
                items[fill[c]] = e
                fill[c] += 1
    return counts, items


@nb.njit(cache=True)
def _seg_seg_dist(ax: float, ay: float, bx: float, by: float, cx: float, cy: float, dx: float, dy: float
                  ) -> float:
    """Distance between segments AB and CD (0 if they cross)."""
    # crossing test
    d1 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
    d2 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
    d3 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    d4 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)):
        return 0.0
    best = np.inf
    for k in range(4):
        if k == 0:
            px, py, qx, qy, rx, ry = ax, ay, cx, cy, dx, dy
        elif k == 1:
            px, py, qx, qy, rx, ry = bx, by, cx, cy, dx, dy
        elif k == 2:
            px, py, qx, qy, rx, ry = cx, cy, ax, ay, bx, by
        else:
            px, py, qx, qy, rx, ry = dx, dy, ax, ay, bx, by
        ex, ey = rx - qx, ry - qy
        ll = ex * ex + ey * ey
        t = 0.0 if ll == 0 else max(0.0, min(1.0, ((px - qx) * ex + (py - qy) * ey) / ll))
        hx, hy = qx + t * ex - px, qy + t * ey - py
        best = min(best, np.sqrt(hx * hx + hy * hy))
    return best


@nb.njit(cache=True)
def _poly_dist(seg: np.ndarray, ring_ptr: np.ndarray, a: int, b: int) -> float:
    best = np.inf
    for i in range(ring_ptr[a], ring_ptr[a + 1]):
        for j in range(ring_ptr[b], ring_ptr[b + 1]):
            d = _seg_seg_dist(seg[i, 0], seg[i, 1], seg[i, 2], seg[i, 3], seg[j, 0], seg[j, 1], seg[j, 2], seg[j, 3])
            if d < best:
                best = d
                if best == 0.0:
                    return 0.0
    return best


# inside the front/back quadrant with a margin: |along| > |across| · _WEDGE_REL + _WEDGE_ABS_M. The margin
# (10 µm) exceeds by far how far past an edge's end the tolerant hit test (1e-9 of its length) reaches.
_WEDGE_REL, _WEDGE_ABS_M = 1.0 + 1e-6, 1e-5


@nb.njit(parallel=True, cache=True)
def _cast_rays(xy: np.ndarray, heading: np.ndarray, seg: np.ndarray, owner: np.ndarray, ring_ptr: np.ndarray,
               cell_ptr: np.ndarray, cell_items: np.ndarray, x0: float, y0: float, cell: float, nx: int, ny: int,
               radius: float, step: float, n_side: int, min_run: int, max_run: int, depth_jump: float,
               touch_tol: float, out_bits: np.ndarray, out_raw: np.ndarray) -> None:
    """Per state: hit distance of every side ray, then free-ray runs and gap bits (see module docstring).

    Rays are indexed over the full circle from ``h + 45°`` in steps of ``step``;
    right rays are ``0 .. n_side-1`` and left rays ``half .. half+n_side-1``.
    Each edge near the state is *splatted* onto the rays its angular span covers,
    so the work is edges × rays-covered, not rays × edges.
    """
    n_full = int(round(360.0 / step))
    half = int(round(180.0 / step))
    r2 = radius * radius
    n_states = xy.shape[0]
    block = 256  # states per parallel task: the per-state buffers are allocated once per block
    for blk in nb.prange((n_states + block - 1) // block):
        hit = np.empty(2 * n_side)
        hid = np.empty(2 * n_side, dtype=np.int64)
        ray_dx = np.empty(2 * n_side)
        ray_dy = np.empty(2 * n_side)
        for s in range(blk * block, min(n_states, (blk + 1) * block)):
            _cast_state(s, xy, heading, seg, owner, ring_ptr, cell_ptr, cell_items, x0, y0, cell, nx, ny, radius,
                        r2, step, n_side, n_full, half, min_run, max_run, depth_jump, touch_tol, out_bits, out_raw,
                        hit, hid, ray_dx, ray_dy)


@nb.njit(cache=True)
def _cast_state(s: int, xy: np.ndarray, heading: np.ndarray, seg: np.ndarray, owner: np.ndarray,
                ring_ptr: np.ndarray, cell_ptr: np.ndarray, cell_items: np.ndarray, x0: float, y0: float,
                cell: float, nx: int, ny: int, radius: float, r2: float, step: float, n_side: int, n_full: int,
                half: int, min_run: int, max_run: int, depth_jump: float, touch_tol: float, out_bits: np.ndarray,
                out_raw: np.ndarray, hit: np.ndarray, hid: np.ndarray, ray_dx: np.ndarray, ray_dy: np.ndarray) -> None:
    """One state of :func:`_cast_rays`, with caller-owned buffers for the hit distances and ray directions."""
    ox, oy, h = xy[s, 0], xy[s, 1], heading[s]
    fx, fy = np.sin(np.radians(h)), np.cos(np.radians(h))  # direction of travel (east, north)
    hit[:] = np.inf
    hid[:] = -1
    for slot in range(2 * n_side):  # the direction of every side ray, computed once per state
        jj = slot if slot < n_side else slot - n_side + half
        a = np.radians(h + 45.0 + jj * step)
        ray_dx[slot], ray_dy[slot] = np.sin(a), np.cos(a)
    ix0 = max(0, min(nx - 1, int((ox - radius - x0) // cell)))
    ix1 = max(0, min(nx - 1, int((ox + radius - x0) // cell)))
    iy0 = max(0, min(ny - 1, int((oy - radius - y0) // cell)))
    iy1 = max(0, min(ny - 1, int((oy + radius - y0) // cell)))
    for iy in range(iy0, iy1 + 1):
        for ix in range(ix0, ix1 + 1):
            c = iy * nx + ix
            for it in range(cell_ptr[c], cell_ptr[c + 1]):
                e = cell_items[it]
                # an edge lies in every cell its box touches: take it in the first of those this state visits
                # (rows, then columns, as _grid_fill boxes it), where the loop met it first anyway
                if ix > ix0 or iy > iy0:
                    ex0 = max(0, min(nx - 1, int((min(seg[e, 0], seg[e, 2]) - x0) // cell)))
                    ey0 = max(0, min(ny - 1, int((min(seg[e, 1], seg[e, 3]) - y0) // cell)))
                    if max(ex0, ix0) != ix or max(ey0, iy0) != iy:
                        continue
                px, py = seg[e, 0] - ox, seg[e, 1] - oy
                qx, qy = seg[e, 2] - ox, seg[e, 3] - oy
                if min(px, qx) > radius or max(px, qx) < -radius or min(py, qy) > radius or max(py, qy) < -radius:
                    continue
                ex, ey = qx - px, qy - py
                ll = ex * ex + ey * ey
                t = 0.0 if ll == 0 else max(0.0, min(1.0, -(px * ex + py * ey) / ll))
                cx, cy = px + t * ex, py + t * ey
                if cx * cx + cy * cy > r2:
                    continue
                # an edge strictly inside the front or the back quadrant (a convex wedge, so both ends
                # inside suffice; a margin keeps the boundary rays' tolerant hit test out) meets no side ray
                pa, pb = px * fx + py * fy, px * fy - py * fx
                qa, qb = qx * fx + qy * fy, qx * fy - qy * fx
                if (abs(pa) > abs(pb) * _WEDGE_REL + _WEDGE_ABS_M and abs(qa) > abs(qb) * _WEDGE_REL + _WEDGE_ABS_M
                        and (pa > 0) == (qa > 0)):
                    continue
                # angular span of the edge in ray-index units
                up = ((np.degrees(np.arctan2(px, py)) - h - 45.0) % 360.0) / step
                uq = ((np.degrees(np.arctan2(qx, qy)) - h - 45.0) % 360.0) / step
                du = uq - up
                if du > half:
                    du -= n_full
                elif du < -half:
                    du += n_full
                if abs(du) > half - 1 or cx * cx + cy * cy < 1e-12:
                    lo, hi = 0, n_full - 1  # passes (nearly) through the origin: test every ray
                else:
                    lo = int(np.ceil(min(up, up + du) - 1e-9))
                    hi = int(np.floor(max(up, up + du) + 1e-9))
                for j in range(lo, hi + 1):
                    jj = j % n_full
                    if jj < n_side:
                        slot = jj
                    elif half <= jj < half + n_side:
                        slot = n_side + jj - half
                    else:
                        continue
                    dx, dy = ray_dx[slot], ray_dy[slot]
                    den = dx * ey - dy * ex
                    if abs(den) < 1e-12:
                        continue
                    tr = (px * ey - py * ex) / den
                    w = (px * dy - py * dx) / den
                    if tr >= 0.0 and tr <= radius and w >= -1e-9 and w <= 1.0 + 1e-9 and tr < hit[slot]:
                        hit[slot] = tr
                        hid[slot] = owner[e]
    for side in range(2):
        base = side * n_side
        run = 0
        best = 0
        n_free = 0
        dmin = np.inf
        jump = False
        prev = -1  # previous ray that hit a building (free rays in between are skipped)
        for k in range(n_side):
            if hit[base + k] > radius:
                run += 1
                n_free += 1
                if run > best:
                    best = run
            else:
                run = 0
                dmin = min(dmin, hit[base + k])
                if depth_jump > 0 and prev >= 0 and not jump:
                    b1, b2 = hid[base + prev], hid[base + k]
                    if b1 != b2 and abs(hit[base + k] - hit[base + prev]) >= depth_jump:
                        if _poly_dist(seg, ring_ptr, b1, b2) > touch_tol:
                            jump = True
                prev = k
        gap = (best >= min_run and best < max_run) or jump
        col = 1 if side == 0 else 3  # RIGHT_GAP, LEFT_GAP
        out_bits[s, col] = 1 if gap else 0
        out_raw[s, side] = best
        out_raw[s, 2 + side] = n_free
        out_raw[s, 4 + side] = dmin if dmin <= radius else np.nan


# --------------------------------------------------------------------------- junctions
def junction_distances(xy: np.ndarray, heading: np.ndarray, junction_xy: np.ndarray, search_m: float,
                       min_m: float = 0.0, chunk: int = 200_000) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the nearest junction in the front and back quadrants (NaN if none within ``search_m``).

    Junctions closer than ``min_m`` are ignored (a junction at the location itself
    lies in no quadrant).
    """
    n = xy.shape[0]
    front = np.full(n, np.nan)
    back = np.full(n, np.nan)
    if len(junction_xy) == 0 or n == 0:
        return front, back
    tree = cKDTree(junction_xy)
    for start in range(0, n, chunk):
        sl = slice(start, min(n, start + chunk))
        pairs = tree.sparse_distance_matrix(cKDTree(xy[sl]), search_m, output_type="ndarray")
        if pairs.shape[0] == 0:
            continue
        idx, row = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
        del pairs
        d = junction_xy[idx] - xy[sl][row]
        dist = np.hypot(d[:, 0], d[:, 1])
        rel = np.mod(np.degrees(np.arctan2(d[:, 0], d[:, 1])) - heading[sl][row] + 180.0, 360.0) - 180.0
        valid = dist >= min_m
        for out, mask in ((front, np.abs(rel) <= 45.0), (back, np.abs(rel) >= 135.0)):
            m = valid & mask
            best = np.full(sl.stop - sl.start, np.inf)
            np.minimum.at(best, row[m], dist[m])
            best[~np.isfinite(best)] = np.nan
            out[sl] = best
    return front, back


# ------------------------------------------------------------------------------ public
def compute_bsd(xy: np.ndarray, heading: np.ndarray, junction_xy: np.ndarray, buildings: Buildings,
                radius: float = 30.0, ray_step_deg: float = 2.0, min_gap_rays: int = 3,
                max_gap_rays: int | None = None, depth_jump_m: float | None = None, touch_tol_m: float = 0.5,
                min_junction_m: float = 1.0, junction_search_m: float | None = None,
                ray_length_m: float | None = None, junction_radius_m: float | None = None, progress: bool = False,
                ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """BSD bits of every state, bit order [front junction, right gap, back junction, left gap].

    Parameters
    ----------
    xy
        (N, 2) state positions, metres.
    heading
        (N,) compass headings of travel, degrees.
    junction_xy
        (J, 2) junction positions (``RoadNetwork.junction_xy()``).
    buildings
        Building footprints (same metric frame).
    radius
        Search radius r for junctions and rays, metres (> 0).
    ray_step_deg
        Angle between rays; must divide 90.
    min_gap_rays
        Shortest run of consecutive free rays that is a gap.
    max_gap_rays
        Runs at least this long are open space, not a gap (default: the number
        of rays per side minus two, 44 at 2°).
    depth_jump_m
        If given, neighbouring rays hitting two different non-touching buildings
        (closest approach > ``touch_tol_m``) with hit distances differing by at
        least this much also make a gap. Off by default.
    touch_tol_m
        Buildings closer than this count as touching.
    min_junction_m
        Junctions nearer than this are ignored.
    junction_search_m
        How far to look for the raw junction distances (default
        :data:`JUNCTION_SEARCH_M`, or the junction radius if that is larger).
    ray_length_m
        Length of the gap rays (default ``radius``; the published StreetLearn
        code cast them to its 35 m search circle).
    junction_radius_m
        A junction bit is 1 when a junction lies in the quadrant within this
        distance (default ``radius``).
    progress
        Show a progress bar over blocks of states.

    Returns
    -------
    bits
        (N, 4) uint8.
    raw
        ``dist_front_junction_m``, ``dist_back_junction_m`` (NaN if none within
        ``junction_search_m``), ``gap_run_max_right`` / ``_left`` (longest run of
        free rays), ``free_rays_right`` / ``_left`` (number of free rays),
        ``building_dist_min_right`` / ``_left`` (nearest building hit, NaN if none).

    Raises
    ------
    DataError
        On a non-positive radius or ray step, or misshaped input.
    """
    xy = np.ascontiguousarray(xy, dtype=np.float64)
    heading = np.ascontiguousarray(heading, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or heading.shape != (xy.shape[0],):
        raise DataError(f"compute_bsd: expected xy (N, 2) and heading (N,), got {xy.shape} and {heading.shape}")
    if not np.isfinite(radius) or radius <= 0:
        raise DataError(f"radius {radius!r}: expected a positive distance in metres")
    if not np.isfinite(ray_step_deg) or ray_step_deg <= 0 or abs(90.0 / ray_step_deg - round(90.0 / ray_step_deg)) > 1e-9:
        raise DataError(f"ray_step_deg {ray_step_deg!r}: expected a positive angle that divides 90")
    ray_len = float(radius if ray_length_m is None else ray_length_m)
    if not np.isfinite(ray_len) or ray_len <= 0:
        raise DataError(f"ray_length_m {ray_length_m!r}: expected a positive distance in metres")
    j_radius = float(radius if junction_radius_m is None else junction_radius_m)
    if not np.isfinite(j_radius) or j_radius <= 0:
        raise DataError(f"junction_radius_m {junction_radius_m!r}: expected a positive distance in metres")
    if min_gap_rays < 1:
        raise DataError(f"min_gap_rays {min_gap_rays!r}: expected at least 1")
    n = xy.shape[0]
    n_side = int(round(90.0 / ray_step_deg)) + 1
    max_run = n_side - 2 if max_gap_rays is None else int(max_gap_rays)
    search = max(JUNCTION_SEARCH_M, j_radius) if junction_search_m is None else float(junction_search_m)
    if not np.isfinite(search) or search < j_radius:
        raise DataError(f"junction_search_m {junction_search_m!r}: expected a distance >= the junction radius "
                        f"{j_radius:g} m")
    junction_xy = np.asarray(junction_xy, dtype=np.float64).reshape(-1, 2)

    bits = np.zeros((n, 4), dtype=np.uint8)
    front, back = junction_distances(xy, heading, junction_xy, search, min_junction_m)
    bits[:, FRONT_JUNCTION] = np.nan_to_num(front, nan=np.inf) <= j_radius
    bits[:, BACK_JUNCTION] = np.nan_to_num(back, nan=np.inf) <= j_radius

    seg, owner, ring_ptr = building_edges(buildings)
    side_raw = np.zeros((n, 6))
    if n:
        if seg.shape[0]:
            lo = np.minimum(seg[:, :2].min(axis=0), seg[:, 2:].min(axis=0))
            hi = np.maximum(seg[:, :2].max(axis=0), seg[:, 2:].max(axis=0))
        else:
            lo = hi = np.zeros(2)
        cell = ray_len
        nx = int(min(4096, (hi[0] - lo[0]) // cell + 1))
        ny = int(min(4096, (hi[1] - lo[1]) // cell + 1))
        cell = max(cell, (hi[0] - lo[0]) / nx + 1e-9, (hi[1] - lo[1]) / ny + 1e-9)
        cell_ptr, cell_items = _grid_fill(seg, float(lo[0]), float(lo[1]), cell, nx, ny)
        block = max(1, min(n, 50_000)) if progress else n
        starts = range(0, n, block)
        if progress:
            from tqdm import tqdm

            starts = tqdm(starts, desc="BSD ray casting", unit="block", total=len(starts))
        for a in starts:
            sl = slice(a, min(n, a + block))
            bits_blk = np.zeros((sl.stop - sl.start, 4), dtype=np.uint8)
            raw_blk = np.zeros((sl.stop - sl.start, 6))
            _cast_rays(xy[sl], heading[sl], seg, owner, ring_ptr, cell_ptr, cell_items, float(lo[0]), float(lo[1]),
                       cell, nx, ny, ray_len, float(ray_step_deg), n_side, int(min_gap_rays), max_run,
                       -1.0 if depth_jump_m is None else float(depth_jump_m), float(touch_tol_m), bits_blk, raw_blk)
            bits[sl, RIGHT_GAP] = bits_blk[:, RIGHT_GAP]
            bits[sl, LEFT_GAP] = bits_blk[:, LEFT_GAP]
            side_raw[sl] = raw_blk
    raw = {
        "dist_front_junction_m": front,
        "dist_back_junction_m": back,
        "gap_run_max_right": side_raw[:, 0],
        "gap_run_max_left": side_raw[:, 1],
        "free_rays_right": side_raw[:, 2],
        "free_rays_left": side_raw[:, 3],
        "building_dist_min_right": side_raw[:, 4],
        "building_dist_min_left": side_raw[:, 5],
    }
    assert RIGHT_GAP == 1 and LEFT_GAP == 3  # the numba kernel writes these columns
    return bits, raw
