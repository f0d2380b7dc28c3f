"""numba dynamic programme of the Viterbi matcher (min-sum over a lifted chain)."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

_TIE_TOL = 1e-9


@njit(cache=True)
def viterbi_route(cost, loc, start_cost, indptr, indices, w_log, ev_fwd, ev_logs, cond_fwd, cond_logs, has_cond,
                  use_prior):
    """Best route after every step of one route.

    ``cost`` (L, N) per-step cost of each graph state; ``start_cost`` (S,) cost of
    starting in each filter state (inf: cannot start there); ``w_log`` (T,) log
    prior transition probabilities (used when ``use_prior``); ``ev_logs`` /
    ``cond_logs`` (max(L-1, 1), C) log evidence / conditional weight of each
    transition code at each step (``ev_fwd``, ``cond_fwd``: the codes). A
    conditional weight is normalised over the source's transitions.
    Returns routes (L, L) int64 (-1 padded; all -1 when nothing is feasible),
    best cost (L,) and tie (L,) bool (another route reaches the same cost).
    """
    n_steps = cost.shape[0]
    s_count = loc.shape[0]
    d = np.empty(s_count)
    nd = np.empty(s_count)
    tie = np.zeros(s_count, dtype=np.bool_)
    ntie = np.zeros(s_count, dtype=np.bool_)
    bp = np.full((n_steps, s_count), -1, dtype=np.int64)
    routes = np.full((n_steps, n_steps), -1, dtype=np.int64)
    best_cost = np.full(n_steps, np.inf)
    best_tie = np.zeros(n_steps, dtype=np.bool_)
    for k in range(s_count):
        d[k] = start_cost[k] + cost[0, loc[k]]
    for m in range(n_steps):
        if m > 0:
            nd[:] = np.inf
            ntie[:] = False
            ev_log, cond_log = ev_logs[m - 1], cond_logs[m - 1]
            for k in range(s_count):
                if d[k] == np.inf:
                    continue
                log_z = 0.0
                if has_cond:
                    z = 0.0
                    for t in range(indptr[k], indptr[k + 1]):
                        z += np.exp(w_log[t] + cond_log[cond_fwd[t]])
                    if not z > 0.0:
                        continue
                    log_z = np.log(z)
                for t in range(indptr[k], indptr[k + 1]):
                    c = d[k] - ev_log[ev_fwd[t]] - cond_log[cond_fwd[t]] + log_z
                    if use_prior:
                        c -= w_log[t]
                    if c == np.inf or c != c:
                        continue
                    j = indices[t]
                    if c < nd[j] - _TIE_TOL:
                        nd[j] = c
                        bp[m, j] = k
                        ntie[j] = tie[k]
                    elif c <= nd[j] + _TIE_TOL:
                        ntie[j] = True
            for j in range(s_count):
                d[j] = nd[j] + cost[m, loc[j]] if nd[j] < np.inf else np.inf
                tie[j] = ntie[j]
        best = -1
        for k in range(s_count):
            if d[k] < np.inf and (best < 0 or d[k] < d[best] - _TIE_TOL):
                best = k
        if best < 0:
            continue
        for k in range(s_count):
            if k != best and d[k] <= d[best] + _TIE_TOL:
                best_tie[m] = True
        best_tie[m] = best_tie[m] or tie[best]
        best_cost[m] = d[best]
        k = best
        for back in range(m, -1, -1):
            routes[m, back] = loc[k]
            if back > 0:
                k = bp[back, k]
    return routes, best_cost, best_tie


@njit(cache=True, parallel=True)
def viterbi_batch_table(table_cost_t, codes, loc, start_cost, indptr, indices, w_log, ev_fwd, ev_logs, cond_fwd,
                        cond_logs, has_cond, use_prior):
    """:func:`viterbi_route` for R routes of discrete observations; ``table_cost_t`` (K, N) cost per outcome,
    ``ev_logs`` / ``cond_logs`` (R, max(L-1, 1), C)."""
    n_routes, n_steps = codes.shape
    n = table_cost_t.shape[1]
    out = np.empty((n_routes, n_steps, n_steps), dtype=np.int64)
    costs = np.empty((n_routes, n_steps))
    ties = np.empty((n_routes, n_steps), dtype=np.bool_)
    for r in prange(n_routes):
        cost = np.empty((n_steps, n))
        for m in range(n_steps):
            cost[m] = table_cost_t[codes[r, m]]
        routes, c, t = viterbi_route(cost, loc, start_cost, indptr, indices, w_log, ev_fwd, ev_logs[r], cond_fwd,
                                     cond_logs[r], has_cond, use_prior)
        out[r] = routes
        costs[r] = c
        ties[r] = t
    return out, costs, ties
