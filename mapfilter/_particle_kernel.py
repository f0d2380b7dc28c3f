"""numba kernels of the particle filter over the filter states of a chain.

One step of one route (:func:`route_step`): move every particle along a
transition drawn in proportion to its weight × the transition evidence (the
optimal proposal for what was measured between the observations, which keeps
hard turn constraints from killing particles), multiply its importance weight
by the evidence it explained, jump with the motion's jump probability, weigh
by the observation likelihood, and resample by the chosen scheme when the
effective sample size drops. Uniforms come in as arrays: from the filter's
own ``numpy.random.Generator`` in ``step()``, and from a counter-based
generator (splitmix64 of seed, route, step, purpose, particle) in the batch
kernel, so batches are reproducible under ``prange``.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from mapfilter.resampling import resample_indices

_MASK = np.uint64(0xFFFFFFFFFFFFFFFF)


@njit(cache=True)
def _mix(x):
    x = (x + np.uint64(0x9E3779B97F4A7C15)) & _MASK
    x = ((x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & _MASK
    x = ((x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & _MASK
    return x ^ (x >> np.uint64(31))


@njit(cache=True)
def uniform(seed, a, b, c):
    """A uniform in [0, 1) determined by (seed, a, b, c)."""
    h = _mix(np.uint64(seed))
    h = _mix(h ^ np.uint64(a))
    h = _mix(h ^ np.uint64(b))
    h = _mix(h ^ np.uint64(c))
    return (h >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def _fill_uniforms(seed, r, m, out):
    """(3, P) uniforms of route ``r`` at step ``m``: moves, jumps, resampling."""
    for k in range(3):
        for i in range(out.shape[1]):
            out[k, i] = uniform(seed, r, m, 3 * i + k)


@njit(cache=True)
def _draw(cdf, uniforms, state, logw):
    """Stratified draw of every particle from an unnormalised CDF over filter states; weights reset."""
    n, n_p = cdf.shape[0], state.shape[0]
    j = 0
    for i in range(n_p):
        u = (i + uniforms[i]) / n_p * cdf[n - 1]
        while j < n - 1 and cdf[j] <= u:
            j += 1
        state[i] = j
        logw[i] = 0.0


@njit(cache=True)
def _start_cdf(start, lik_at, lik):
    cdf = np.empty(start.shape[0])
    acc = 0.0
    for k in range(start.shape[0]):
        acc += start[k] * lik[lik_at[k]]
        cdf[k] = acc
    if not acc > 0.0:  # the likelihood excludes every start state: the prior alone
        acc = 0.0
        for k in range(start.shape[0]):
            acc += start[k]
            cdf[k] = acc
    return cdf


@njit(cache=True)
def _propagate(state, logw, fwd_indptr, indices, w_fwd, ev_fwd, ev_tab, cond_fwd, cond_tab, u_move):
    """Move each live particle along a transition drawn ∝ prior × evidence; weight × the evidence explained."""
    for i in range(state.shape[0]):
        if logw[i] == -np.inf:
            continue
        k = state[i]
        lo, hi = fwd_indptr[k], fwd_indptr[k + 1]
        z, total = 0.0, 0.0
        for t in range(lo, hi):
            wc = w_fwd[t] * cond_tab[cond_fwd[t]]
            z += wc
            total += wc * ev_tab[ev_fwd[t]]
        if z == 0.0 or total == 0.0:  # nowhere to go that explains the measurements
            logw[i] = -np.inf
            continue
        target = u_move[i] * total
        acc = 0.0
        pick = indices[hi - 1]
        for t in range(lo, hi):
            acc += w_fwd[t] * cond_tab[cond_fwd[t]] * ev_tab[ev_fwd[t]]
            if target < acc:
                pick = indices[t]
                break
        state[i] = pick
        logw[i] += np.log(total / z)


@njit(cache=True)
def route_step(state, logw, first, loc, start, start_cdf, fwd_indptr, indices, w_fwd, ev_fwd, ev_tab, cond_fwd,
               cond_tab, jump, lik, lik_at, uniforms, scheme, ess_frac, node, query):
    """One step of one route in place. Returns (best graph state, its probability, reinitialised, resampled, the
    probability of graph state ``query``; 0 when ``query`` < 0).

    ``lik`` likelihood (exponentiated, maximum 1) that filter state ``s`` reads at ``lik_at[s]``: its graph
    state (``lik_at`` the chain's locations) or its class (a model held by classes of states);
    ``start_cdf`` (S,) CDF of the start prior (for jumps); ``uniforms`` (3, P);
    ``node`` (N,) zeroed scratch, left zeroed.
    """
    n_p = state.shape[0]
    reinit = False
    alive = False
    if not first:
        _propagate(state, logw, fwd_indptr, indices, w_fwd, ev_fwd, ev_tab, cond_fwd, cond_tab, uniforms[0])
        if jump > 0.0:
            total = start_cdf[start_cdf.shape[0] - 1]
            for i in range(n_p):
                u = uniforms[1, i]
                if u < jump and logw[i] > -np.inf:  # u / jump is a fresh uniform given u < jump
                    target = u / jump * total
                    # the first state whose CDF exceeds the target (binary search: the map may be millions)
                    state[i] = min(np.searchsorted(start_cdf, target, side="right"), start_cdf.shape[0] - 1)
        for i in range(n_p):
            if logw[i] > -np.inf:
                lv = lik[lik_at[state[i]]]
                logw[i] = logw[i] + np.log(lv) if lv > 0.0 else -np.inf
                if logw[i] > -np.inf:
                    alive = True
    if first or not alive:  # first step, or every particle excluded: (re)draw from prior × likelihood
        _draw(_start_cdf(start, lik_at, lik), uniforms[2], state, logw)
        reinit = not first
    hi = -np.inf
    for i in range(n_p):
        if logw[i] > hi:
            hi = logw[i]
    w = np.empty(n_p)
    tot = 0.0
    for i in range(n_p):
        w[i] = np.exp(logw[i] - hi)
        tot += w[i]
    sq = 0.0
    for i in range(n_p):
        w[i] /= tot
        sq += w[i] * w[i]
    for i in range(n_p):
        node[loc[state[i]]] += w[i]
    best, bestp = loc[state[0]], -1.0
    for i in range(n_p):
        g = loc[state[i]]
        if node[g] > bestp or (node[g] == bestp and g < best):
            best, bestp = g, node[g]
    p_query = node[query] if query >= 0 else 0.0
    for i in range(n_p):
        node[loc[state[i]]] = 0.0
    resampled = False
    if 1.0 / sq < ess_frac * n_p:
        idx = np.empty(n_p, dtype=np.int64)
        resample_indices(w, uniforms[2], scheme, idx)
        moved = state[idx]
        state[:] = moved
        logw[:] = 0.0
        resampled = True
    else:
        for i in range(n_p):
            logw[i] = np.log(w[i]) if w[i] > 0.0 else -np.inf
    return best, bestp, reinit, resampled, p_query


@njit(cache=True, parallel=True)
def run_many(states, logws, first, loc, start, start_cdf, fwd_indptr, indices, w_fwd, ev_fwd, ev_tabs, cond_fwd,
             cond_tabs, jump, lik_rows, lik_at, row_of, scheme, ess_frac, seed, route_ids, m, nodes, query):
    """:func:`route_step` for a chunk of routes (rows of ``states``); route ``k`` weighs by ``lik_rows[row_of[k]]``
    read through ``lik_at``
    (a tabulated model's rows and the observed outcomes, or one row per route), ``*_tabs`` (R, C);
    ``nodes`` (threads, N) zeroed scratch, left zeroed; ``query`` (R,) graph states whose probability is
    returned too (size 0: none)."""
    n_routes, n_p = states.shape
    est = np.empty(n_routes, dtype=np.int64)
    pmax = np.empty(n_routes)
    reinit = np.zeros(n_routes, dtype=np.bool_)
    asked = query.shape[0] > 0
    pq = np.zeros(n_routes if asked else 0)
    n_chunks = nodes.shape[0]
    for c in prange(n_chunks):  # one scratch per chunk of routes: no (N,) allocation per route and step
        for k in range(c, n_routes, n_chunks):
            u = np.empty((3, n_p))
            _fill_uniforms(seed, route_ids[k], m, u)
            b, p, f, _, p_q = route_step(states[k], logws[k], first, loc, start, start_cdf, fwd_indptr, indices,
                                         w_fwd, ev_fwd, ev_tabs[k], cond_fwd, cond_tabs[k], jump, lik_rows[row_of[k]],
                                         lik_at, u, scheme, ess_frac, nodes[c], query[k] if asked else -1)
            est[k], pmax[k], reinit[k] = b, p, f
            if asked:
                pq[k] = p_q
    return est, pmax, reinit, pq


@njit(cache=True)
def particle_support(locs, w, node):
    """Graph states holding particles (ascending) and their summed normalised weights ``w``.

    ``node`` (N,) zeroed scratch, left zeroed: the cost is the particles', not the map's.
    """
    idx = np.empty(locs.shape[0], dtype=np.int64)
    m = 0
    for i in range(locs.shape[0]):
        g = locs[i]
        if node[g] == 0.0 and w[i] > 0.0:
            idx[m] = g
            m += 1
        node[g] += w[i]
    idx = idx[:m]
    idx.sort()
    p = np.empty(m)
    for i in range(m):
        p[i] = node[idx[i]]
    for i in range(locs.shape[0]):
        node[locs[i]] = 0.0
    return idx, p
