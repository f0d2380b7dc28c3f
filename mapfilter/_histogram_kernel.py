"""numba kernels of the histogram filter: one predict–update step over a chain, on the whole map or on an active set.

A step, for the belief ``b · b_scale`` over the chain's filter states:

1. *conditional* transition weights (a control input, e.g. odometry) are
   normalised over each source's moves: ``b[s] / Σ_t w[t] c[t]``;
2. predict: ``pred[j] = Σ_{t: s → j} b[s] · w[t] · e[t] · c[t]`` (``e``: the
   evidence weights of the moves, e.g. the turn likelihood);
3. jump: ``pred ← (1 - p) pred / Σ pred + p · start`` when ``p > 0``;
4. update: ``b'[j] = pred[j] · exp(ll[loc j] - max ll)``. When the evidence
   excludes every state, the belief restarts from the start prior times the
   likelihood (or the prior alone) and the step is flagged.

Two ways to predict, one result:

* **dense** — every filter state *pulls* through the reversed chain (race
  free, sequential reads): the cost of the whole map;
* **active set** — only the states holding mass (``act``) *push* along their
  forward transitions into a zeroed scratch, listing the states they reach:
  the cost of the belief. After the update, states below ``threshold`` × the
  largest are dropped. Their mass, and the jump's mass spread over the prior,
  form the **background**: a scalar share ``bg`` of the belief assumed spread
  like the start prior, moved by the jump and weighed by the prior-averaged
  likelihood ``lik_mean = Σ start · lik``. It is never written state by state
  unless ``materialise`` asks (the filter's fallback to the full map, when the
  background's share grows: the evidence turned against the active set).

With ``threshold = 0`` the step is the exact filter (dense, jump written at
every state). Transition weights come as integer codes per transition plus a
small table per step (``e[t] = ev_tab[ev_code[t]]``), in forward and in pull
order; a model without codes is a table of one weight per transition. Every
move's weight is rounded as ``((w · e) · c)`` whether ``w · e`` is formed here
or precomputed for a recurring table: a filter's result never depends on
what it computed before. Tables
and likelihoods are linear (exponentiated, maximum 1), so inner loops have no
exp, except for a likelihood given in log form (``log_lik``: any model's
(N,) vector, exponentiated at the states a step touches).

The loops are written out in the step, not in helper functions: numba does not
inline a cached helper called per state, and that call costs many times the
work. The one helper used per state, :func:`_lik`, is inlined at the IR level
(``inline="always"``; measured as fast as the loop written out).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from mapfilter._road_kernel import (  # _U: unsigned array indices in the hot loops (see its comment)
    _U,
    STEP_CHUNKS,
    chunk_scratch,
    compiled,
    first_largest,
    in_chunk_order,
    predict_dense,
    predict_dense_threaded,
    push_active,
    states_above,
)

#: with a jump, an active state holding at most this multiple of the background's share at it (the mass a
#: fresh jump gives it) is folded back into the background: the jump's floor does not keep the whole map active
FOLD = 2.0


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


@njit(cache=True)
def prior_mean_likelihood(ll, hi, start_graph):
    """``Σ_i start_graph[i] · exp(ll[i] - hi)``: the likelihood averaged over the start prior (graph states)."""
    acc = 0.0
    for i in range(ll.shape[0]):
        w = start_graph[i]
        if w > 0.0:
            acc += w * np.exp(ll[i] - hi)
    return acc


@njit(cache=True)
def _background_evidence(ev_tab, ev_mass):
    """Share of the prior-spread background surviving a step's evidence table (1 when uncoded: a bound)."""
    if ev_mass.shape[0] == 0:
        return 1.0
    acc = 0.0
    for c in range(min(ev_mass.shape[0], ev_tab.shape[0])):
        acc += ev_tab[c] * ev_mass[c]
    return acc


@njit(cache=True, inline="always")
def _lik(lik, at, j, direct, log_lik, hi):
    """Likelihood of filter state ``j``: ``lik[j]`` (``direct``) or ``lik[at[j]]`` (its graph state's or its
    class's), linear or ``exp(log - hi)`` (``hi = inf``: every state excluded)."""
    i = _U(j) if direct else _U(at[_U(j)])
    if log_lik:
        return np.exp(lik[i] - hi)
    return lik[i]


def _pull(pred_indptr, pred_src, w_pull, ev_pull, ev_tab, pull_has_ev, src, lik, lik_at, lik_direct, log_lik, hi, f, nb,
          threshold):
    """The dense step of a chain without a conditional model or a jump: ``nb[j] = f · Σ src[pred] · w_pull
    (· ev_tab[ev_pull] with ``pull_has_ev``) · lik(j)`` (linear, or ``exp(lik - hi)`` with ``log_lik``) at
    every state, in :data:`~mapfilter._road_kernel.STEP_CHUNKS` chunks of states, each summed apart and added in
    chunk order (the serial and the threaded build give the same numbers); (kept, best, best_v, n_big) as
    :func:`step_route`'s loops count them."""
    n = nb.shape[0]
    n_chunks, sums, best_c, big_c = chunk_scratch(n, 2)  # sums: kept, best_v of each chunk
    for ch in prange(n_chunks):
        kept, best, best_v, n_big = 0.0, 0, 0.0, 0
        for j in range(ch * n // n_chunks, (ch + 1) * n // n_chunks):
            acc = 0.0
            if pull_has_ev:
                for t in range(pred_indptr[_U(j)], pred_indptr[_U(j + 1)]):
                    acc += src[_U(pred_src[_U(t)])] * (w_pull[_U(t)] * ev_tab[_U(ev_pull[_U(t)])])
            else:
                for t in range(pred_indptr[_U(j)], pred_indptr[_U(j + 1)]):
                    acc += src[_U(pred_src[_U(t)])] * w_pull[_U(t)]
            v = f * acc * _lik(lik, lik_at, j, lik_direct, log_lik, hi)
            nb[_U(j)] = v
            kept += v
            if v > best_v:
                best, best_v = j, v
            n_big += v > threshold * best_v
        sums[ch, 0], sums[ch, 1], best_c[ch], big_c[ch] = kept, best_v, best, n_big
    best, best_v = first_largest(best_c, sums[:, 1], 0.0)
    return in_chunk_order(sums[:, 0]), best, best_v, states_above(sums[:, 1], big_c, threshold * best_v)


#: the dense step of a large chain on every thread (:func:`_pull`; ``HistogramFilter.step``)
pull_threaded = compiled(_pull, "pull_threaded", parallel=True)


def _count_at_least(v, floor):
    """How many entries of ``v`` are at least ``floor``, in chunks."""
    n = v.shape[0]
    n_chunks = max(1, min(STEP_CHUNKS, n))
    counts = np.zeros(n_chunks, dtype=np.int64)
    for ch in prange(n_chunks):
        c = 0
        for j in range(ch * n // n_chunks, (ch + 1) * n // n_chunks):
            c += v[_U(j)] >= floor
        counts[ch] = c
    return counts.sum()


#: the exact count of the states a large map's active set would list (:func:`_count_at_least` on every thread)
count_at_least_threaded = compiled(_count_at_least, "count_at_least_threaded", parallel=True)


def _jump_update(nb, start, lik, lik_at, lik_direct, log_lik, hi, a, c, fold_c):
    """The update of a step with a jump (or the background written out): ``nb[j] = (a · nb[j] + c · start[j]) ·
    lik(j)`` at every state, negated where the state's own mass ``a · nb[j]`` is at most ``fold_c`` × its
    background floor (it may fold back into the background: :func:`_compact`); (kept, best, best_v, n_above) —
    ``n_above`` the states with mass that are not marked. In :data:`~mapfilter._road_kernel.STEP_CHUNKS` chunks
    of states, each summed apart and added in chunk order: the serial and the threaded build give the same
    numbers."""
    n = nb.shape[0]
    n_chunks, sums, best_c, above_c = chunk_scratch(n, 2)  # sums: kept, best_v of each chunk
    for ch in prange(n_chunks):
        kept, best, best_v, n_above = 0.0, 0, 0.0, 0
        for j in range(ch * n // n_chunks, (ch + 1) * n // n_chunks):
            lj = _lik(lik, lik_at, j, lik_direct, log_lik, hi)
            own = a * nb[_U(j)]
            st = start[_U(j)]
            v = (own + c * st) * lj
            kept += v
            if v > best_v:
                best, best_v = j, v
            if own <= fold_c * st and v > 0.0:
                v = -v
            else:
                n_above += v > 0.0
            nb[_U(j)] = v
        sums[ch, 0], sums[ch, 1], best_c[ch], above_c[ch] = kept, best_v, best, n_above
    best, best_v = first_largest(best_c, sums[:, 1], 0.0)
    return in_chunk_order(sums[:, 0]), best, best_v, above_c.sum()


#: :func:`_jump_update` serially (small maps, the batch's routes) and on every thread (a large map stepped alone)
jump_update = compiled(_jump_update, "jump_update")
jump_update_threaded = compiled(_jump_update, "jump_update_threaded", parallel=True)


def _compact(nb, nact, thr, fold, push_limit):
    """After :func:`_jump_update` on the active set: drop the states of ``nb`` below ``thr`` and list the rest in
    ``nact`` (ascending).

    A negated entry is a state :func:`_jump_update` marked: with ``fold`` it folds back into the background,
    else it is kept (as its absolute value) like any other. Returns (listed, or -1 when more than
    ``push_limit``; folded mass, dropped mass, the largest kept state, its value). In
    :data:`~mapfilter._road_kernel.STEP_CHUNKS` chunks of states: each lists its states from its own first
    index on (branch-free: every index is written, only the kept ones advance; zeros from hard evidence are
    frequent and unpredictable), and the lists are then moved together in chunk order; the sums are added in
    chunk order (the serial and the threaded build give the same numbers).
    """
    n = nb.shape[0]
    n_chunks, sums, best_c, listed_c = chunk_scratch(n, 3)  # sums: folded, dropped, best_v of each chunk
    for ch in prange(n_chunks):
        j0 = ch * n // n_chunks
        k = j0
        folded, dropped, best, best_v = 0.0, 0.0, 0, 0.0
        for j in range(j0, (ch + 1) * n // n_chunks):
            v = nb[_U(j)]
            marked = v < 0.0
            av = -v if marked else v
            fold_j = fold and marked
            keep = (not fold_j) and av >= thr
            folded += av if fold_j else 0.0
            dropped += av if not (keep or fold_j) else 0.0
            nb[_U(j)] = av if keep else 0.0
            nact[_U(k)] = j
            k += keep
            if keep and av > best_v:
                best, best_v = j, av
        sums[ch, 0], sums[ch, 1], sums[ch, 2] = folded, dropped, best_v
        best_c[ch], listed_c[ch] = best, k - j0
    folded, dropped = in_chunk_order(sums[:, 0]), in_chunk_order(sums[:, 1])
    best, best_v = first_largest(best_c, sums[:, 2], 0.0)
    k = listed_c.sum()
    if k > push_limit:
        return -1, folded, dropped, best, best_v
    k = 0
    for ch in range(n_chunks):  # each chunk's list down to the end of the ones before (never past its own start)
        j0 = ch * n // n_chunks
        for i in range(listed_c[ch]):
            nact[_U(k + i)] = nact[_U(j0 + i)]
        k += listed_c[ch]
    return k, folded, dropped, best, best_v


#: :func:`_compact` serially and on every thread
compact = compiled(_compact, "compact")
compact_threaded = compiled(_compact, "compact_threaded", parallel=True)


@njit(cache=True)
def step_route(b, b_scale, b_max, nb, nb_dirty, act, n_act, nact, scale, first, materialise, lik_at, lik_direct, start,
               start_idx, fwd_indptr, fwd_dst, w_fwd, ev_fwd, cond_fwd, pred_indptr, pred_src, w_pull, ev_pull,
               cond_pull, has_ev, pull_has_ev, ev_tab, has_cond, cond_tab, cond_sorted, prune, jump, bg, lik, log_lik,
               hi, lik_mean, threshold, push_limit, road, road_on, threaded=False):
    """One step of one route. The new (unnormalised) belief is written to ``nb``, its active list to ``nact``.

    Parameters
    ----------
    b, b_scale, b_max
        The belief is ``b · b_scale`` (with the background share: they sum to
        1); ``b_max`` the largest entry of ``b``. ``bg`` is the background's
        share *after* the move (its share times the transition evidence it
        survives, :func:`_background_evidence`). When ``n_act >= 0``, ``b``
        is zero outside ``act[:n_act]``.
    nb, nb_dirty
        (S,) scratch for the new belief; must be all zero for an active-set
        step unless ``nb_dirty`` (then it is zeroed first).
    act, n_act, nact
        (S,) int32 active states of ``b`` (``n_act = -1``: no list, dense) and
        the list written for ``nb``.
    scale
        (S,) scratch of the conditional normalisation of a dense step (size 0 without a conditional group).
    has_ev, pull_has_ev
        Whether the pushes and the pulls multiply by ``ev_tab`` (False where
        ``w_fwd`` / ``w_pull`` already hold prior × evidence, or nothing was measured).
    first, materialise
        First step (pred = start), and whether the background is to be written
        at every state (the exact filter's jump, or a fallback to the full map).
    start_idx
        The start prior's support when it is small (an active first step), else size 0.
    lik, lik_at, lik_direct, log_lik, hi
        The step's likelihood: filter state ``j`` reads ``lik[j]`` with ``lik_direct``, else
        ``lik[lik_at[j]]`` (its graph state's, or its class's for a model held by classes of states);
        linear, or ``exp(lik - hi)`` with ``log_lik``.
    threshold, push_limit
        States below ``threshold`` × the largest are dropped (0: exact, dense);
        an active set larger than ``push_limit`` states runs dense.
    road, road_on
        The along-road motion (:class:`mapfilter._road_kernel.RoadTables`): with ``road_on`` the belief moves
        by it (:func:`~mapfilter._road_kernel.predict_dense`, :func:`~mapfilter._road_kernel.push_active`)
        instead of the chain's CSR arrays (then empty); ``scale`` is then (S,) whatever the groups.
    threaded
        A dense step on every thread: along the roads
        (:data:`~mapfilter._road_kernel.predict_dense_threaded`, the same numbers) or the common pull of a
        chain (:data:`pull_threaded`: the same states and estimate, its sum in chunks); never inside a
        ``prange`` (the batch runs its routes in parallel instead).

    Returns
    -------
    z, kept, reinitialised, best, best_v, n_new, bg_mass, b_dirty, fallback
        ``z`` the normaliser of the whole new belief (kept + dropped +
        background; ``log z`` is the step's log evidence up to the scales),
        ``kept`` the mass of the states kept in ``nb``, ``best``/``best_v`` the
        largest entry of ``nb``, ``n_new`` the length of ``nact`` (-1: dense),
        ``bg_mass`` the background's new mass (unnormalised: share ``bg_mass / z``),
        ``b_dirty`` whether ``b`` is left non-zero (else zeroed: the next
        scratch), ``fallback`` whether the active set collapsed to the
        background and the step ran on the full map.
    """
    s_count = b.shape[0]
    cond_limit = cond_tab.shape[0]
    if has_cond and cond_sorted:
        cond_limit = _last_nonzero(cond_tab)
    active = threshold > 0.0
    sparse = (not first) and (not materialise) and active and 0 <= n_act <= push_limit
    if first:
        sparse = active and start_idx.shape[0] > 0
    if sparse and nb_dirty:
        nb[:] = 0.0
    n_new = 0
    moved = 0.0
    folded = 0.0  # mass of the states folded back into the background
    written = 0.0  # Σ start · lik over the states the background was written to (sparse steps)
    n_above = 0  # dense steps with a jump: states holding more than their floor
    deferred_fold = False
    # dense steps count the states above the threshold of the largest value so far (at least as many as above
    # the final one): when they cannot fit the active set, the step skips listing them (it stays exact)
    n_big = 0
    thr_run = threshold
    best, best_v = 0, 0.0
    kept = 0.0
    if first:
        # ------------------------------------------------------------ first step: the start prior × likelihood
        if sparse:
            for i in range(start_idx.shape[0]):
                j = start_idx[i]
                v = start[j] * _lik(lik, lik_at, j, lik_direct, log_lik, hi)
                if v > 0.0:
                    nb[j] = v
                    nact[n_new] = j
                    n_new += 1
                    kept += v
                    if v > best_v:
                        best, best_v = j, v
        else:
            for j in range(s_count):
                v = start[j] * _lik(lik, lik_at, j, lik_direct, log_lik, hi)
                nb[j] = v
                kept += v
                if v > best_v:
                    best, best_v = j, v
                n_big += v > thr_run * best_v
        a, c = 1.0, 0.0
    elif sparse:
        # ------------------------------------------------------------ active set: push from the states with mass
        # in ascending order (``act`` is sorted) with the pull's roundings: each state sums the same products in
        # the same order as a dense step would, so exact ties stay ties (and break the same way)
        post = 1.0 if has_cond else b_scale
        if road_on:
            n_new, moved = push_active(road, act, n_act, b, b_scale, has_cond, ev_tab, cond_tab, cond_limit, nb, nact)
        for i in range(0 if road_on else n_act):
            s = act[i]
            f = b[s] * b_scale if has_cond else b[s]
            if has_cond:
                z = 0.0
                for t in range(fwd_indptr[s], fwd_indptr[s + 1]):
                    cc = cond_fwd[t]
                    if cc > cond_limit:  # codes ascend within a row: the rest weigh 0
                        break
                    z += w_fwd[t] * cond_tab[cc]
                if not z > 0.0:
                    continue
                f /= z
                for t in range(fwd_indptr[s], fwd_indptr[s + 1]):
                    cc = cond_fwd[t]
                    if cc > cond_limit:
                        break
                    w = w_fwd[t]
                    if has_ev:
                        w *= ev_tab[ev_fwd[t]]
                    v = f * (w * cond_tab[cc])
                    if v > 0.0:
                        j = fwd_dst[t]
                        if nb[j] == 0.0:
                            nact[n_new] = j
                            n_new += 1
                        nb[j] += v
                        moved += v
            elif has_ev:
                for t in range(fwd_indptr[s], fwd_indptr[s + 1]):
                    v = f * (w_fwd[t] * ev_tab[ev_fwd[t]])
                    if v > 0.0:
                        j = fwd_dst[t]
                        if nb[j] == 0.0:
                            nact[n_new] = j
                            n_new += 1
                        nb[j] += v
                        moved += v
            else:
                for t in range(fwd_indptr[s], fwd_indptr[s + 1]):
                    v = f * w_fwd[t]
                    if v > 0.0:
                        j = fwd_dst[t]
                        if nb[j] == 0.0:
                            nact[n_new] = j
                            n_new += 1
                        nb[j] += v
                        moved += v
        moved *= post
        a, c = 1.0, bg
        if jump > 0.0:
            d = moved + bg
            a = (1.0 - jump) / d if d > 0.0 else 0.0
            c = ((1.0 - jump) * bg / d if d > 0.0 else 0.0) + jump
        if jump > 0.0:
            # the background's share at the states reached is theirs now; a state holding no more than
            # FOLD × that share (the floor a jump gives every state) goes back into the background
            fold_c = (FOLD - 1.0) * c
            for i in range(n_new):
                j = nact[i]
                lj = _lik(lik, lik_at, j, lik_direct, log_lik, hi)
                own = a * (nb[j] * post)
                floor_j = c * start[j]
                written += floor_j * lj
                v = (own + floor_j) * lj
                if own <= fold_c * start[j]:
                    folded += v
                    v = 0.0
                nb[j] = v
                kept += v
                if v > best_v:
                    best, best_v = j, v
        else:
            for i in range(n_new):
                j = nact[i]
                v = post * nb[j] * _lik(lik, lik_at, j, lik_direct, log_lik, hi)
                nb[j] = v
                kept += v
                if v > best_v:
                    best, best_v = j, v
    else:
        # ------------------------------------------------------------ dense: every state pulls
        # The pull and push loops below are written out at each use, not called from a helper: with a helper
        # (even ``inline="always"``) the dense odometry step on the 36,594-state lower-Manhattan map took
        # 5.7 ms instead of 2.3 ms (measured), so the repetition is the price of the speed.
        src = b
        f = b_scale
        fused = False
        if road_on:
            # the along-road motion predicts into nb, and updates each run as it goes unless the jump or the
            # background needs the moved mass first (then the two-pass update below runs)
            fused = not (jump > 0.0 or (materialise and bg > 0.0))
            floor = prune * b_max if has_cond else 0.0
            if threaded:
                moved, kept, best, best_v, n_big = predict_dense_threaded(
                    road, b, b_scale, floor, has_cond, ev_tab, cond_tab, cond_limit, scale, nb, fused, jump > 0.0, lik,
                    lik_at, lik_direct, log_lik, hi, thr_run)
            else:
                moved, kept, best, best_v, n_big = predict_dense(
                    road, b, b_scale, floor, has_cond, ev_tab, cond_tab, cond_limit, scale, nb, fused, jump > 0.0, lik,
                    lik_at, lik_direct, log_lik, hi, thr_run)
        elif has_cond:
            floor = prune * b_max
            for s in range(s_count):
                scale[s] = 0.0
                if b[s] > floor:
                    z = 0.0
                    for t in range(fwd_indptr[s], fwd_indptr[s + 1]):
                        cc = cond_fwd[t]
                        if cc > cond_limit:
                            break
                        z += w_fwd[t] * cond_tab[cc]
                    if z > 0.0:
                        scale[s] = b[s] * b_scale / z
            src = scale
            f = 1.0
        a, c = 1.0, bg
        if fused:
            pass  # updated by predict_dense
        elif road_on or jump > 0.0 or (materialise and bg > 0.0):
            # the jump needs the moved mass first: predict, then update in a second pass
            for j in range(0 if road_on else s_count):
                acc = 0.0
                if has_cond:
                    for t in range(pred_indptr[_U(j)], pred_indptr[_U(j + 1)]):
                        cc = cond_pull[_U(t)]
                        if cc > cond_limit:
                            break
                        sc = src[_U(pred_src[_U(t)])]
                        if sc != 0.0:
                            w = w_pull[_U(t)]
                            if pull_has_ev:
                                w *= ev_tab[_U(ev_pull[_U(t)])]
                            acc += sc * (w * cond_tab[cc])
                elif pull_has_ev:
                    for t in range(pred_indptr[_U(j)], pred_indptr[_U(j + 1)]):
                        acc += src[_U(pred_src[_U(t)])] * (w_pull[_U(t)] * ev_tab[_U(ev_pull[_U(t)])])
                else:
                    for t in range(pred_indptr[_U(j)], pred_indptr[_U(j + 1)]):
                        acc += src[_U(pred_src[_U(t)])] * w_pull[_U(t)]
                acc *= f
                nb[j] = acc
                moved += acc
            if jump > 0.0:
                d = moved + bg
                a = (1.0 - jump) / d if d > 0.0 else 0.0
                c = ((1.0 - jump) * bg / d if d > 0.0 else 0.0) + jump
            if materialise or jump > 0.0:
                # the background at every state: the exact filter's jump. On the active set, states holding no
                # more than FOLD × their floor are marked (negated); they fold back into the background below
                # if that leaves few enough states to go on on the active set, else the step stays exact.
                # Falling back (materialise), they all compete.
                fold_c = (FOLD - 1.0) * c if (active and not materialise) else -1.0
                if threaded:
                    kept, best, best_v, n_above = jump_update_threaded(nb, start, lik, lik_at, lik_direct, log_lik, hi, a,
                                                                       c, fold_c)
                else:
                    kept, best, best_v, n_above = jump_update(nb, start, lik, lik_at, lik_direct, log_lik, hi, a, c, fold_c)
                deferred_fold = fold_c > 0.0
                c = 0.0
            else:
                for j in range(s_count):
                    v = a * nb[j] * _lik(lik, lik_at, j, lik_direct, log_lik, hi)
                    nb[_U(j)] = v
                    kept += v
                    if v > best_v:
                        best, best_v = j, v
                    n_big += v > thr_run * best_v
        elif threaded and not has_cond:
            # a large map: the same pull on every thread
            kept, best, best_v, n_big = pull_threaded(pred_indptr, pred_src, w_pull, ev_pull, ev_tab, pull_has_ev,
                                                      src, lik, lik_at, lik_direct, log_lik, hi, f, nb, thr_run)
        elif not (has_cond or pull_has_ev or log_lik):
            # the common case written plainly (a sparse map, turn codes folded into the weights): one pass
            if lik_direct:
                for j in range(s_count):
                    acc = 0.0
                    for t in range(pred_indptr[_U(j)], pred_indptr[_U(j + 1)]):
                        acc += src[_U(pred_src[_U(t)])] * w_pull[_U(t)]
                    v = f * acc * lik[_U(j)]
                    nb[_U(j)] = v
                    kept += v
                    if v > best_v:
                        best, best_v = j, v
                    n_big += v > thr_run * best_v
            else:
                for j in range(s_count):
                    acc = 0.0
                    for t in range(pred_indptr[_U(j)], pred_indptr[_U(j + 1)]):
                        acc += src[_U(pred_src[_U(t)])] * w_pull[_U(t)]
                    v = f * acc * lik[_U(lik_at[_U(j)])]
                    nb[_U(j)] = v
                    kept += v
                    if v > best_v:
                        best, best_v = j, v
                    n_big += v > thr_run * best_v
        else:
            # no jump, no background to write: predict and update in one pass
            for j in range(s_count):
                acc = 0.0
                if has_cond:
                    for t in range(pred_indptr[_U(j)], pred_indptr[_U(j + 1)]):
                        cc = cond_pull[_U(t)]
                        if cc > cond_limit:
                            break
                        sc = src[_U(pred_src[_U(t)])]
                        if sc != 0.0:
                            w = w_pull[_U(t)]
                            if pull_has_ev:
                                w *= ev_tab[_U(ev_pull[_U(t)])]
                            acc += sc * (w * cond_tab[cc])
                elif pull_has_ev:
                    for t in range(pred_indptr[_U(j)], pred_indptr[_U(j + 1)]):
                        acc += src[_U(pred_src[_U(t)])] * (w_pull[_U(t)] * ev_tab[_U(ev_pull[_U(t)])])
                else:
                    for t in range(pred_indptr[_U(j)], pred_indptr[_U(j + 1)]):
                        acc += src[_U(pred_src[_U(t)])] * w_pull[_U(t)]
                v = f * acc * _lik(lik, lik_at, j, lik_direct, log_lik, hi)
                nb[_U(j)] = v
                kept += v
                if v > best_v:
                    best, best_v = j, v
                n_big += v > thr_run * best_v
    # the background, unless written out above, keeps its mass spread like the prior: weighed by the prior-mean
    # likelihood (also at the active states, whose own mass is tracked apart)
    bg_mass = c * max(lik_mean - written, 0.0) + folded
    fallback = False
    b_dirty = not (n_act >= 0)
    if n_act >= 0 and not first:
        for i in range(n_act):  # leave b zeroed: it is the next step's scratch
            b[act[i]] = 0.0
    elif first:
        b_dirty = True
    if not (kept > 0.0 and np.isfinite(kept)):
        # the active set (or the whole map) is excluded: the full map, from the background or the prior
        fallback = kept == 0.0 and bg_mass > 0.0 and np.isfinite(bg_mass)
        kept, best, best_v = 0.0, 0, 0.0
        for j in range(s_count):
            v = start[j] * _lik(lik, lik_at, j, lik_direct, log_lik, hi)
            nb[j] = v
            kept += v
            if v > best_v:
                best, best_v = j, v
        reinit = not fallback
        if not kept > 0.0:
            reinit = True
            fallback = False
            kept = 0.0
            for j in range(s_count):
                nb[j] = start[j]
                kept += start[j]
                if start[j] > best_v:
                    best, best_v = j, start[j]
        if fallback:  # the background, written out: it held the whole mass
            scale_bg = bg_mass / kept
            for j in range(s_count):
                nb[j] *= scale_bg
            kept, best_v = bg_mass, best_v * scale_bg
        bg_mass = 0.0
        sparse = False
        deferred_fold = False
        n_new = -1
        if active:
            n_new = 0
            sparse = True  # list the survivors below, over every state
            for j in range(s_count):
                if nb[j] > 0.0:
                    if n_new <= push_limit:
                        nact[n_new] = j
                    n_new += 1
            if n_new > push_limit:
                n_new = -1
                sparse = False
    else:
        reinit = False
    # ---------------------------------------------------------------- drop what is below the threshold
    dropped = 0.0
    if active:
        # branch-free compaction (zeros from hard evidence are frequent and unpredictable): write every index,
        # advance only past the kept ones
        thr = max(threshold * best_v, np.nextafter(0.0, 1.0))
        k = 0
        if sparse:
            for i in range(n_new):
                j = nact[i]
                v = nb[j]
                keep = v >= thr
                dropped += 0.0 if keep else v
                nb[j] = v if keep else 0.0
                nact[k] = j
                k += keep
            nact[:k].sort()  # ascending, for the next push (the dense passes list in order already)
        elif deferred_fold:
            # the marked states fold back into the background if that puts the next step on the active set
            # (worth it); the largest is then among the rest
            fold = 0 < n_above <= push_limit
            if threaded:
                k, fold_mass, dropped, best, best_v = compact_threaded(nb, nact, thr, fold, push_limit)
            else:
                k, fold_mass, dropped, best, best_v = compact(nb, nact, thr, fold, push_limit)
            folded += fold_mass
        elif n_big <= 2 * push_limit or (threaded and count_at_least_threaded(nb, thr) <= push_limit):
            # (the running count over-counts, the chunks' more: a large map counts exactly before giving up;
            # the listing counts exactly)
            for j in range(s_count):
                v = nb[j]
                keep = v >= thr
                dropped += 0.0 if keep else v
                nb[j] = v if keep else 0.0
                nact[k] = j
                k += keep
            if k > push_limit:
                k = -1
        else:
            k = -1  # too many states hold mass for the active set: nothing dropped, the next step dense too
        n_new = k
    else:
        n_new = -1
    if deferred_fold:
        kept -= folded  # folded in the compaction (in the sparse update, folded mass never entered ``kept``)
        bg_mass += folded
    kept -= dropped
    z = kept + dropped + bg_mass
    return z, kept, reinit, best, best_v, n_new, bg_mass + dropped, b_dirty, fallback


@njit(cache=True)
def normalised_support(nb, nact, n, inv, loc, identity, node):
    """Graph states holding mass in ``nb`` (listed in ``nact[:n]``) and their probabilities ``nb · inv``.

    Lifted filter states are summed into their graph state (``node``: zeroed
    (N,) scratch, left zeroed). Returns (states ascending, probabilities, best, its probability).
    """
    idx = np.empty(n, dtype=np.int64)
    if identity:
        for i in range(n):
            idx[i] = nact[i]
        idx.sort()
        p = np.empty(n)
        for i in range(n):
            p[i] = nb[idx[i]] * inv
        m = n
    else:
        m = 0
        for i in range(n):
            g = loc[nact[i]]
            if node[g] == 0.0:
                idx[m] = g
                m += 1
            node[g] += nb[nact[i]]
        idx = idx[:m]
        idx.sort()
        p = np.empty(m)
        for i in range(m):
            p[i] = node[idx[i]] * inv
            node[idx[i]] = 0.0
    best, best_p = -1, -1.0
    for i in range(m):
        if p[i] > best_p:
            best, best_p = idx[i], p[i]
    return idx, p, best, best_p


@njit(cache=True)
def marginal_dense(nb, inv, loc, n_graph):
    """(N,) probabilities ``nb · inv`` of lifted filter states summed into their graph states, and the best one."""
    out = np.zeros(n_graph)
    for j in range(nb.shape[0]):
        out[loc[j]] += nb[j]
    best, best_p = 0, -1.0
    for i in range(n_graph):
        v = out[i] * inv
        out[i] = v
        if v > best_p:
            best, best_p = i, v
    return out, best


def _marginal_by_location(nb, inv, loc, n_graph):
    """:func:`marginal_dense` for ``loc`` in ascending order (:meth:`~mapfilter.motion.Chain.by_location`), in
    :data:`~mapfilter._road_kernel.STEP_CHUNKS` chunks of graph states, each the sum of one slice of the filter
    states: every graph state sums its filter states in the same order as :func:`marginal_dense`, so the
    threaded build gives its numbers."""
    out = np.empty(n_graph)
    n_chunks = max(1, min(STEP_CHUNKS, n_graph))
    first = np.searchsorted(loc, np.arange(n_chunks + 1) * n_graph // n_chunks)
    best_c = np.zeros(n_chunks, dtype=np.int64)
    best_pc = np.full(n_chunks, -1.0)
    for ch in prange(n_chunks):
        g0, g1 = ch * n_graph // n_chunks, (ch + 1) * n_graph // n_chunks
        for i in range(g0, g1):
            out[_U(i)] = 0.0
        for j in range(first[ch], first[ch + 1]):
            out[_U(loc[_U(j)])] += nb[_U(j)]
        bi, bp = g0, -1.0
        for i in range(g0, g1):
            v = out[_U(i)] * inv
            out[_U(i)] = v
            if v > bp:
                bi, bp = i, v
        best_c[ch], best_pc[ch] = bi, bp
    return out, first_largest(best_c, best_pc, -1.0)[0]


#: :func:`_marginal_by_location` on every thread (a large lifted chain: ``HistogramFilter.step``)
marginal_threaded = compiled(_marginal_by_location, "marginal_threaded", parallel=True)


@njit(cache=True)
def _graph_best(nb, nact, n_new, inv, loc, identity, best, best_v, node):
    """Most probable graph state and its probability of a new belief (lifted states summed into ``node``: zeroed
    (N,) scratch, left zeroed)."""
    if identity:
        return best, best_v * inv
    g_best, g_v = 0, -1.0
    if n_new >= 0:
        for i in range(n_new):
            node[loc[nact[i]]] += nb[nact[i]]
        for i in range(n_new):
            g = loc[nact[i]]
            v = node[g]
            if v > g_v or (v == g_v and g < g_best):
                g_best, g_v = g, v
        for i in range(n_new):
            node[loc[nact[i]]] = 0.0
        return g_best, g_v * inv
    for k in range(nb.shape[0]):
        node[loc[k]] += nb[k]
    for i in range(node.shape[0]):
        if node[i] > g_v:
            g_best, g_v = i, node[i]
        node[i] = 0.0
    return g_best, g_v * inv


@njit(cache=True)
def _state_mass(nb, q, identity, loc_ptr, loc_members):
    """Unnormalised mass of graph state ``q`` in the belief ``nb`` over filter states (lifted states summed through
    ``loc_ptr`` / ``loc_members``: the filter states of each graph state, CSR)."""
    if identity:
        return nb[q]
    acc = 0.0
    for i in range(loc_ptr[q], loc_ptr[q + 1]):
        acc += nb[loc_members[i]]
    return acc


@njit(cache=True, inline="always")
def _whole(p_held, background, prior_q):
    """A state's probability in the whole posterior from ``p_held``, its share of the kept mass: scaled to the
    mass held (``1 - background``), plus its share ``prior_q`` of the background, spread like the prior.

    A proper score reads this, not the share of the kept mass: a state the
    active set dropped (the truth, after a run of misleading evidence) still
    holds its share of the background, as in the exact filter it holds its
    own mass, instead of a probability of 0 (:meth:`mapfilter.belief.Belief.posterior_of`).
    """
    return p_held * (1.0 - background) + background * prior_q


@njit(cache=True)
def _query_posterior(nb, q, kept, background, identity, loc_ptr, loc_members, start_graph):
    """The whole posterior of graph state ``q`` (:func:`_whole`), its kept mass summed over its filter states."""
    return _whole(_state_mass(nb, q, identity, loc_ptr, loc_members) / kept, background, start_graph[q])


@njit(cache=True, parallel=True)
def run_routes(loc, start, start_idx, fwd_indptr, fwd_dst, w_fwd_rows, ev_fwd, cond_fwd, pred_indptr, pred_src,
               w_pull_rows, ev_pull, cond_pull, row_of, has_ev, ev_tabs, has_cond, cond_tabs, cond_sorted, prune,
               jump, lik_t, lik_at, lik_direct, lik_means, codes, n_graph, threshold, push_limit, fallback_share,
               ev_mass, road, road_on, query, loc_ptr, loc_members, start_graph):
    """Whole routes of tabulated observations in parallel (``prange`` over routes), every step in the kernel.

    ``lik_t`` (K, C) likelihood of each outcome (each row's maximum 1), read by
    each filter state as :func:`step_route` reads ``lik`` through ``lik_at`` /
    ``lik_direct`` (C: the graph states, or a model's classes of states), and
    ``lik_means`` (K,) each row averaged over the start prior;
    ``codes`` (R, L) observed outcomes; ``w_fwd_rows`` / ``w_pull_rows`` (U, T)
    prior transition weights (× the evidence, when it is precomputed:
    ``has_ev`` False), ``row_of`` (R, max(L-1, 1)) the row of each route and
    step; ``ev_tabs`` / ``cond_tabs`` (R, max(L-1, 1), C) the transition
    tables; ``ev_mass`` (C,) the prior-spread walker's move mass per evidence
    code (size 0: bounded by 1); ``road``, ``road_on`` as for :func:`step_route`;
    ``query`` (R, L) graph states whose posterior
    probability is wanted at each step (size 0: none; e.g. the true states, for
    the log score), summed over their filter states through ``loc_ptr`` /
    ``loc_members``, in the whole posterior: the background's share counted
    spread like ``start_graph`` (N,), the prior over graph states (see
    :func:`_query_posterior`). Returns estimates (R, L), their probability
    (R, L), reinitialised (R, L), the query states' probability (R, L; size 0
    without a query). The estimate's probability is the whole posterior's too.
    """
    n_routes, n_steps = codes.shape
    s_count = loc.shape[0]
    identity = s_count == n_graph
    est = np.empty((n_routes, n_steps), dtype=np.int64)
    pmax = np.empty((n_routes, n_steps))
    reinit = np.zeros((n_routes, n_steps), dtype=np.bool_)
    asked = query.shape[0] > 0
    pq = np.zeros((n_routes if asked else 0, n_steps if asked else 0))
    for r in prange(n_routes):
        b = np.zeros(s_count)
        nb = np.zeros(s_count)
        act = np.empty(s_count, dtype=np.int32)
        nact = np.empty(s_count, dtype=np.int32)
        scale = np.empty(s_count if (has_cond or road_on) else 0)
        node = np.zeros(0 if identity else n_graph)
        n_act, b_scale, b_max, bg, nb_dirty, materialise = -1, 1.0, 1.0, 0.0, False, threshold <= 0.0
        for m in range(n_steps):
            mm = max(m - 1, 0)
            u = row_of[r, mm]
            code = codes[r, m]
            jump_m = 0.0 if m == 0 else jump
            bg_moved = bg * _background_evidence(ev_tabs[r, mm], ev_mass) if m > 0 else bg
            z, kept, flag, best, best_v, n_new, bg_mass, b_dirty, _ = step_route(
                b, b_scale, b_max, nb, nb_dirty, act, n_act, nact, scale, m == 0, materialise, lik_at, lik_direct, start,
                start_idx, fwd_indptr, fwd_dst, w_fwd_rows[u], ev_fwd, cond_fwd, pred_indptr, pred_src,
                w_pull_rows[u], ev_pull, cond_pull, has_ev, has_ev, ev_tabs[r, mm], has_cond, cond_tabs[r, mm], cond_sorted,
                prune, jump_m, bg_moved, lik_t[code], False, 0.0, lik_means[code], threshold, push_limit, road,
                road_on)
            b, nb = nb, b
            act, nact = nact, act
            n_act, nb_dirty = n_new, b_dirty
            b_scale, b_max = 1.0 / z, best_v
            bg = bg_mass / z
            materialise = threshold <= 0.0 or (jump > 0.0 and bg > fallback_share * best_v / z)
            reinit[r, m] = flag
            est[r, m], p_held = _graph_best(b, act, n_act, 1.0 / kept, loc, identity, best, best_v, node)
            pmax[r, m] = _whole(p_held, bg, start_graph[est[r, m]])  # the whole posterior's, as the query's
            if asked:
                pq[r, m] = _query_posterior(b, query[r, m], kept, bg, identity, loc_ptr, loc_members, start_graph)
    return est, pmax, reinit, pq


@njit(cache=True, parallel=True)
def step_routes(bs, nbs, acts, nacts, n_acts, b_scales, b_maxs, bgs, dirty, mat, first, loc, start, start_idx,
                fwd_indptr, fwd_dst, w_fwd, ev_fwd, cond_fwd, pred_indptr, pred_src, w_pull, ev_pull, cond_pull,
                has_ev, ev_tabs, has_cond, cond_tabs, cond_sorted, prune, jump, ll, start_graph, n_graph, threshold,
                push_limit, fallback_share, ev_mass, road, road_on, query, loc_ptr, loc_members):
    """One step of R routes in place (state (R, S) arrays and (R,) scalars), ``ll`` (R, N) log-likelihoods.

    Returns estimates (R,), their probability (R,), reinitialised (R,) and the
    probability of the graph states ``query`` (R,) (size 0: none asked, as
    :func:`run_routes`); -1 in the estimates of routes whose ``ll`` holds NaN
    or +inf (the caller raises).
    """
    n_routes, s_count = bs.shape
    identity = s_count == n_graph
    est = np.empty(n_routes, dtype=np.int64)
    pmax = np.empty(n_routes)
    reinit = np.zeros(n_routes, dtype=np.bool_)
    asked = query.shape[0] > 0
    pq = np.zeros(n_routes if asked else 0)
    for r in prange(n_routes):
        hi, bad_nan, bad_inf = check_log_likelihood(ll[r])
        if bad_nan >= 0 or bad_inf >= 0:
            est[r] = -1
            pmax[r] = np.nan
            continue
        if not hi > -np.inf:
            hi = np.inf  # every state excluded: every likelihood exp(-inf) = 0
        need_mean = not mat[r] and (bgs[r] > 0.0 or jump > 0.0)
        mean = prior_mean_likelihood(ll[r], hi, start_graph) if need_mean else 0.0
        scale = np.empty(s_count if (has_cond or road_on) else 0)
        b, nb, act, nact = bs[r], nbs[r], acts[r], nacts[r]
        bg_moved = bgs[r] * _background_evidence(ev_tabs[r], ev_mass) if not first else bgs[r]
        z, kept, flag, best, best_v, n_new, bg_mass, b_dirty, _ = step_route(
            b, b_scales[r], b_maxs[r], nb, dirty[r], act, n_acts[r], nact, scale, first, mat[r], loc, identity, start,
            start_idx, fwd_indptr, fwd_dst, w_fwd, ev_fwd, cond_fwd, pred_indptr, pred_src, w_pull, ev_pull,
            cond_pull, has_ev, has_ev, ev_tabs[r], has_cond, cond_tabs[r], cond_sorted, prune, jump, bg_moved, ll[r], True, hi,
            mean, threshold, push_limit, road, road_on)
        # the new belief is in nbs[r]: swap the rows' roles by copying back (the arrays are the caller's)
        n_acts[r], dirty[r] = n_new, b_dirty
        b_scales[r], b_maxs[r] = 1.0 / z, best_v
        bgs[r] = bg_mass / z
        mat[r] = threshold <= 0.0 or (jump > 0.0 and bgs[r] > fallback_share * best_v / z)
        reinit[r] = flag
        node = np.zeros(0 if identity else n_graph)
        est[r], p_held = _graph_best(nb, nact, n_new, 1.0 / kept, loc, identity, best, best_v, node)
        pmax[r] = _whole(p_held, bgs[r], start_graph[est[r]])  # the whole posterior's, as the query's
        if asked:
            pq[r] = _query_posterior(nb, query[r], kept, bgs[r], identity, loc_ptr, loc_members, start_graph)
    return est, pmax, reinit, pq
