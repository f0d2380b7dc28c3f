"""numba kernel of the exhaustive route search (the published StreetLearn search).

Candidates are stored as a tree in an arena: each candidate route is its last
state plus a pointer to the candidate it extends, so extending a route costs
O(1) and the no-revisit check walks at most L parents. The walk (a chain of
dependent loads) is skipped when the edge lies on no cycle short enough to
close, or when a 64-bit signature of the route's states (bit ``state % 64``)
shows the state cannot be on it. Per step the kernel

1. extends every surviving candidate (in sorted order) to each successor not
   already on its route, in successor order — the published ``RRextend``;
2. with turns, keeps only the extensions whose turn code equals the observed one;
3. adds the step's cost of each candidate's last state;
4. sorts stably by accumulated cost (ties keep extension order, as MATLAB's
   ``sort`` does) and culls to ``floor(n / 100 * percent)`` when more than
   ``min_candidates`` remain — the published ``Nclosest``.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True)
def _turn_code(h_from: float, h_to: float, mode: int, threshold: float) -> int:
    d = h_to - h_from
    if d > 180.0:
        d -= 360.0
    elif d < -180.0:
        d += 360.0
    if mode == 1:  # binary
        return 1 if abs(d) > threshold else 0
    if d > threshold:  # three-class: 2 right, 1 left, 0 none
        return 2
    if d < -threshold:
        return 1
    return 0


@njit(cache=True)
def _stable_order(dist: np.ndarray, integral: bool) -> np.ndarray:
    """Stable ascending order of ``dist`` (counting sort when all values are small integers)."""
    n = dist.shape[0]
    if integral and n > 0:
        hi = int(dist.max())
        if hi < 4 * n + 1024:
            counts = np.zeros(hi + 2, dtype=np.int64)
            for i in range(n):
                counts[int(dist[i]) + 1] += 1
            for v in range(1, hi + 2):
                counts[v] += counts[v - 1]
            order = np.empty(n, dtype=np.int64)
            for i in range(n):
                v = int(dist[i])
                order[counts[v]] = i
                counts[v] += 1
            return order
    return np.argsort(dist, kind="mergesort")


@njit(cache=True)
def edge_cycle_lengths(indptr: np.ndarray, indices: np.ndarray, cap: int) -> np.ndarray:
    """Length in edges of the shortest directed cycle through each edge (``cap + 1`` if longer than ``cap``).

    A route of ``m`` states can revisit a state through edge ``s -> t`` only if
    the edge lies on a cycle of at most ``m`` edges, so the kernel skips the
    no-revisit walk for every other extension.
    """
    n = indptr.shape[0] - 1
    n_edges = indices.shape[0]
    out = np.full(n_edges, cap + 1, dtype=np.int32)
    stamp = np.zeros(n, dtype=np.int64)
    depth = np.zeros(n, dtype=np.int32)
    queue = np.empty(n, dtype=np.int32)
    for s in range(n):
        for e in range(indptr[s], indptr[s + 1]):
            t = indices[e]
            if t == s:
                out[e] = 1
                continue
            mark = e + 1
            head, tail = 0, 1
            queue[0] = t
            stamp[t] = mark
            depth[t] = 0
            found = False
            while head < tail and not found:
                u = queue[head]
                head += 1
                if depth[u] + 1 >= cap:  # a cycle through s -> t would exceed cap edges
                    continue
                for f in range(indptr[u], indptr[u + 1]):
                    w = indices[f]
                    if w == s:
                        out[e] = depth[u] + 2
                        found = True
                        break
                    if stamp[w] != mark:
                        stamp[w] = mark
                        depth[w] = depth[u] + 1
                        queue[tail] = w
                        tail += 1
    return out


@njit(cache=True)
def _grow(a: np.ndarray, need: int) -> np.ndarray:
    if need <= a.shape[0]:
        return a
    b = np.empty(max(need, 2 * a.shape[0]), dtype=a.dtype)
    b[: a.shape[0]] = a
    return b


@njit(cache=True)
def route_search(indptr: np.ndarray, indices: np.ndarray, edge_cycle: np.ndarray, heading: np.ndarray,
                 costs: np.ndarray, turns: np.ndarray, turn_mode: int, threshold: float,
                 cull_percent: np.ndarray, min_candidates: int, integral: bool, top_k: int):
    """Run the exhaustive route search over ``L`` observations.

    Parameters
    ----------
    indptr, indices
        Successor CSR of the graph.
    edge_cycle
        (E,) shortest cycle through each edge, from :func:`edge_cycle_lengths`
        with ``cap >= L``.
    heading
        (N,) headings in degrees.
    costs
        (L, N) cost of observing step ``m`` at each state.
    turns
        (L-1,) observed turn codes (ignored when ``turn_mode == 0``).
    turn_mode
        0 no turn filter, 1 binary, 2 three-class (left / right / none).
    threshold
        Turn threshold in degrees.
    cull_percent
        (L,) percentage of candidates kept at each step.
    min_candidates
        Culling applies only when more candidates than this remain.
    integral
        Costs are small non-negative integers (enables a counting sort).
    top_k
        Number of best routes reported per step.

    Returns
    -------
    top_routes : (L, top_k, L) int32, -1 padded; ``top_routes[m, j, :m+1]`` is the
        j-th best route after ``m + 1`` observations.
    top_cost : (L, top_k) float64 accumulated cost of those routes (inf where absent).
    n_candidates : (L,) int64 candidates kept after each step.
    """
    n_steps, n = costs.shape
    top_routes = np.full((n_steps, top_k, n_steps), -1, dtype=np.int32)
    top_cost = np.full((n_steps, top_k), np.inf)
    n_cand = np.zeros(n_steps, dtype=np.int64)

    # arena of all kept candidates, level by level, each level in sorted order
    arena_node = np.empty(4 * n, dtype=np.int32)
    arena_parent = np.empty(4 * n, dtype=np.int32)
    arena_sig = np.empty(4 * n, dtype=np.uint64)  # bit (state % 64) of every state on the route
    level_start = 0
    level_count = 0
    level_dist = np.zeros(0)

    for m in range(n_steps):
        # 1-2. candidates of this step (all states at m == 0), turn-filtered
        if m == 0:
            cand_node = np.arange(n).astype(np.int32)
            cand_parent = np.full(n, -1, dtype=np.int32)
            cand_sig = np.empty(n, dtype=np.uint64)
            for i in range(n):
                cand_sig[i] = np.uint64(1) << np.uint64(i & 63)
            cand_dist = np.zeros(n)
            nc = n
        else:
            cap = 0
            for c in range(level_count):
                s = arena_node[level_start + c]
                cap += indptr[s + 1] - indptr[s]
            cand_node = np.empty(cap, dtype=np.int32)
            cand_parent = np.empty(cap, dtype=np.int32)
            cand_sig = np.empty(cap, dtype=np.uint64)
            cand_dist = np.empty(cap)
            nc = 0
            for c in range(level_count):
                gid = level_start + c
                s = arena_node[gid]
                sig = arena_sig[gid]
                for e in range(indptr[s], indptr[s + 1]):
                    t = indices[e]
                    bit = np.uint64(1) << np.uint64(t & 63)
                    # routes of m states close no cycle longer than m; a clear bit rules t out
                    g = gid if (edge_cycle[e] <= m and (sig & bit) != 0) else -1
                    revisit = False
                    while g >= 0:
                        if arena_node[g] == t:
                            revisit = True
                            break
                        g = arena_parent[g]
                    if revisit:
                        continue
                    if turn_mode != 0 and _turn_code(heading[s], heading[t], turn_mode, threshold) != turns[m - 1]:
                        continue
                    cand_node[nc] = t
                    cand_parent[nc] = gid
                    cand_sig[nc] = sig | bit
                    cand_dist[nc] = level_dist[c]
                    nc += 1
        # 3. accumulate cost
        cost_m = costs[m]
        for i in range(nc):
            cand_dist[i] += cost_m[cand_node[i]]
        # 4. stable sort, cull
        order = _stable_order(cand_dist[:nc], integral)
        keep = nc
        if nc > min_candidates:
            keep = int(np.floor(nc / 100.0 * cull_percent[m]))
        new_start = level_start + level_count
        arena_node = _grow(arena_node, new_start + keep)
        arena_parent = _grow(arena_parent, new_start + keep)
        arena_sig = _grow(arena_sig, new_start + keep)
        new_dist = np.empty(keep)
        for j in range(keep):
            i = order[j]
            arena_node[new_start + j] = cand_node[i]
            arena_parent[new_start + j] = cand_parent[i]
            arena_sig[new_start + j] = cand_sig[i]
            new_dist[j] = cand_dist[i]
        level_start, level_count, level_dist = new_start, keep, new_dist
        n_cand[m] = keep
        # report the best routes (walk parents back to the start)
        for j in range(min(top_k, keep)):
            g = level_start + j
            top_cost[m, j] = new_dist[j]
            pos = m
            while g >= 0:
                top_routes[m, j, pos] = arena_node[g]
                g = arena_parent[g]
                pos -= 1
        if keep == 0:
            break
    return top_routes, top_cost, n_cand


@njit(cache=True, parallel=True)
def route_search_batch(indptr: np.ndarray, indices: np.ndarray, edge_cycle: np.ndarray, heading: np.ndarray,
                       cost_table: np.ndarray, obs_codes: np.ndarray, turns: np.ndarray, turn_mode: int,
                       threshold: float, cull_percent: np.ndarray, min_candidates: int):
    """Route search of many routes of discrete observations in parallel (best route per step only).

    ``cost_table`` (K, N) is the cost of each observation outcome at each state
    (the Hamming table of :func:`maps.descriptors.hamming_table` for BSD bits),
    ``obs_codes`` (R, L) the observed outcomes, ``turns`` (R, L-1). Returns
    ``best`` (R, L, L) int32 and ``n_candidates`` (R, L).
    """
    n_routes, n_steps = obs_codes.shape
    n = cost_table.shape[1]
    best = np.full((n_routes, n_steps, n_steps), -1, dtype=np.int32)
    n_cand = np.zeros((n_routes, n_steps), dtype=np.int64)
    for r in prange(n_routes):
        costs = np.empty((n_steps, n))
        for m in range(n_steps):
            costs[m] = cost_table[obs_codes[r, m]]
        top, _, nc = route_search(indptr, indices, edge_cycle, heading, costs, turns[r], turn_mode, threshold,
                                  cull_percent, min_candidates, True, 1)
        best[r] = top[:, 0, :]
        n_cand[r] = nc
    return best, n_cand
