"""numba kernels of the histogram filter: one predict–update step over a chain, for one route or many.

A step, for belief ``b`` over the chain's filter states:

1. *conditional* transition weights (a control input, e.g. odometry) are
   normalised over each source's moves: ``scale[s] = b[s] / Σ_t w[t] c[t]``;
2. predict by *pulling* through the reversed chain:
   ``pred[j] = Σ_{t → j} scale[src t] · w[t] · e[t] · c[t]`` (``e``: evidence
   weights of the moves, e.g. the turn likelihood) — race-free in parallel;
3. jump: ``pred ← (1 - p) pred / Σ pred + p · start`` when ``p > 0``;
4. update: ``b'[j] = pred[j] · exp(ll[loc j] - max ll)``, normalised. When the
   evidence excludes every state, the belief restarts from the start prior
   times the likelihood (or the prior alone) and the step is flagged.

Transition weights come as integer codes per transition plus a small table
per step (``e[t] = ev_tab[ev_code[t]]``), in forward and in pull order; a
model without codes is a table of one weight per transition with the
identity (forward) or the pull permutation (pull) as codes. Tables are
linear (already exponentiated, maximum 1), so the inner loops have no exp.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True)
def _last_nonzero(tab):
    for c in range(tab.shape[0] - 1, -1, -1):
        if tab[c] != 0.0:
            return c
    return -1


@njit(cache=True)
def check_log_likelihood(ll):
    """(max finite value or -inf, index of the first NaN or -1, index of the first +inf or -1)."""
    hi = -np.inf
    for i in range(ll.shape[0]):
        v = ll[i]
        if v != v:
            return hi, i, -1
        if v == np.inf:
            return hi, -1, i
        if v > hi:
            hi = v
    return hi, -1, -1


# ---------------------------------------------------------------- many routes, parallel over routes
@njit(cache=True)
def _jump_update(nb, start, lik, loc, jump, moved):
    """Mix the jump into predicted masses ``nb`` (their sum ``moved``) and weigh by the likelihood, in place.

    Returns (total, best filter state, its unnormalised value). Called once per
    step: the loop stays inside.
    """
    a = (1.0 - jump) / moved if moved > 0.0 else 0.0
    total, best, best_v = 0.0, 0, -1.0
    for j in range(nb.shape[0]):
        v = (a * nb[j] + jump * start[j]) * lik[loc[j]]
        nb[j] = v
        total += v
        if v > best_v:
            best, best_v = j, v
    return total, best, best_v


@njit(cache=True)
def _restart(nb, start, lik, loc):
    """The collapse: the start prior × the likelihood (the prior alone when that excludes every state), in place.

    Returns (total, best filter state, its unnormalised value).
    """
    total, best, best_v = 0.0, 0, -1.0
    for j in range(nb.shape[0]):
        v = start[j] * lik[loc[j]]
        nb[j] = v
        total += v
    if not total > 0.0:
        nb[:] = start
        total = start.sum()
    for j in range(nb.shape[0]):
        if nb[j] > best_v:
            best, best_v = j, nb[j]
    return total, best, best_v


@njit(cache=True)
def _route_step(b, b_scale, nb, scale, first, loc, start, fwd_indptr, w_fwd, pred_indptr, pred_src, w_pull,
                ev_pull, ev_tab, cond_fwd, cond_pull, cond_tab, has_cond, jump, lik, cond_sorted, prune):
    """:func:`step_one` serially, for one route of a parallel batch, in as few passes as possible.

    The belief is ``b * b_scale`` (kept unnormalised between steps: the
    normalisation folds into the next pull); ``lik`` (N,) is the likelihood
    over graph states, already exponentiated (maximum 1). Writes the
    unnormalised new belief to ``nb`` and returns ``(total, reinitialised,
    best, best value)``, best and value meaningful when filter states are
    graph states.
    """
    s_count = b.shape[0]
    total = 0.0
    best, best_v = 0, -1.0
    cond_limit = _last_nonzero(cond_tab) if cond_sorted else cond_tab.shape[0]
    if first:
        for j in range(s_count):
            v = b[j] * b_scale * lik[loc[j]]
            nb[j] = v
            total += v
            if v > best_v:
                best, best_v = j, v
    else:
        # the loops are written out here, not in helper functions: numba does not inline a cached helper
        # into these loops, and the call per state costs 30x the work (measured)
        src, f = b, b_scale
        if has_cond:
            floor = 0.0
            if prune > 0.0:
                for s in range(s_count):
                    floor = max(floor, b[s])
                floor *= prune
            for s in range(s_count):
                scale[s] = 0.0
                if b[s] > floor:
                    z = 0.0
                    for t in range(fwd_indptr[s], fwd_indptr[s + 1]):
                        c = cond_fwd[t]
                        if c > cond_limit:  # codes ascend within a row: the rest weigh 0
                            break
                        z += w_fwd[t] * cond_tab[c]
                    if z > 0.0:
                        scale[s] = b[s] * b_scale / z
            src, f = scale, 1.0
        moved = 0.0
        for j in range(s_count):
            acc = 0.0
            for t in range(pred_indptr[j], pred_indptr[j + 1]):
                c = cond_pull[t]
                if c > cond_limit:  # codes ascend within a row: the rest weigh 0
                    break
                sc = src[pred_src[t]]
                if sc != 0.0:
                    acc += sc * w_pull[t] * ev_tab[ev_pull[t]] * cond_tab[c]
            pred = f * acc
            if jump > 0.0:
                nb[j] = pred
                moved += pred
            else:
                v = pred * lik[loc[j]]
                nb[j] = v
                total += v
                if v > best_v:
                    best, best_v = j, v
        if jump > 0.0:
            total, best, best_v = _jump_update(nb, start, lik, loc, jump, moved)
    if total > 0.0 and np.isfinite(total):
        return total, False, best, best_v
    total, best, best_v = _restart(nb, start, lik, loc)
    return total, True, best, best_v


@njit(cache=True)
def _graph_argmax(b, inv_total, loc, identity, best, best_v, node):
    """Most probable graph state and its probability (marginalising lifted states into ``node``)."""
    if identity:
        return best, best_v * inv_total
    node[:] = 0.0
    for k in range(b.shape[0]):
        node[loc[k]] += b[k]
    g = 0
    for i in range(1, node.shape[0]):
        if node[i] > node[g]:
            g = i
    return g, node[g] * inv_total


@njit(cache=True, parallel=True)
def step_many(beliefs, first, loc, start, fwd_indptr, w_fwd, pred_indptr, pred_src, w_pull, ev_pull, ev_tabs,
              cond_fwd, cond_pull, cond_tabs, has_cond, jump, ll, n_graph, cond_sorted, prune):
    """One step for R normalised beliefs (R, S) in place; ``ev_tabs``/``cond_tabs`` (R, C), ``ll`` (R, N).

    Returns estimates (R,), their probability (R,), reinitialised (R,); -1 in
    the estimates of routes whose ``ll`` holds NaN or +inf (the caller raises).
    """
    n_routes, s_count = beliefs.shape
    identity = s_count == n_graph
    est = np.empty(n_routes, dtype=np.int64)
    pmax = np.empty(n_routes)
    reinit = np.zeros(n_routes, dtype=np.bool_)
    for r in prange(n_routes):
        hi, bad_nan, bad_inf = check_log_likelihood(ll[r])
        if bad_nan >= 0 or bad_inf >= 0:
            est[r] = -1
            pmax[r] = np.nan
            continue
        lik = np.zeros(n_graph)
        if hi > -np.inf:
            for i in range(n_graph):
                lik[i] = np.exp(ll[r, i] - hi)
        nb = np.empty(s_count)
        scale = np.empty(s_count) if has_cond else nb
        total, flag, best, best_v = _route_step(beliefs[r], 1.0, nb, scale, first, loc, start, fwd_indptr, w_fwd,
                                                pred_indptr, pred_src, w_pull, ev_pull, ev_tabs[r], cond_fwd,
                                                cond_pull, cond_tabs[r], has_cond, jump, lik, cond_sorted, prune)
        inv = 1.0 / total
        for k in range(s_count):
            beliefs[r, k] = nb[k] * inv
        reinit[r] = flag
        est[r], pmax[r] = _graph_argmax(nb, inv, loc, identity, best, best_v, np.empty(0 if identity else n_graph))
    return est, pmax, reinit


@njit(cache=True, parallel=True)
def run_many_tables(loc, start, fwd_indptr, w_fwd, pred_indptr, pred_src, w_pull, ev_pull, ev_tabs, cond_fwd,
                    cond_pull, cond_tabs, has_cond, jump, lik_t, codes, n_graph, cond_sorted, prune):
    """Whole routes of discrete observations in parallel, every step in the kernel.

    ``lik_t`` (K, N) likelihood of each outcome at each graph state scaled so
    each row's maximum is 1, ``codes`` (R, L) observed outcomes,
    ``ev_tabs``/``cond_tabs`` (R, max(L-1, 1), C) the transition tables of each
    route and step. Returns estimates (R, L), max posterior (R, L), reinitialised (R, L).
    """
    n_routes, n_steps = codes.shape
    s_count = loc.shape[0]
    identity = s_count == n_graph
    est = np.empty((n_routes, n_steps), dtype=np.int64)
    pmax = np.empty((n_routes, n_steps))
    reinit = np.zeros((n_routes, n_steps), dtype=np.bool_)
    for r in prange(n_routes):
        b = start.copy()
        nb = np.empty(s_count)
        scale = np.empty(s_count) if has_cond else nb
        node = np.empty(0 if identity else n_graph)
        b_scale = 1.0
        for m in range(n_steps):
            mm = max(m - 1, 0)
            total, flag, best, best_v = _route_step(b, b_scale, nb, scale, m == 0, loc, start, fwd_indptr, w_fwd,
                                                    pred_indptr, pred_src, w_pull, ev_pull, ev_tabs[r, mm],
                                                    cond_fwd, cond_pull, cond_tabs[r, mm], has_cond, jump,
                                                    lik_t[codes[r, m]], cond_sorted, prune)
            b, nb = nb, b
            b_scale = 1.0 / total
            reinit[r, m] = flag
            est[r, m], pmax[r, m] = _graph_argmax(b, b_scale, loc, identity, best, best_v, node)
    return est, pmax, reinit


@njit(cache=True, parallel=True)
def run_many_rows(loc, start, pred_indptr, pred_src, w_rows, row_of, jump, lik_t, codes, n_graph):
    """:func:`run_many_tables` for the common sparse case: no conditional model, few distinct evidence tables.

    ``w_rows`` (U, T) the prior × evidence weight of every transition (pull
    order) for each of the U distinct evidence tables, ``row_of`` (R, max(L-1, 1))
    which one each route and step uses: one gather per transition, as the
    published-benchmark kernel had.
    """
    n_routes, n_steps = codes.shape
    s_count = loc.shape[0]
    identity = s_count == n_graph
    est = np.empty((n_routes, n_steps), dtype=np.int64)
    pmax = np.empty((n_routes, n_steps))
    reinit = np.zeros((n_routes, n_steps), dtype=np.bool_)
    for r in prange(n_routes):
        b = start.copy()
        nb = np.empty(s_count)
        node = np.empty(0 if identity else n_graph)
        b_scale = 1.0
        for m in range(n_steps):
            lik = lik_t[codes[r, m]]
            total, best, best_v = 0.0, 0, -1.0
            if m == 0:
                for j in range(s_count):
                    v = b[j] * lik[loc[j]]
                    nb[j] = v
                    total += v
                    if v > best_v:
                        best, best_v = j, v
            elif jump == 0.0 and identity:  # the common sparse case, one pass (written out: the hot loop)
                w = w_rows[row_of[r, m - 1]]
                for j in range(s_count):
                    acc = 0.0
                    for t in range(pred_indptr[j], pred_indptr[j + 1]):
                        acc += b[pred_src[t]] * w[t]
                    v = b_scale * acc * lik[j]
                    nb[j] = v
                    total += v
                    if v > best_v:
                        best, best_v = j, v
            else:
                w = w_rows[row_of[r, m - 1]]
                moved = 0.0
                for j in range(s_count):
                    acc = 0.0
                    for t in range(pred_indptr[j], pred_indptr[j + 1]):
                        acc += b[pred_src[t]] * w[t]
                    pred = b_scale * acc
                    if jump > 0.0:
                        nb[j] = pred
                        moved += pred
                    else:
                        v = pred * lik[loc[j]]
                        nb[j] = v
                        total += v
                        if v > best_v:
                            best, best_v = j, v
                if jump > 0.0:
                    total, best, best_v = _jump_update(nb, start, lik, loc, jump, moved)
            flag = False
            if not (total > 0.0 and np.isfinite(total)):  # collapse: restart from the start prior × likelihood
                flag = True
                total, best, best_v = _restart(nb, start, lik, loc)
            b, nb = nb, b
            b_scale = 1.0 / total
            reinit[r, m] = flag
            est[r, m], pmax[r, m] = _graph_argmax(b, b_scale, loc, identity, best, best_v, node)
    return est, pmax, reinit
