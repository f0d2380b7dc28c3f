"""numba kernels of the along-road motion (:mod:`mapfilter.along_road`): building it, and moving a belief by it.

A *run* is a stretch of consecutive states ``lo .. hi-1`` along one road
piece, each the only successor of the one before, all with one heading. Every
source ``s`` of a run moves to ``s + k`` for ``k < min(K, hi - s)`` with the
run's *kernel* (one pair of codes per offset ``k``, the same for every source
of the run; runs with the same codes share one). Every other move is a
*crossing* — through a junction, a junction area's shortcut, a bend — and
only the sources within reach of a run's end have any. Crossings are listed
twice: by source (``fx``: the normaliser and the active set's push) and by
target (``px``: the dense pull), each crossing one int64 (the far end, its
evidence code, its conditional code: one stream to read), in *tiers* of
conditional codes (tier ``t`` from ``tier_lo[t]``: 32, 64, 128 m … of odometry)
and by code within each, so a step reads only the tiers below the odometry's
cut-off, contiguously, and stops there.

:func:`predict_dense` moves the whole belief. It is shaped as it is because a
dense step is bound by what it reads, and the pairs were most of that:

1. one pass over the runs gives every source its weight: its mass over the
   conditional normaliser of its moves. Away from a run's end that is the
   whole kernel's sum, one number per run; near the end, the kernel's prefix
   sum plus the source's crossing codes within the cut-off;
2. one pass over the runs predicts and updates: the kernel as a 1-D
   convolution along the run (:func:`_kernel_run`: contiguous reads, no index
   arrays, four states at a time because runs are tens of states long), each
   state's crossings pulled from their sources, then the likelihood, while the
   run is in cache.

A step thus reads the belief, the likelihood and the crossings within the
cut-off; the moves along a run, most of them, cost no memory at all.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit


class RoadTables(NamedTuple):
    """The arrays of the along-road motion a step reads (see the module docstring).

    ``run_start`` (R+1,) int64: run ``r`` is states ``run_start[r] .. run_start[r+1]-1``; ``run_kernel`` (R,)
    int32 its kernel; ``run_monotone`` (R,) bool: its sources' first crossing codes never grow along it (the
    sources with a crossing within a cut-off are then a suffix of the run). Kernels: ``kern_ptr`` (U+1,) int64,
    ``kern_ev`` / ``kern_cond`` (ΣK,) int32, the codes at offsets ``0 .. K_u - 1``. Crossings: ``tier_lo`` (T,)
    int64, the smallest conditional code of each tier; by source ``fx_ptr`` (T, N+1) int64 into ``fx`` (C,)
    int64 (:func:`pack`: target, evidence code, conditional code), by code within each tier; by target
    ``px_ptr`` / ``px`` (the source instead of the target). ``inv_count`` (N,): the prior weight of each move of
    a source (1 / its number of moves). ``max_kernel``, ``max_run``: the longest kernel and run.
    """

    run_start: np.ndarray
    run_kernel: np.ndarray
    run_monotone: np.ndarray
    kern_ptr: np.ndarray
    kern_ev: np.ndarray
    kern_cond: np.ndarray
    tier_lo: np.ndarray
    fx_ptr: np.ndarray
    fx: np.ndarray
    px_ptr: np.ndarray
    px: np.ndarray
    inv_count: np.ndarray
    max_kernel: int
    max_run: int


#: a crossing packed in one int64: the far end's state above bit 32, the evidence code in bits 16-31, the
#: conditional code in bits 0-15 (codes must be below :data:`CODE_LIMIT`)
CODE_LIMIT = 1 << 16
_LOW = np.int64(0xFFFF)
#: the first tier holds conditional codes below this (32 m of odometry), each next one twice as far
FIRST_TIER = 2048
_NONE = np.iinfo(np.int64).max


def empty_tables() -> RoadTables:
    """Tables of no along-road motion (what the kernels get for a pairwise chain)."""
    i64, i32, ptr = np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int32), np.zeros((1, 1), dtype=np.int64)
    return RoadTables(run_start=i64, run_kernel=i32, run_monotone=np.zeros(0, dtype=np.bool_), kern_ptr=i64,
                      kern_ev=i32, kern_cond=i32, tier_lo=i64, fx_ptr=ptr, fx=np.zeros(0, dtype=np.int64),
                      px_ptr=ptr, px=np.zeros(0, dtype=np.int64), inv_count=np.zeros(0), max_kernel=0, max_run=0)


@njit(cache=True, inline="always")
def _cond(x):
    return x & _LOW


@njit(cache=True, inline="always")
def _ev(x):
    return (x >> 16) & _LOW


@njit(cache=True, inline="always")
def _far(x):
    return x >> 32


# ============================================================================ building
@njit(cache=True)
def classify_runs(run_start, r0, r1, ptr, dst, length):
    """Kernels and crossing moves of runs ``r0 .. r1-1``, from the reachable moves of their sources.

    ``ptr``, ``dst``, ``length``: the moves of sources ``run_start[r0] ..
    run_start[r1] - 1`` (CSR, as :func:`mapfilter.odometry._reachable` lists
    them). A run's kernel is the longest prefix of offsets at which *every*
    source of the run moves ``k`` states on with exactly the length (float32)
    of the run's first source; every other move is a crossing.

    Returns (kernel size per run, kernel lengths (ΣK,), crossing counts per
    source, crossing targets, crossing lengths).
    """
    lo0 = run_start[r0]
    n_runs = r1 - r0
    ksize = np.zeros(n_runs, dtype=np.int64)
    longest = 0
    for r in range(r0, r1):
        longest = max(longest, run_start[r + 1] - run_start[r])
    cand = np.empty(longest, dtype=np.float32)
    stamp = np.zeros(longest, dtype=np.int64)
    kern = np.empty(run_start[r1] - lo0, dtype=np.float32)
    n_kern = 0
    n_src = run_start[r1] - lo0
    cross_count = np.zeros(n_src, dtype=np.int64)
    cross_dst = np.empty(ptr[n_src], dtype=np.int32)
    cross_len = np.empty(ptr[n_src], dtype=np.float32)
    n_cross = 0
    tick = 0
    for r in range(r0, r1):
        lo, hi = run_start[r], run_start[r + 1]
        n = hi - lo
        # the first source's moves along its own run: the candidate kernel
        tick += 1
        i0 = lo - lo0
        for t in range(ptr[i0], ptr[i0 + 1]):
            d = dst[t]
            if lo <= d < hi:
                cand[d - lo] = length[t]
                stamp[d - lo] = tick
        k_run = 0
        while k_run < n and stamp[k_run] == tick:
            k_run += 1
        # every source must move k on with that length, for k below the kernel size (and the run's end)
        for s in range(lo, hi):
            tick += 1
            i = s - lo0
            m = min(k_run, hi - s)
            for t in range(ptr[i], ptr[i + 1]):
                k = dst[t] - s
                if 0 <= k < m and length[t] == cand[k]:
                    stamp[k] = tick
            for k in range(m):
                if stamp[k] != tick:
                    k_run = k
                    break
        ksize[r - r0] = k_run
        for k in range(k_run):
            kern[n_kern + k] = cand[k]
        n_kern += k_run
        for s in range(lo, hi):
            i = s - lo0
            m = min(k_run, hi - s)
            for t in range(ptr[i], ptr[i + 1]):
                k = dst[t] - s
                if not (0 <= k < m):
                    cross_dst[n_cross] = dst[t]
                    cross_len[n_cross] = length[t]
                    n_cross += 1
                    cross_count[i] += 1
    return ksize, kern[:n_kern].copy(), cross_count, cross_dst[:n_cross].copy(), cross_len[:n_cross].copy()


@njit(cache=True)
def kernel_moves(run_start, kern_ptr, r0, r1):
    """The kernel moves of runs ``r0 .. r1-1``: (source, target, run, offset) of each, source by source."""
    total = 0
    for r in range(r0, r1):
        k_run = kern_ptr[r + 1] - kern_ptr[r]
        for s in range(run_start[r], run_start[r + 1]):
            total += min(k_run, run_start[r + 1] - s)
    src = np.empty(total, dtype=np.int64)
    dst = np.empty(total, dtype=np.int64)
    run = np.empty(total, dtype=np.int64)
    off = np.empty(total, dtype=np.int64)
    n = 0
    for r in range(r0, r1):
        k_run = kern_ptr[r + 1] - kern_ptr[r]
        hi = run_start[r + 1]
        for s in range(run_start[r], hi):
            for k in range(min(k_run, hi - s)):
                src[n], dst[n], run[n], off[n] = s, s + k, r, k
                n += 1
    return src, dst, run, off


@njit(cache=True)
def first_mismatch(run, off, ev, cond, kern_ptr, rep_ev, rep_cond, ksize):
    """Cut each run's kernel size ``ksize`` (in place) to the first offset whose codes differ from the run's first
    source's (``rep_*``, filled here from the moves at the run's first source, which come first)."""
    for i in range(run.shape[0]):
        r, k = run[i], off[i]
        if k >= ksize[r]:
            continue
        p = kern_ptr[r] + k
        if rep_ev[p] < 0:
            rep_ev[p], rep_cond[p] = ev[i], cond[i]
        elif rep_ev[p] != ev[i] or rep_cond[p] != cond[i]:
            ksize[r] = k


def tier_bounds(max_code: int) -> np.ndarray:
    """(T,) the smallest conditional code of each tier: 0, :data:`FIRST_TIER`, twice that, … up to ``max_code``."""
    bounds = [0]
    while bounds[-1] * 2 <= max_code and (bounds[-1] or FIRST_TIER) <= max_code:
        bounds.append(FIRST_TIER if bounds[-1] == 0 else 2 * bounds[-1])
    return np.asarray(bounds, dtype=np.int64)


@njit(cache=True)
def tiered(owner, other, ev, cond, n_owners, tier_lo):
    """The crossings (each with its owner: its source, or its target) as (T, n_owners + 1) pointers and packed
    int64 entries, tier by tier, owner by owner, by conditional code (then far end) within each."""
    n = owner.shape[0]
    n_tiers = tier_lo.shape[0]
    tier = np.zeros(n, dtype=np.int64)
    for i in range(n):
        t = 0
        while t + 1 < n_tiers and cond[i] >= tier_lo[t + 1]:
            t += 1
        tier[i] = t
    count = np.zeros((n_tiers, n_owners), dtype=np.int64)
    for i in range(n):
        count[tier[i], owner[i]] += 1
    ptr = np.empty((n_tiers, n_owners + 1), dtype=np.int64)
    at = 0
    for t in range(n_tiers):
        for o in range(n_owners):
            ptr[t, o] = at
            at += count[t, o]
        ptr[t, n_owners] = at
    fill = ptr[:, :n_owners].copy()
    packed = np.empty(n, dtype=np.int64)
    for i in range(n):
        t, o = tier[i], owner[i]
        packed[fill[t, o]] = (np.int64(other[i]) << 32) | (np.int64(ev[i]) << 16) | np.int64(cond[i])
        fill[t, o] += 1
    for t in range(n_tiers):  # by code within each owner's list (the code is the low bits: sort by it)
        for o in range(n_owners):
            a, b = ptr[t, o], ptr[t, o + 1]
            if b - a > 1:
                seg = packed[a:b]
                key = (seg & _LOW) * (np.int64(1) << 32) + (seg >> 32)
                packed[a:b] = seg[np.argsort(key)]
    return ptr, packed


@njit(cache=True)
def _first_code(ptr, packed, s):
    """The smallest conditional code of owner ``s``'s crossings (none: the largest int64)."""
    for t in range(ptr.shape[0]):
        if ptr[t, s + 1] > ptr[t, s]:
            return _cond(packed[ptr[t, s]])
    return _NONE


@njit(cache=True)
def monotone_runs(run_start, fx_ptr, fx):
    """(R,) whether each run's sources' first (smallest) crossing codes never grow from one source to the next."""
    out = np.ones(run_start.shape[0] - 1, dtype=np.bool_)
    for r in range(run_start.shape[0] - 1):
        prev = _NONE
        for s in range(run_start[r], run_start[r + 1]):
            first = _first_code(fx_ptr, fx, s)
            if first > prev:
                out[r] = False
                break
            prev = first
    return out


@njit(cache=True)
def move_mass_per_code(road, weight, n_codes):
    """(n_codes,) ``Σ weight[src] · inv_count[src]`` over every move of each evidence code (the background's moves)."""
    out = np.zeros(n_codes)
    run_start, kern_ptr = road.run_start, road.kern_ptr
    for r in range(run_start.shape[0] - 1):
        hi = run_start[r + 1]
        u = road.run_kernel[r]
        kp, k_run = kern_ptr[u], kern_ptr[u + 1] - kern_ptr[u]
        for s in range(run_start[r], hi):
            w = weight[s] * road.inv_count[s]
            if w == 0.0:
                continue
            for k in range(min(k_run, hi - s)):
                out[road.kern_ev[kp + k]] += w
            for t in range(road.fx_ptr.shape[0]):
                for c in range(road.fx_ptr[t, s], road.fx_ptr[t, s + 1]):
                    out[_ev(road.fx[c])] += w
    return out


# ============================================================================ moving a belief
@njit(cache=True)
def _kernel_size(kern_cond, kp, k_run, cond_limit):
    """Offsets of a kernel below the conditional cut-off (its codes ascend with the offset)."""
    k = 0
    while k < k_run and kern_cond[kp + k] <= cond_limit:
        k += 1
    return k


@njit(cache=True)
def _kernel_tables(road, ev_tab, cond_tab, cond_limit):
    """Per kernel and step: the offsets below the cut-off, the weights ``ev · cond`` and the prefix sums of
    ``cond`` (``zp[kern_ptr[u] + u + k]``: the normaliser of a source with ``k`` offsets left in its run)."""
    kern_ptr, kern_ev, kern_cond = road.kern_ptr, road.kern_ev, road.kern_cond
    n_kern = kern_ptr.shape[0] - 1
    kc = np.empty(n_kern, dtype=np.int64)
    kw = np.empty(kern_ptr[n_kern])
    zp = np.empty(kern_ptr[n_kern] + n_kern)
    for u in range(n_kern):
        base = kern_ptr[u]
        k_u = _kernel_size(kern_cond, base, kern_ptr[u + 1] - base, cond_limit)
        kc[u] = k_u
        zb = base + u
        zp[zb] = 0.0
        for k in range(k_u):
            c = cond_tab[kern_cond[base + k]]
            zp[zb + k + 1] = zp[zb + k] + c
            kw[base + k] = ev_tab[kern_ev[base + k]] * c
    return kc, kw, zp


@njit(cache=True)
def _kernel_run(g, nb, lo, hi, kw, base, kc):
    """The kernel as a convolution along one run: ``nb[j] += Σ_k g[j - k] · kw[base + k]`` for ``j`` in
    ``lo .. hi-1`` (``j - k`` within the run). Four states at a time, each summing its offsets in registers: a
    run is tens of states long, so one sweep over the run per offset would spend more on loop overhead than on
    the sums."""
    j = lo
    while j < hi:
        if j + 3 < hi and j - lo >= kc - 1:
            a0, a1, a2, a3 = nb[j], nb[j + 1], nb[j + 2], nb[j + 3]
            for k in range(kc - 1, -1, -1):
                w = kw[base + k]
                a0 += g[j - k] * w
                a1 += g[j + 1 - k] * w
                a2 += g[j + 2 - k] * w
                a3 += g[j + 3 - k] * w
            nb[j], nb[j + 1], nb[j + 2], nb[j + 3] = a0, a1, a2, a3
            j += 4
        else:
            acc = nb[j]
            for k in range(min(kc, j - lo + 1) - 1, -1, -1):
                acc += g[j - k] * kw[base + k]
            nb[j] = acc
            j += 1


@njit(cache=True)
def _near_end(fx_ptr, fx, lo, hi, kc, monotone, cond_limit):
    """The first source of run ``lo .. hi-1`` from which on a source's normaliser is not the whole kernel's (its
    kernel is cut by the run's end, or a crossing is within the cut-off)."""
    if not monotone:
        return lo
    e = hi
    while e > lo:
        s = e - 1
        if hi - s >= kc and _first_code(fx_ptr, fx, s) > cond_limit:
            break
        e -= 1
    return e


@njit(cache=True)
def _crossing_z(fx_ptr, fx, tier_lo, s, cond_tab, cond_limit, z):
    """``z`` plus the conditional weights of source ``s``'s crossings within the cut-off (tier by tier, by code)."""
    for t in range(tier_lo.shape[0]):
        if tier_lo[t] > cond_limit:
            break
        for c in range(fx_ptr[t, s], fx_ptr[t, s + 1]):
            cc = _cond(fx[c])
            if cc > cond_limit:
                break
            z += cond_tab[cc]
    return z


@njit(cache=True)
def predict_dense(road, b, b_scale, floor, has_cond, ev_tab, cond_tab, cond_limit, g, nb, fuse, need_moved, lik,
                  log_lik, hi_ll, threshold):
    """``nb`` ← the belief ``b · b_scale`` moved one step, at every state (× the likelihood with ``fuse``).

    Each source moves ``g = b · (b_scale / z)`` with a conditional model
    (``z``: its moves' conditional weights; a source at or below ``floor`` does
    not move), else ``b · inv_count`` (then scaled by ``b_scale``). Codes above
    ``cond_limit`` weigh 0 and end a kernel or a list of crossings. ``g``: (N,)
    scratch.

    With ``fuse`` each run's states are updated as soon as they are predicted
    (``v = pred · lik``, the likelihood linear or ``exp(lik - hi_ll)``) and the
    update's sums come back: (moved, kept, best, best_v, n_big) — ``n_big`` the
    states above ``threshold`` × the largest value so far. Without it ``nb``
    holds the prediction and only ``moved`` (with ``need_moved``) is summed.
    """
    # (the arrays are taken out of the tuple here: a helper given the whole tuple would copy it at every call)
    run_start, run_kernel, run_monotone, kern_ptr = road.run_start, road.run_kernel, road.run_monotone, road.kern_ptr
    tier_lo, fx_ptr, fx, px_ptr, px = road.tier_lo, road.fx_ptr, road.fx, road.px_ptr, road.px
    inv_count = road.inv_count
    n_tiers = tier_lo.shape[0]
    n_runs = run_start.shape[0] - 1
    kc_u, kw, zp = _kernel_tables(road, ev_tab, cond_tab, cond_limit)
    # ---------------------------------------------------------------- 1. every source's weight
    for r in range(n_runs):
        lo, hi = run_start[r], run_start[r + 1]
        if not has_cond:
            for s in range(lo, hi):
                g[s] = b[s] * inv_count[s]
            continue
        u = run_kernel[r]
        kc, zb = kc_u[u], kern_ptr[u] + u
        e = _near_end(fx_ptr, fx, lo, hi, kc, run_monotone[r], cond_limit)
        inv = b_scale / zp[zb + kc] if zp[zb + kc] > 0.0 else 0.0
        for s in range(lo, e):
            v = b[s]
            g[s] = v * inv if v > floor else 0.0
        for s in range(e, hi):
            v = b[s]
            if not v > floor:
                g[s] = 0.0
                continue
            z = _crossing_z(fx_ptr, fx, tier_lo, s, cond_tab, cond_limit, zp[zb + min(kc, hi - s)])
            g[s] = v * (b_scale / z) if z > 0.0 else 0.0
    # ---------------------------------------------------------------- 2. predict and update, run by run
    post = 1.0 if has_cond else b_scale
    moved, kept, best, best_v, n_big = 0.0, 0.0, 0, 0.0, 0
    for r in range(n_runs):
        lo, hi = run_start[r], run_start[r + 1]
        for j in range(lo, hi):
            nb[j] = 0.0
        u = run_kernel[r]
        _kernel_run(g, nb, lo, hi, kw, kern_ptr[u], kc_u[u])
        for j in range(lo, hi):
            acc = nb[j]
            for t in range(n_tiers):  # the crossings into j, tier by tier, by code
                if tier_lo[t] > cond_limit:
                    break
                for c in range(px_ptr[t, j], px_ptr[t, j + 1]):
                    x = px[c]
                    cc = _cond(x)
                    if cc > cond_limit:
                        break
                    gs = g[_far(x)]
                    if gs != 0.0:
                        acc += gs * (ev_tab[_ev(x)] * cond_tab[cc])
            if fuse:
                lj = np.exp(lik[j] - hi_ll) if log_lik else lik[j]
                v = acc * post * lj
                nb[j] = v
                kept += v
                if v > best_v:
                    best, best_v = j, v
                n_big += v > threshold * best_v
            else:
                v = acc * post
                nb[j] = v
                moved += v
    return moved, kept, best, best_v, n_big


@njit(cache=True)
def push_active(road, act, n_act, b, b_scale, has_cond, ev_tab, cond_tab, cond_limit, nb, nact):
    """Push the mass of the active states ``act[:n_act]`` (ascending) along their moves into ``nb`` (zero where
    not listed), listing each state reached once in ``nact``. Returns (states listed, mass moved); the mass is
    ``b · b_scale`` moved with a conditional model, else ``b`` moved (the caller scales by ``b_scale``).

    The weights are :func:`predict_dense`'s (its normalisers summed in the same order).
    """
    run_start, kern_ptr, kern_ev, kern_cond = road.run_start, road.kern_ptr, road.kern_ev, road.kern_cond
    tier_lo, fx_ptr, fx = road.tier_lo, road.fx_ptr, road.fx
    n_new = 0
    moved = 0.0
    r = 0
    kp, kc, hi = 0, 0, 0
    r_now = -1
    for i in range(n_act):
        s = act[i]
        while run_start[r + 1] <= s:
            r += 1
        if r != r_now:
            r_now = r
            u = road.run_kernel[r]
            kp, hi = kern_ptr[u], run_start[r + 1]
            kc = _kernel_size(kern_cond, kp, kern_ptr[u + 1] - kp, cond_limit)
        m = min(kc, hi - s)
        if has_cond:
            z = 0.0
            for k in range(m):
                z += cond_tab[kern_cond[kp + k]]
            z = _crossing_z(fx_ptr, fx, tier_lo, s, cond_tab, cond_limit, z)
            if not z > 0.0:
                continue
            f = b[s] * (b_scale / z)
        else:
            f = b[s] * road.inv_count[s]
        for k in range(m):
            v = f * (ev_tab[kern_ev[kp + k]] * cond_tab[kern_cond[kp + k]])
            if v > 0.0:
                j = s + k
                if nb[j] == 0.0:
                    nact[n_new] = j
                    n_new += 1
                nb[j] += v
                moved += v
        for t in range(tier_lo.shape[0]):
            if tier_lo[t] > cond_limit:
                break
            for c in range(fx_ptr[t, s], fx_ptr[t, s + 1]):
                x = fx[c]
                cc = _cond(x)
                if cc > cond_limit:
                    break
                v = f * (ev_tab[_ev(x)] * cond_tab[cc])
                if v > 0.0:
                    j = _far(x)
                    if nb[j] == 0.0:
                        nact[n_new] = j
                        n_new += 1
                    nb[j] += v
                    moved += v
    return n_new, moved
