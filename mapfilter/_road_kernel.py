"""numba kernels of the along-road motion (:mod:`mapfilter.along_road`): building it, and moving a belief by it.

A *run* is a stretch of consecutive states ``lo .. hi-1`` along one road
piece, each the only successor of the one before, all with one heading. Every
source ``s`` of a run moves to ``s + k`` for ``k < min(K, hi - s)`` with the
run's *kernel* (one pair of codes per offset ``k``, the same for every source
of the run; runs with the same codes share one). Every other move is a
*crossing*: through a junction, a junction area's shortcut, a bend. The
crossings from one run into another (with one evidence code: one turn) form a
*block*: one *row* per source of the source run (consecutive sources), each
row a range of consecutive states of the target run with one conditional code
per state, ascending (the move gets longer along the target run), so a step
stops at the odometry's cut-off.

:func:`predict_dense` moves the whole belief. It is shaped as it is because
memory, not arithmetic, bounds a dense step, and because the crossings, not
the kernels, hold the work that cannot be vectorised:

1. one pass over the runs gives the sources near each run's end their weight
   (their mass over the conditional normaliser of their moves: the kernel's
   prefix sum and their rows' codes, read block by block, in sequence); the
   others' normaliser is the whole kernel's, one number per run;
2. one pass over the runs pulls: a run's states receive the blocks from runs
   numbered below (in order of their sources), the kernel as ``K`` axpy sweeps
   over the run (``nb[j] += g[j - k] · w[k]``: contiguous, no index arrays,
   vectorised), then the other blocks; each run is then updated at once (× the
   likelihood) while it is in cache. Every state so sums its sources in
   ascending order, as :func:`push_active` does, so the dense step and the
   active set's push round alike (exact ties stay ties).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit


class RoadTables(NamedTuple):
    """The arrays of the along-road motion a step reads (see the module docstring).

    ``run_start`` (R+1,) int64: run ``r`` is states ``run_start[r] .. run_start[r+1]-1``; ``run_kernel`` (R,)
    int32 its kernel. Kernels: ``kern_ptr`` (U+1,) int64, ``kern_ev`` / ``kern_cond`` (ΣK,) int32, the codes at
    offsets ``0 .. K_u - 1``. Blocks (``B``), stored by source run (``fwd_ptr`` (R+1,) int64: the blocks from
    run ``r``): ``blk_src0`` (first source), ``blk_run`` (its run), ``blk_rows``, ``blk_ev``, ``blk_first`` (the smallest first code of
    its rows) int32, ``blk_row`` int64 (its first row), ``blk_monotone`` bool (its rows' first codes never grow:
    the rows within a cut-off are a suffix). Rows: ``row_t0`` (first target), ``row_n``, ``row_first`` (its
    first code, :data:`NO_CODE` when empty) int32, ``row_code`` int64 (its first entry in ``codes``, (C,) int32
    conditional codes). ``pull_ptr`` (R+1,) int64 / ``pull_blk`` (B,) int32: the blocks into each run, by first
    source. ``inv_count`` (N,): the prior weight of each move of a source (1 / its number of moves).
    ``max_kernel``, ``max_run``: the longest kernel and run.
    """

    run_start: np.ndarray
    run_kernel: np.ndarray
    kern_ptr: np.ndarray
    kern_ev: np.ndarray
    kern_cond: np.ndarray
    fwd_ptr: np.ndarray
    blk_src0: np.ndarray
    blk_run: np.ndarray
    blk_rows: np.ndarray
    blk_ev: np.ndarray
    blk_first: np.ndarray
    blk_row: np.ndarray
    blk_monotone: np.ndarray
    row_t0: np.ndarray
    row_n: np.ndarray
    row_first: np.ndarray
    row_code: np.ndarray
    codes: np.ndarray
    pull_ptr: np.ndarray
    pull_blk: np.ndarray
    inv_count: np.ndarray
    max_kernel: int
    max_run: int


#: ``row_first`` of an empty row
NO_CODE = np.iinfo(np.int32).max


def empty_tables() -> RoadTables:
    """Tables of no along-road motion (what the kernels get for a pairwise chain)."""
    i64, i32, i64e = np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.int64)
    return RoadTables(run_start=i64, run_kernel=i32, kern_ptr=i64, kern_ev=i32, kern_cond=i32, fwd_ptr=i64,
                      blk_src0=i32, blk_run=i32, blk_rows=i32, blk_ev=i32, blk_first=i32, blk_row=i64e,
                      blk_monotone=np.zeros(0, dtype=np.bool_), row_t0=i32, row_n=i32, row_first=i32, row_code=i64e,
                      codes=i32, pull_ptr=i64, pull_blk=i32, inv_count=np.zeros(0), max_kernel=0, max_run=0)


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


@njit(cache=True)
def _segment_order(dst, ev, cond, run_of, a, b):
    """Order of one source's crossing moves by target, and the segment breaks (a new target run, a gap, a new
    evidence code, a conditional code that does not ascend)."""
    order = np.argsort(dst[a:b], kind="mergesort") + a
    starts = np.empty(b - a + 1, dtype=np.int64)
    n_seg = 0
    for q in range(order.shape[0]):
        t = order[q]
        if q == 0:
            starts[n_seg] = q
            n_seg += 1
            continue
        u = order[q - 1]
        if (dst[t] != dst[u] + 1 or run_of[dst[t]] != run_of[dst[u]] or ev[t] != ev[u] or cond[t] < cond[u]):
            starts[n_seg] = q
            n_seg += 1
    starts[n_seg] = order.shape[0]
    return order, starts[:n_seg + 1]


@njit(cache=True)
def build_segments(cross_ptr, dst, ev, cond, run_of):
    """Crossing moves (CSR by source, with their codes) as segments, each source's sorted by first conditional code.

    Returns (fwd_ptr, seg_src, seg_t0, seg_n, seg_ev, seg_code, codes): the segments in this forward order,
    ``codes`` the conditional code of each move in segment order.
    """
    n = cross_ptr.shape[0] - 1
    fwd_ptr = np.zeros(n + 1, dtype=np.int64)
    for s in range(n):
        a, b = cross_ptr[s], cross_ptr[s + 1]
        n_seg = 0
        if b > a:
            _, starts = _segment_order(dst, ev, cond, run_of, a, b)
            n_seg = starts.shape[0] - 1
        fwd_ptr[s + 1] = fwd_ptr[s] + n_seg
    g = fwd_ptr[n]
    seg_src = np.empty(g, dtype=np.int32)
    seg_t0 = np.empty(g, dtype=np.int32)
    seg_n = np.empty(g, dtype=np.int32)
    seg_ev = np.empty(g, dtype=np.int32)
    seg_code = np.empty(g, dtype=np.int64)
    codes = np.empty(cross_ptr[n], dtype=np.int32)
    for s in range(n):
        a, b = cross_ptr[s], cross_ptr[s + 1]
        if b == a:
            continue
        order, starts = _segment_order(dst, ev, cond, run_of, a, b)
        n_seg = starts.shape[0] - 1
        first = np.empty(n_seg, dtype=np.int64)
        for q in range(n_seg):
            first[q] = cond[order[starts[q]]]
        by_first = np.argsort(first, kind="mergesort")
        w = a  # each source's codes stay within its own share of the moves
        for q in range(n_seg):
            h = by_first[q]
            out = fwd_ptr[s] + q
            lo, hi = starts[h], starts[h + 1]
            seg_src[out] = s
            seg_t0[out] = dst[order[lo]]
            seg_n[out] = hi - lo
            seg_ev[out] = ev[order[lo]]
            seg_code[out] = w
            for x in range(lo, hi):
                codes[w] = cond[order[x]]
                w += 1
    return fwd_ptr, seg_src, seg_t0, seg_n, seg_ev, seg_code, codes



@njit(cache=True)
def build_blocks(fwd_ptr, seg_src, seg_t0, seg_n, seg_ev, seg_code, codes, run_of, n_runs):
    """The segments (each source's crossings into one run with one evidence code) grouped into blocks: one per
    source run, target run, evidence code and rank (a source's second range into the same run and code goes to a
    second block), one row per source from the block's first to its last.

    Returns (fwd_ptr by source run, blk_src0, blk_rows, blk_ev, blk_first, blk_row, blk_monotone, blk_into (its
    target run), row_t0, row_n, row_first, row_code, codes in row order).
    """
    g = seg_src.shape[0]
    rank = np.zeros(g, dtype=np.int64)
    for s in range(fwd_ptr.shape[0] - 1):
        for a in range(fwd_ptr[s], fwd_ptr[s + 1]):
            for b in range(fwd_ptr[s], a):
                if run_of[seg_t0[b]] == run_of[seg_t0[a]] and seg_ev[b] == seg_ev[a]:
                    rank[a] += 1
    # order: source run, target run, evidence code, rank, source
    key = np.empty((g, 5), dtype=np.int64)
    for q in range(g):
        key[q, 0], key[q, 1], key[q, 2] = run_of[seg_src[q]], run_of[seg_t0[q]], seg_ev[q]
        key[q, 3], key[q, 4] = rank[q], seg_src[q]
    order = np.arange(g)
    for col in range(4, -1, -1):  # a stable sort per key column, least significant first
        order = order[np.argsort(key[order, col], kind="mergesort")]
    # blocks: runs of equal (source run, target run, code, rank)
    n_blk = 0
    for i in range(g):
        q = order[i]
        if i == 0 or key[q, 0] != key[order[i - 1], 0] or key[q, 1] != key[order[i - 1], 1] or \
                key[q, 2] != key[order[i - 1], 2] or key[q, 3] != key[order[i - 1], 3]:
            n_blk += 1
    blk_start = np.empty(n_blk + 1, dtype=np.int64)
    b = 0
    for i in range(g):
        q = order[i]
        if i == 0 or key[q, 0] != key[order[i - 1], 0] or key[q, 1] != key[order[i - 1], 1] or \
                key[q, 2] != key[order[i - 1], 2] or key[q, 3] != key[order[i - 1], 3]:
            blk_start[b] = i
            b += 1
    blk_start[n_blk] = g
    blk_src0 = np.empty(n_blk, dtype=np.int32)
    blk_rows = np.empty(n_blk, dtype=np.int32)
    blk_ev = np.empty(n_blk, dtype=np.int32)
    blk_first = np.empty(n_blk, dtype=np.int32)
    blk_row = np.empty(n_blk, dtype=np.int64)
    blk_monotone = np.ones(n_blk, dtype=np.bool_)
    blk_into = np.empty(n_blk, dtype=np.int32)
    n_rows = 0
    for b in range(n_blk):
        first_src, last_src = seg_src[order[blk_start[b]]], seg_src[order[blk_start[b + 1] - 1]]
        n_rows += last_src - first_src + 1
    row_t0 = np.zeros(n_rows, dtype=np.int32)
    row_n = np.zeros(n_rows, dtype=np.int32)
    row_first = np.full(n_rows, NO_CODE, dtype=np.int32)
    row_code = np.zeros(n_rows, dtype=np.int64)
    out_codes = np.empty(codes.shape[0], dtype=np.int32)
    r_at, c_at = 0, 0
    blk_fwd = np.zeros(n_runs + 1, dtype=np.int64)
    for b in range(n_blk):
        q0 = order[blk_start[b]]
        s0 = seg_src[q0]
        n_r = seg_src[order[blk_start[b + 1] - 1]] - s0 + 1
        blk_src0[b], blk_rows[b], blk_ev[b], blk_row[b] = s0, n_r, seg_ev[q0], r_at
        blk_into[b] = run_of[seg_t0[q0]]
        blk_fwd[run_of[s0] + 1] += 1
        lowest = NO_CODE
        for i in range(blk_start[b], blk_start[b + 1]):
            q = order[i]
            row = r_at + seg_src[q] - s0
            row_t0[row], row_n[row], row_first[row] = seg_t0[q], seg_n[q], codes[seg_code[q]]
            lowest = min(lowest, codes[seg_code[q]])
        blk_first[b] = lowest
        prev = NO_CODE
        for row in range(r_at, r_at + n_r):  # codes in row order; empty rows keep NO_CODE
            row_code[row] = c_at
            if row_n[row] == 0:
                blk_monotone[b] = False
                continue
            if row_first[row] > prev:
                blk_monotone[b] = False
            prev = row_first[row]
        for i in range(blk_start[b], blk_start[b + 1]):
            q = order[i]
            row = r_at + seg_src[q] - s0
            row_code[row] = c_at
            for x in range(seg_n[q]):
                out_codes[c_at] = codes[seg_code[q] + x]
                c_at += 1
        r_at += n_r
    for r in range(n_runs):
        blk_fwd[r + 1] += blk_fwd[r]
    return (blk_fwd, blk_src0, blk_rows, blk_ev, blk_first, blk_row, blk_monotone, blk_into, row_t0, row_n,
            row_first, row_code, out_codes)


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
        for b in range(road.fwd_ptr[r], road.fwd_ptr[r + 1]):
            s0 = road.blk_src0[b]
            for i in range(road.blk_rows[b]):
                out[road.blk_ev[b]] += weight[s0 + i] * road.inv_count[s0 + i] * road.row_n[road.blk_row[b] + i]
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
def _first_live_row(road, b, cond_limit):
    """The first row of block ``b`` whose first code is within the cut-off (its rows from there on are, when the
    block is monotone), or the block's row count when none is."""
    n_r = road.blk_rows[b]
    if road.blk_first[b] > cond_limit:
        return n_r
    if not road.blk_monotone[b]:
        return 0
    row0 = road.blk_row[b]
    i = n_r
    while i > 0 and road.row_first[row0 + i - 1] <= cond_limit:
        i -= 1
    return i


@njit(cache=True)
def _kernel_run(g, nb, lo, hi, kw, base, kc):
    """``nb[j] += Σ_k g[j - k] · kw[base + k]`` over the run ``lo .. hi-1`` (``j - k`` within it), the sources of
    each state in ascending order (``k`` descending). Four states at a time: the run is short (tens of states),
    so a sweep per offset would spend more on loop overhead than on the sums."""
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
def _pull_block(road, q, g, ev_tab, cond_tab, cond_limit, nb):
    """Add block ``q``'s crossings into ``nb`` (its rows within the cut-off, each source's in turn)."""
    e_w = ev_tab[road.blk_ev[q]]
    if e_w == 0.0:
        return
    s0, row0 = road.blk_src0[q], road.blk_row[q]
    row_t0, row_n, row_first, row_code, codes = road.row_t0, road.row_n, road.row_first, road.row_code, road.codes
    for i in range(_first_live_row(road, q, cond_limit), road.blk_rows[q]):
        gs = g[s0 + i]
        if gs == 0.0 or row_first[row0 + i] > cond_limit:
            continue
        t0, c0 = row_t0[row0 + i], row_code[row0 + i]
        for x in range(row_n[row0 + i]):
            cc = codes[c0 + x]
            if cc > cond_limit:
                break
            nb[t0 + x] += gs * (e_w * cond_tab[cc])


@njit(cache=True)
def predict_dense(road, b, b_scale, floor, has_cond, ev_tab, cond_tab, cond_limit, g, nb, fuse, need_moved, lik,
                  log_lik, hi_ll, threshold):
    """``nb`` ← the belief ``b · b_scale`` moved one step, at every state (× the likelihood with ``fuse``).

    Each source moves ``g = b · (b_scale / z)`` with a conditional model
    (``z``: its moves' conditional weights; a source at or below ``floor`` does
    not move), else ``b · inv_count`` (then scaled by ``b_scale``). Codes above
    ``cond_limit`` weigh 0 and end a kernel or a row. ``g``: (N,) scratch
    (written for the runs with a source that moves).

    With ``fuse`` each run's states are updated as soon as they are predicted
    (``v = pred · lik``, the likelihood linear or ``exp(lik - hi_ll)``) and the
    update's sums come back: (moved, kept, best, best_v, n_big) — ``n_big`` the
    states above ``threshold`` × the largest value so far. Without it ``nb``
    holds the prediction and only ``moved`` (with ``need_moved``) is summed.
    """
    run_start, run_kernel, kern_ptr, inv_count = road.run_start, road.run_kernel, road.kern_ptr, road.inv_count
    fwd_ptr, blk_src0, blk_rows, blk_row = road.fwd_ptr, road.blk_src0, road.blk_rows, road.blk_row
    row_n, row_first, row_code, codes = road.row_n, road.row_first, road.row_code, road.codes
    pull_ptr, pull_blk = road.pull_ptr, road.pull_blk
    n_runs = run_start.shape[0] - 1
    kc_u, kw, zp = _kernel_tables(road, ev_tab, cond_tab, cond_limit)
    moving = np.zeros(n_runs, dtype=np.bool_)  # runs with a source that moves (the others' g is not written)
    zl = np.empty(road.max_run)
    # ---------------------------------------------------------------- 1. the weight of every source that moves
    for r in range(n_runs):
        lo, hi = run_start[r], run_start[r + 1]
        any_live = False
        for s in range(lo, hi):
            any_live |= b[s] > floor
        if not any_live:
            continue
        moving[r] = True
        if not has_cond:
            for s in range(lo, hi):
                g[s] = b[s] * inv_count[s]
            continue
        u = run_kernel[r]
        kc, zb = kc_u[u], kern_ptr[u] + u
        # sources before ``e`` have the whole kernel and no crossing within the cut-off
        e = max(hi - kc, lo)
        for q in range(fwd_ptr[r], fwd_ptr[r + 1]):
            i0 = _first_live_row(road, q, cond_limit)
            if i0 < blk_rows[q]:
                e = min(e, blk_src0[q] + i0)
        inv = b_scale / zp[zb + kc] if zp[zb + kc] > 0.0 else 0.0
        for s in range(lo, e):
            v = b[s]
            g[s] = v * inv if v > floor else 0.0
        for s in range(e, hi):
            zl[s - lo] = zp[zb + min(kc, hi - s)]
        for q in range(fwd_ptr[r], fwd_ptr[r + 1]):  # the crossings' share, block by block, in sequence
            s0, row0 = blk_src0[q], blk_row[q]
            for i in range(_first_live_row(road, q, cond_limit), blk_rows[q]):
                if row_first[row0 + i] > cond_limit or not b[s0 + i] > floor:
                    continue
                z = zl[s0 + i - lo]
                c0 = row_code[row0 + i]
                for c in range(c0, c0 + row_n[row0 + i]):
                    cc = codes[c]
                    if cc > cond_limit:
                        break
                    z += cond_tab[cc]
                zl[s0 + i - lo] = z
        for s in range(e, hi):
            v = b[s]
            z = zl[s - lo]
            g[s] = v * (b_scale / z) if v > floor and z > 0.0 else 0.0
    # ---------------------------------------------------------------- 2. every run pulls (and is updated)
    post = 1.0 if has_cond else b_scale
    moved, kept, best, best_v, n_big = 0.0, 0.0, 0, 0.0, 0
    for r in range(n_runs):
        lo, hi = run_start[r], run_start[r + 1]
        for j in range(lo, hi):
            nb[j] = 0.0
        # the blocks from sources numbered below the run, the kernel, then the other blocks: every state sums its
        # sources in ascending order, as the active set's push does
        p, p_end = pull_ptr[r], pull_ptr[r + 1]
        inflow = moving[r]
        while p < p_end and blk_src0[pull_blk[p]] < lo:
            q = pull_blk[p]
            if moving[road.blk_run[q]] and road.blk_first[q] <= cond_limit:
                _pull_block(road, q, g, ev_tab, cond_tab, cond_limit, nb)
                inflow = True
            p += 1
        if moving[r]:
            u = run_kernel[r]
            _kernel_run(g, nb, lo, hi, kw, kern_ptr[u], kc_u[u])
        while p < p_end:
            q = pull_blk[p]
            if moving[road.blk_run[q]] and road.blk_first[q] <= cond_limit:
                _pull_block(road, q, g, ev_tab, cond_tab, cond_limit, nb)
                inflow = True
            p += 1
        if not inflow:
            continue  # nothing arrives: zeros, which change none of the sums
        if fuse:
            for j in range(lo, hi):
                lj = np.exp(lik[j] - hi_ll) if log_lik else lik[j]
                v = nb[j] * post * lj
                nb[j] = v
                kept += v
                if v > best_v:
                    best, best_v = j, v
                n_big += v > threshold * best_v
        elif need_moved:
            for j in range(lo, hi):
                v = nb[j] * post
                nb[j] = v
                moved += v
        elif post != 1.0:
            for j in range(lo, hi):
                nb[j] *= post
    return moved, kept, best, best_v, n_big


@njit(cache=True)
def push_active(road, act, n_act, b, b_scale, has_cond, ev_tab, cond_tab, cond_limit, nb, nact):
    """Push the mass of the active states ``act[:n_act]`` (ascending) along their moves into ``nb`` (zero where
    not listed), listing each state reached once in ``nact``. Returns (states listed, mass moved); the mass is
    ``b · b_scale`` moved with a conditional model, else ``b`` moved (the caller scales by ``b_scale``).

    The weights and sums are :func:`predict_dense`'s, in the same order.
    """
    run_start, kern_ptr, kern_ev, kern_cond = road.run_start, road.kern_ptr, road.kern_ev, road.kern_cond
    fwd_ptr, blk_src0, blk_rows, blk_ev, blk_row = road.fwd_ptr, road.blk_src0, road.blk_rows, road.blk_ev, road.blk_row
    row_t0, row_n, row_first, row_code, codes = road.row_t0, road.row_n, road.row_first, road.row_code, road.codes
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
            for q in range(fwd_ptr[r], fwd_ptr[r + 1]):
                row = blk_row[q] + s - blk_src0[q]
                if not (0 <= s - blk_src0[q] < blk_rows[q]) or row_first[row] > cond_limit:
                    continue
                for c in range(row_code[row], row_code[row] + row_n[row]):
                    cc = codes[c]
                    if cc > cond_limit:
                        break
                    z += cond_tab[cc]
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
        for q in range(fwd_ptr[r], fwd_ptr[r + 1]):
            row = blk_row[q] + s - blk_src0[q]
            if not (0 <= s - blk_src0[q] < blk_rows[q]) or row_first[row] > cond_limit:
                continue
            e = ev_tab[blk_ev[q]]
            if e == 0.0:
                continue
            t0, c0 = row_t0[row], row_code[row]
            for x in range(row_n[row]):
                cc = codes[c0 + x]
                if cc > cond_limit:
                    break
                v = f * (e * cond_tab[cc])
                if v > 0.0:
                    j = t0 + x
                    if nb[j] == 0.0:
                        nact[n_new] = j
                        n_new += 1
                    nb[j] += v
                    moved += v
    return n_new, moved
