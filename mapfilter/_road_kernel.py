"""numba kernels of the along-road motion (:mod:`mapfilter.along_road`): building it, and moving a belief by it.

A *run* is a stretch of consecutive states ``lo .. hi-1`` along one road
piece, each the only successor of the one before, all with one heading. Every
source ``s`` of a run moves to ``s + k`` for ``k < min(K, hi - s)`` with the
run's *kernel* (one pair of codes per offset ``k``, the same for every source
of the run; runs with the same codes share one). Every other move is a
*crossing* — through a junction, a junction area's shortcut, a bend.

**Crossings as trees and rows.** Mass leaves a run only through its last
state and enters one only through its first, so the crossings of a run's
sources all lead into one *exit tree*: the states beyond its end within
reach, ordered by their distance from the run's last state. A source ``m``
states before the end reaches the first ``n_s`` of them (those within
``reach - its distance to the end``: a prefix), with the same evidence code
at each (the heading is constant along the run) and conditional codes that
grow along the tree. So a run stores its tree once (the far states and their
evidence codes) and each source one *row*: its conditional codes in tree
order, two bytes each. The same holds backwards: every state of a run is
entered from one *entry tree* of sources, a prefix of it, the nearer the
run's start the longer. A step reads the exit rows (each source's
normaliser) and the entry rows (each state's pull), two bytes per crossing
each, instead of a packed int64 twice. Whatever does not fit — a source
whose crossings are not a prefix of its run's tree, codes that do not grow,
an evidence code that differs between sources (a model looking at more than
the two headings) — is an *exception*: its crossings are listed explicitly,
each one int64 (the far end, its evidence code, its conditional code), by
code. The build checks every crossing against the tree, so the step makes
exactly the pairwise chain's moves with its codes.

:func:`predict_dense` moves the whole belief. It is shaped as it is because a
dense step is bound by what it reads, and the pairs were most of that:

1. one pass over the runs gives every source its weight: its mass over the
   conditional normaliser of its moves, the kernel's prefix sum (one number
   per run and offset left) plus its exit row within the cut-off;
2. one pass over the runs predicts and updates, a chunk of runs at a time
   while its slice of the belief is in cache: the kernel as a 1-D
   convolution along each run (:func:`_kernel_run`: contiguous reads, no index
   arrays, four states at a time because runs are tens of states long), each
   state's entry row pulled from its tree's sources (read only as far as the
   run's first row reaches within the cut-off; both named a few runs ahead,
   :mod:`mapfilter._prefetch`, because each is a new cache line per run that
   no hardware prefetcher foresees), then the likelihood.

A step thus reads the belief, the likelihood and two bytes per crossing
within the cut-off; the moves along a run, most of them, cost no memory at
all. Each pass splits the runs into :data:`STEP_CHUNKS` chunks; one large map
stepped alone runs them on every thread (:data:`predict_dense_threaded`),
with the same numbers as the serial build.
"""

from __future__ import annotations

import types
from typing import Any, NamedTuple

import numpy as np
from numba import njit, prange

from mapfilter._prefetch import prefetch


class Crossings(NamedTuple):
    """One view of the crossings — by source (exits) or by target (entries) — as trees, rows and exceptions.

    The *owner* of a crossing is its source (exits) or its target (entries), the *other* end its far state.
    Run ``r``'s tree is ``other[tree_ptr[r] : tree_ptr[r+1]]`` with evidence codes ``ev`` (int32). Owners
    ``own_lo[r] .. own_hi[r]-1`` of the run have rows (``i = row_base[r] + s - own_lo[r]``): uint16 conditional
    codes, ascending, for the tree's first entries, cut in *tiers* of code (:func:`tier_bounds`; tier ``t`` of
    row ``i`` is ``codes[row_ptr[t, i] : row_ptr[t, i+1]]``, the codes stored tier by tier), so that a step,
    which stops at its odometry's cut-off, reads the short first parts of the rows one after the other, not one
    cache line of every long row. Exceptions: owners ``exc_owner`` (ascending, int64),
    each with the packed crossings ``exc[exc_ptr[k] : exc_ptr[k+1]]`` (:func:`_pack`), by code.
    """

    tree_ptr: np.ndarray
    other: np.ndarray
    ev: np.ndarray
    own_lo: np.ndarray
    own_hi: np.ndarray
    row_base: np.ndarray
    row_ptr: np.ndarray
    codes: np.ndarray
    exc_owner: np.ndarray
    exc_ptr: np.ndarray
    exc: np.ndarray


def tier_bounds(max_code: int) -> np.ndarray:
    """(T,) the smallest conditional code of each tier: 0, :data:`FIRST_TIER`, twice that, … up to ``max_code``."""
    bounds = [0]
    while (bounds[-1] or FIRST_TIER // 2) * 2 <= max_code:
        bounds.append(FIRST_TIER if bounds[-1] == 0 else 2 * bounds[-1])
    return np.asarray(bounds, dtype=np.int64)


class RoadTables(NamedTuple):
    """The arrays of the along-road motion a step reads (see the module docstring).

    ``run_start`` (R+1,) int64: run ``r`` is states ``run_start[r] .. run_start[r+1]-1``; ``run_kernel`` (R,)
    int32 its kernel. Kernels: ``kern_ptr`` (U+1,) int64, ``kern_ev`` / ``kern_cond`` (ΣK,) int32, the codes at
    offsets ``0 .. K_u - 1``. ``tier_lo`` (T,): the rows' tiers (:func:`tier_bounds`). Crossings: the fields of
    :class:`Crossings` by source (the exits, ``x_*``) and by target (the entries, ``e_*``), flat (numba's
    parallel loops take no tuple of tuples; :func:`exits` and :func:`entries` give them back as a
    :class:`Crossings`).
    ``inv_count`` (N,): the prior weight of each move of a source (1 / its number of moves). ``max_kernel``,
    ``max_run``: the longest kernel and run.
    """

    run_start: np.ndarray
    run_kernel: np.ndarray
    kern_ptr: np.ndarray
    kern_ev: np.ndarray
    kern_cond: np.ndarray
    tier_lo: np.ndarray
    x_tree_ptr: np.ndarray
    x_other: np.ndarray
    x_ev: np.ndarray
    x_own_lo: np.ndarray
    x_own_hi: np.ndarray
    x_row_base: np.ndarray
    x_row_ptr: np.ndarray
    x_codes: np.ndarray
    x_exc_owner: np.ndarray
    x_exc_ptr: np.ndarray
    x_exc: np.ndarray
    e_tree_ptr: np.ndarray
    e_other: np.ndarray
    e_ev: np.ndarray
    e_own_lo: np.ndarray
    e_own_hi: np.ndarray
    e_row_base: np.ndarray
    e_row_ptr: np.ndarray
    e_codes: np.ndarray
    e_exc_owner: np.ndarray
    e_exc_ptr: np.ndarray
    e_exc: np.ndarray
    inv_count: np.ndarray
    max_kernel: int
    max_run: int


#: an exception's crossing packed in one int64: the far end's state above bit 33, the evidence code in bits
#: 16-32, the conditional code in bits 0-15 (conditional codes must be below :data:`CODE_LIMIT`: rows hold them
#: in uint16; evidence codes below :data:`EV_LIMIT`, the trees hold them in int32; states below :data:`STATE_LIMIT`)
CODE_LIMIT = 1 << 16
EV_LIMIT = 1 << 17
STATE_LIMIT = 1 << 30
#: array indices cast to unsigned in the hot loops (``a[_U(i)]``): numba wraps a signed index that might be
#: negative, a compare and an add at every load that also keep the loads from being scheduled together; the
#: convolution at 10⁶ states took 4.1 ms with signed indices and 2.3 ms without (measured). Offsets added to an
#: unsigned index are unsigned too (``_ONE`` …): numba adds a signed and an unsigned integer as floats.
_U = np.uint64
_ONE, _TWO, _THREE = np.uint64(1), np.uint64(2), np.uint64(3)
_LOW = np.int64(0xFFFF)
_EV_MASK = np.int64(EV_LIMIT - 1)
#: the first tier of a row holds conditional codes below this (32 m of odometry), each next one twice as far
FIRST_TIER = 2048


def empty_crossings() -> Crossings:
    """No crossings (for the tables of no runs)."""
    i64 = np.zeros(0, dtype=np.int64)
    return Crossings(tree_ptr=np.zeros(1, dtype=np.int64), other=np.zeros(0, dtype=np.int32),
                     ev=np.zeros(0, dtype=np.int32), own_lo=i64, own_hi=i64.copy(), row_base=i64.copy(),
                     row_ptr=np.zeros((1, 1), dtype=np.int64), codes=np.zeros(0, dtype=np.uint16),
                     exc_owner=np.zeros(0, dtype=np.int64), exc_ptr=np.zeros(1, dtype=np.int64),
                     exc=np.zeros(0, dtype=np.int64))


def empty_tables() -> RoadTables:
    """Tables of no along-road motion (what the kernels get for a pairwise chain)."""
    i64, i32 = np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int32)
    return road_tables(run_start=i64, run_kernel=i32, kern_ptr=i64, kern_ev=i32, kern_cond=i32, tier_lo=i64.copy(),
                       exits=empty_crossings(), entries=empty_crossings(), inv_count=np.zeros(0), max_kernel=0,
                       max_run=0)


def road_tables(exits: Crossings, entries: Crossings, **fields: object) -> RoadTables:
    """:class:`RoadTables` from the two views and the other fields."""
    views = {f"x_{k}": v for k, v in exits._asdict().items()} | {f"e_{k}": v for k, v in entries._asdict().items()}
    return RoadTables(**views, **fields)  # type: ignore[arg-type]


def exits(t: RoadTables) -> Crossings:
    """The crossings of ``t`` by source."""
    return Crossings(*(getattr(t, f"x_{k}") for k in Crossings._fields))


def entries(t: RoadTables) -> Crossings:
    """The crossings of ``t`` by target."""
    return Crossings(*(getattr(t, f"e_{k}") for k in Crossings._fields))


@njit(cache=True, inline="always")
def _pack(far, ev, cond):
    return (np.int64(far) << 33) | (np.int64(ev) << 16) | np.int64(cond)


@njit(cache=True, inline="always")
def _cond(x):
    return x & _LOW


@njit(cache=True, inline="always")
def _ev(x):
    return (x >> 16) & _EV_MASK


@njit(cache=True, inline="always")
def _far(x):
    return x >> 33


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
def compact_crossings(run_start, own_ptr, other, length, ev, cond, bounded=False, exc_capacity=0):
    """The :class:`Crossings` arrays of crossings listed by owner (CSR ``own_ptr`` over the states; per crossing
    its other end, float32 length, evidence and conditional code), in the order of the class's fields.

    Each run's tree is the crossings of its owner with the most that leave the
    run, by length (then far end); an owner whose crossings into the tree are
    a prefix of it, with the tree's evidence codes and ascending conditional
    codes, gets them as its row, and its crossings back into its own run (a
    loop shorter than the reach) as an exception; any other owner is an
    exception with all its crossings.

    ``bounded`` (the entries): every row of a run must also be a prefix of the
    run's first row, code by code no smaller, and start with a code no smaller
    than the row before's — as it is wherever a state is entered through the
    run's start, the states before it on the way — so that the first row
    reaches furthest within any cut-off (:func:`_moved` reads the tree only as
    far as it) and the rows after one that starts beyond the cut-off add
    nothing (:func:`_moved` stops there); an owner whose row is not is an
    exception.

    Memory: a first pass finds each run's owners and reference owner, so the
    trees and rows are allocated at their sizes, and the exceptions (few) grow
    as they come, from ``exc_capacity`` (0: 1/64 of the crossings, at least
    1,024). Allocated for the worst case (every crossing a tree entry and an
    exception), the scratch was 16 B a crossing, the build's peak.
    """
    n_runs = run_start.shape[0] - 1
    n_cross = other.shape[0]
    # ---- pass 1: each run's owners (first .. last), its reference owner (most crossings out) and their count
    own_lo = np.empty(n_runs, dtype=np.int64)
    own_hi = np.empty(n_runs, dtype=np.int64)
    refs = np.full(n_runs, -1, dtype=np.int64)
    tree_ptr = np.zeros(n_runs + 1, dtype=np.int64)
    n_owners = 0
    for r in range(n_runs):
        lo, hi = run_start[r], run_start[r + 1]
        first, last, ref, most = -1, -1, -1, 0
        for s in range(lo, hi):
            if own_ptr[s + 1] > own_ptr[s]:
                if first < 0:
                    first = s
                last = s
                c = 0  # its crossings out of the run
                for k in range(own_ptr[s], own_ptr[s + 1]):
                    c += not (lo <= other[k] < hi)
                if c > most:
                    most, ref = c, s
        if first < 0:
            own_lo[r], own_hi[r] = lo, lo
        else:
            own_lo[r], own_hi[r] = first, last + 1
            refs[r] = ref if ref >= 0 else first  # every crossing loops back into the run: an empty tree
            n_owners += last + 1 - first
        tree_ptr[r + 1] = tree_ptr[r] + most  # the tree: the reference owner's crossings out of the run
    t_other = np.empty(tree_ptr[n_runs], dtype=np.int32)
    t_ev = np.empty(tree_ptr[n_runs], dtype=np.int32)
    row_base = np.empty(n_runs, dtype=np.int64)
    row_ptr = np.zeros(n_owners + 1, dtype=np.int64)
    codes = np.empty(n_cross, dtype=np.uint16)
    exc_owner = np.empty(n_owners, dtype=np.int64)
    exc_ptr = np.zeros(n_owners + 1, dtype=np.int64)
    exc = np.empty(exc_capacity if exc_capacity > 0 else max(1024, n_cross >> 6), dtype=np.int64)  # grows
    pos = np.full(run_start[n_runs], -1, dtype=np.int32)  # a far state's place in the current tree
    # ---- pass 2: the trees, the rows and the exceptions
    n_tree, n_rows, n_codes, n_exc, n_excx = 0, 0, 0, 0, 0
    for r in range(n_runs):
        lo, hi = run_start[r], run_start[r + 1]
        first, last, ref = own_lo[r], own_hi[r] - 1, refs[r]
        row_base[r] = n_rows
        if ref < 0:
            continue
        f_at, f_len, p_first = -1, 0, 0  # the run's first row with codes, the last one's first code (bounded)
        # the tree: the reference owner's crossings out of the run (a loop back into the run is no tree move: a
        # source before the loop's end reaches those states along the run), by length then far end
        a, n_ref = own_ptr[ref], own_ptr[ref + 1] - own_ptr[ref]
        order = np.argsort(other[a:a + n_ref])
        order = order[np.argsort(length[a + order], kind="mergesort")]
        m = 0
        for i in range(n_ref):
            k = a + order[i]
            if lo <= other[k] < hi:
                continue
            t_other[n_tree + m] = other[k]
            t_ev[n_tree + m] = ev[k]
            pos[other[k]] = m
            m += 1
        for s in range(first, last + 1):
            a2, b2 = own_ptr[s], own_ptr[s + 1]
            n_t = 0  # its crossings into the tree; the others (loops into the run) are listed explicitly
            ok = True
            for k in range(a2, b2):
                p = pos[other[k]]
                if p >= 0:
                    n_t += 1
                    if ev[k] != t_ev[n_tree + p]:
                        ok = False
            if ok:
                for k in range(a2, b2):
                    p = pos[other[k]]
                    if p >= n_t:
                        ok = False  # not a prefix of the tree
                        break
                    if p >= 0:
                        codes[n_codes + p] = cond[k]
            if ok:
                for i in range(1, n_t):
                    if codes[n_codes + i] < codes[n_codes + i - 1]:
                        ok = False
                        break
            if ok and bounded and n_t > 0:
                if f_at < 0:
                    f_at, f_len = n_codes, n_t
                elif n_t > f_len or codes[n_codes] < p_first:
                    ok = False
                else:
                    for i in range(n_t):
                        if codes[n_codes + i] < codes[f_at + i]:
                            ok = False
                            break
                if ok:
                    p_first = codes[n_codes]
            n_row = n_t if ok else 0
            n_codes += n_row
            if b2 - a2 > n_row:
                exc_owner[n_exc] = s
                key = np.empty(b2 - a2, dtype=np.int64)
                n_key = 0
                for k in range(a2, b2):
                    if not ok or pos[other[k]] < 0:
                        key[n_key] = (np.int64(cond[k]) << 32) | np.int64(k - a2)
                        n_key += 1
                key = np.sort(key[:n_key])
                if n_excx + n_key > exc.shape[0]:
                    grown = np.empty(max(2 * exc.shape[0], n_excx + n_key), dtype=np.int64)
                    grown[:n_excx] = exc[:n_excx]
                    exc = grown
                for i in range(n_key):
                    k = a2 + (key[i] & np.int64(0xFFFFFFFF))
                    exc[n_excx] = _pack(other[k], ev[k], cond[k])
                    n_excx += 1
                n_exc += 1
                exc_ptr[n_exc] = n_excx
            n_rows += 1
            row_ptr[n_rows] = n_codes
        for i in range(m):
            pos[t_other[n_tree + i]] = -1
        n_tree += m
    # every crossing in a row (no exception: the usual case) leaves the codes whole, not copied (2 B a crossing)
    codes = codes if n_codes == n_cross else codes[:n_codes].copy()
    return (tree_ptr, t_other, t_ev, own_lo, own_hi, row_base, row_ptr, codes, exc_owner[:n_exc].copy(),
            exc_ptr[:n_exc + 1].copy(), exc[:n_excx].copy())


@njit(cache=True)
def by_target(cross_ptr, cross_dst, cross_len):
    """The crossings listed by source (CSR ``cross_ptr``, ``cross_dst``, ``cross_len``) listed by target instead:
    (entry CSR pointers, each entry's source, its length), by source within a target.

    A stable counting sort that scatters each field straight to its place, so
    no permutation array (8 B a crossing) exists beside the fields (the build
    asks the models for the codes by target afterwards, the moves freed).
    """
    n = cross_ptr.shape[0] - 1
    n_cross = cross_dst.shape[0]
    entry_ptr = np.zeros(n + 1, dtype=np.int64)
    for k in range(n_cross):
        entry_ptr[cross_dst[k] + 1] += 1
    for s in range(n):
        entry_ptr[s + 1] += entry_ptr[s]
    at = entry_ptr[:-1].copy()
    e_src = np.empty(n_cross, dtype=np.int32)
    e_len = np.empty(n_cross, dtype=cross_len.dtype)
    for s in range(n):
        for k in range(cross_ptr[s], cross_ptr[s + 1]):
            t = cross_dst[k]
            i = at[t]
            at[t] = i + 1
            e_src[i] = s
            e_len[i] = cross_len[k]
    return entry_ptr, e_src, e_len


@njit(cache=True)
def tier_rows(row_ptr, codes, tier_lo):
    """Rows (CSR ``row_ptr``, ``codes``, each ascending) cut in tiers: ((T, rows + 1) pointers, the codes tier by
    tier)."""
    n_rows, n_tiers = row_ptr.shape[0] - 1, tier_lo.shape[0]
    ptr = np.empty((n_tiers, n_rows + 1), dtype=np.int64)
    out = np.empty(codes.shape[0], dtype=codes.dtype)
    at = 0
    for t in range(n_tiers):
        hi_code = tier_lo[t + 1] if t + 1 < n_tiers else np.int64(CODE_LIMIT)
        for i in range(n_rows):
            ptr[t, i] = at
            for c in range(row_ptr[i], row_ptr[i + 1]):
                if tier_lo[t] <= codes[c] < hi_code:
                    out[at] = codes[c]
                    at += 1
        ptr[t, n_rows] = at
    return ptr, out


@njit(cache=True, inline="always")
def _row(own_lo, own_hi, row_base, r, s):
    """The row of owner ``s`` of run ``r`` in a view (:class:`Crossings`), -1 when it has none."""
    if s < own_lo[r] or s >= own_hi[r]:
        return -1
    return row_base[r] + s - own_lo[r]


@njit(cache=True)
def move_mass_per_code(road, weight, n_codes):
    """(n_codes,) ``Σ weight[src] · inv_count[src]`` over every move of each evidence code (the background's moves)."""
    out = np.zeros(n_codes)
    run_start, kern_ptr = road.run_start, road.kern_ptr
    k_exc = 0
    for r in range(run_start.shape[0] - 1):
        hi = run_start[r + 1]
        u = road.run_kernel[r]
        kp, k_run = kern_ptr[u], kern_ptr[u + 1] - kern_ptr[u]
        tb = road.x_tree_ptr[r]
        for s in range(run_start[r], hi):
            w = weight[s] * road.inv_count[s]
            exc = k_exc < road.x_exc_owner.shape[0] and road.x_exc_owner[k_exc] == s
            if w != 0.0:
                for k in range(min(k_run, hi - s)):
                    out[road.kern_ev[kp + k]] += w
                i = _row(road.x_own_lo, road.x_own_hi, road.x_row_base, r, s)
                pos = 0
                for t in range(road.tier_lo.shape[0] if i >= 0 else 0):
                    a, b = road.x_row_ptr[t, i], road.x_row_ptr[t, i + 1]
                    for c in range(a, b):
                        out[road.x_ev[tb + pos + c - a]] += w
                    pos += b - a
                if exc:
                    for c in range(road.x_exc_ptr[k_exc], road.x_exc_ptr[k_exc + 1]):
                        out[_ev(road.x_exc[c])] += w
            k_exc += exc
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
    the sums. The run's first states have fewer offsets within the run than the kernel (a third of the states
    of the 10⁶-state city: runs of 23, kernels of 9): they go four at a time too, the offsets only the later
    lanes have added to those lanes first, so that every state adds its terms in the order of the one-by-one
    loop (the same numbers; the convolution 11 % faster than with those states one by one, measured serially).
    Indices unsigned (:data:`_U`)."""
    j = lo
    while j < hi:
        if j + 3 < hi:
            a0, a1, a2, a3 = nb[_U(j)], nb[_U(j + 1)], nb[_U(j + 2)], nb[_U(j + 3)]
            e = j - lo  # lane l has the offsets 0 .. e + l within the run
            for k in range(min(kc - 1, e + 3), e, -1):  # the offsets only the later lanes have
                w = kw[_U(base + k)]
                a3 += g[_U(j + 3 - k)] * w
                if k <= e + 2:
                    a2 += g[_U(j + 2 - k)] * w
                    if k <= e + 1:
                        a1 += g[_U(j + 1 - k)] * w
            for k in range(min(kc - 1, e), -1, -1):
                w = kw[_U(base + k)]
                p = _U(j - k)
                a0 += g[p] * w
                a1 += g[p + _ONE] * w
                a2 += g[p + _TWO] * w
                a3 += g[p + _THREE] * w
            nb[_U(j)], nb[_U(j + 1)], nb[_U(j + 2)], nb[_U(j + 3)] = a0, a1, a2, a3
            j += 4
        else:
            acc = nb[_U(j)]
            for k in range(min(kc, j - lo + 1) - 1, -1, -1):
                acc += g[_U(j - k)] * kw[_U(base + k)]
            nb[_U(j)] = acc
            j += 1


#: how many runs ahead pass 2 names the lines of a run's entry rows and of its tree's weights
#: (:func:`~mapfilter._prefetch.prefetch`; 4 and 16 were no faster, measured), and every how many entries of the
#: tree it names a weight (a tree interleaves the ends of the runs that feed it; every 4th was no faster)
PREFETCH_RUNS = 8
TREE_PREFETCH_STRIDE = 8
#: maps with fewer states keep their tables in cache and only pay the hints' instructions: at 40,000 states the
#: step took 1.02 of its time with them (serially), at 250,000 states 0.93, measured with bench_dense_step
PREFETCH_MIN_STATES = 1 << 17
#: uint16 codes in a 64-byte cache line
CODES_PER_LINE = 32

#: runs are cut into this many chunks of consecutive runs, the same for one thread or many: each chunk's sums
#: and counts are its own and added in chunk order, so the threaded step gives exactly the serial one's numbers
STEP_CHUNKS = 64


@njit(cache=True)
def _weights(run_start, run_kernel, kern_ptr, inv_count, tier_lo, own_lo, own_hi, row_base, row_ptr, codes,
             exc_owner, exc_ptr, exc, kc_u, zp, b, b_scale, floor, has_cond, cond_tab, cond_limit, g, live, r0, r1):
    """Pass 1 of :func:`_predict_dense` over runs ``r0 .. r1-1``: every source's weight ``g``, and ``live[r]``
    whether any source of run ``r`` moves mass (the exits' view is passed array by array: a parallel loop takes
    no tuple of tuples).

    A source at or below ``floor`` does not move, so its normaliser (its exit row) is not read: once the belief
    has converged most sources lie there (91 % of the 10⁶-state city's after 30 steps, measured)."""
    n_exc = exc_owner.shape[0]
    n_tiers = tier_lo.shape[0]
    k_exc = np.searchsorted(exc_owner, run_start[r0])
    for r in range(r0, r1):
        lo, hi = run_start[r], run_start[r + 1]
        any_live = False
        if not has_cond:
            for s in range(lo, hi):
                v = b[_U(s)] * inv_count[_U(s)]
                g[_U(s)] = v
                any_live |= v != 0.0
            live[r] = any_live
            continue
        u = run_kernel[r]
        kc, zb = kc_u[u], kern_ptr[u] + u
        own, own_end, base = own_lo[r], own_hi[r], row_base[r] - own_lo[r]
        for s in range(lo, hi):
            v = b[_U(s)]
            has_exc = k_exc < n_exc and exc_owner[k_exc] == s
            if not v > floor:
                g[_U(s)] = 0.0
                k_exc += has_exc
                continue
            z = zp[_U(zb + min(kc, hi - s))]  # the kernel's offsets left in the run
            # its exit row (none away from the run's end), tier by tier to the cut-off; written out here and in
            # push_active: as an inline helper it took the step at 10⁶ states from 24-44 to 40-77 ms (measured on
            # a loaded machine, before the unsigned indices; a helper that passes arrays costs more than a row)
            if own <= s < own_end:
                i = _U(base + s)
                for t in range(n_tiers):
                    if tier_lo[t] > cond_limit:
                        break
                    c, c1 = row_ptr[_U(t), i], row_ptr[_U(t), i + _ONE]
                    while c < c1:
                        cc = codes[_U(c)]
                        if cc > cond_limit:
                            break
                        z += cond_tab[cc]
                        c += 1
                    if c < c1:
                        break
            if has_exc:
                for c in range(exc_ptr[k_exc], exc_ptr[k_exc + 1]):
                    cc = _cond(exc[c])
                    if cc > cond_limit:
                        break
                    z += cond_tab[cc]
                k_exc += 1
            w = v * (b_scale / z) if z > 0.0 else 0.0
            g[_U(s)] = w
            any_live |= w != 0.0
        live[r] = any_live


@njit(cache=True)
def _tiers_below(tier_lo, cond_limit):
    """How many tiers hold codes within the cut-off (the rest of every row weighs 0)."""
    n = 1
    while n < tier_lo.shape[0] and tier_lo[n] <= cond_limit:
        n += 1
    return n


@njit(cache=True)
def _first_reach(row_ptr, codes, base, j0, hi_o, n_cut, cond_limit):
    """(the first of the states ``j0 .. hi_o-1`` whose entry row has codes (an exception's row has none), how
    many of its codes lie within the cut-off, tier after tier)."""
    n_tiers = row_ptr.shape[0]
    while j0 < hi_o:
        i = base + j0
        n_row, n_h, within = 0, 0, True
        for t in range(n_tiers):
            a, c1 = row_ptr[t, i], row_ptr[t, i + 1]
            n_row += c1 - a
            if within and t < n_cut:
                c = a
                while c < c1 and codes[c] <= cond_limit:
                    c += 1
                n_h += c - a
                within = c == c1
        if n_row > 0:
            return j0, n_h
        j0 += 1
    return j0, 0


@njit(cache=True)
def _later_tiers(acc, row_ptr, codes, i, n_cut, pos, n_h, h, cond_tab, cond_limit):
    """``acc`` plus row ``i``'s codes within the cut-off beyond its first tier (``pos`` codes in it, all within)."""
    for t in range(1, n_cut):
        a, c1 = row_ptr[t, i], row_ptr[t, i + 1]
        c = a
        while c < min(c1, a + n_h - pos):
            cc = np.int64(codes[c])
            if cc > cond_limit:
                break
            acc += h[pos + c - a] * cond_tab[cc]
            c += 1
        if c < c1:
            break
        pos += c1 - a
    return acc


@njit(cache=True)
def _moved(run_start, run_kernel, kern_ptr, tier_lo, tree_ptr, other, ev, own_lo, own_hi, row_base, row_ptr, codes,
           exc_owner, exc_ptr, exc, kc_u, kw, g, live, nb, post, ev_tab, cond_tab, cond_limit, fuse, lik, lik_at,
           lik_direct, log_lik, hi_ll, threshold, r0, r1):
    """Pass 2 of :func:`_predict_dense` over runs ``r0 .. r1-1`` (the entries' view array by array); (moved,
    kept, best, best_v, n_big) of them.

    Three sweeps over the chunk's runs, while its slice of ``nb`` stays in
    cache: the kernels, then the entry rows, then the exceptions and the
    update; each sum in the order of one sweep per run. (Run by run, with the
    entries in a kernel of their own, pass 2 at 10⁶ states took 11.2 ms
    serially instead of 9.4, measured.) The build makes every entry row of a
    run a prefix of its first row with codes, code by code no smaller
    (:func:`compact_crossings`, ``bounded``), so that row reaches furthest
    within the cut-off: the entry tree's sources weighed by their evidence
    (``h``) are computed once per run as far as it reaches, and the loop over a
    row's codes has no other test than the cut-off. Each row also starts no
    lower than the one before, so a run's rows are swept only up to the first
    that starts beyond the cut-off (with the cut-off at 20-25 m of the 30 m
    reach, a sixth to a third of the entry rows lie past it).

    A run none of whose sources moves mass (``live``, from pass 1) skips its
    kernel, one that no entry source reaches its rows, and one that neither
    reaches (nor any exception) its update: its states stay 0, which is what
    the sums would give (adding ``0 · w`` changes no sum), so the numbers are
    those of the full sweeps. Once the belief has converged many runs are so:
    with under a fifth of the states above the floor, the threaded step at 10⁶
    states took 0.80-0.83 of the full sweeps' time, measured with
    :mod:`evaluation.benchmarks.bench_dense_step` (serially 0.89-0.93).

    The entry sweep waits on memory at every run: its first row's codes and
    its tree's weights are each a new cache line, read one run after the
    other. It names them :data:`PREFETCH_RUNS` runs ahead on a map of
    :data:`PREFETCH_MIN_STATES` or more
    (:func:`~mapfilter._prefetch.prefetch`, which changes no number): at 10⁶
    states the step took 0.85 of its time serially and 0.87 threaded over all
    steps, 0.77 / 0.80 with under a fifth of the states above the floor, and
    1.03 with nine tenths or more (the rows then stream, and the hints only
    cost instructions), measured with
    :mod:`evaluation.benchmarks.bench_dense_step`. Pass 1's exit rows, named
    ahead the same way for the runs whose sources move, gained nothing.
    """
    n_exc = exc_owner.shape[0]
    k_exc = np.searchsorted(exc_owner, run_start[r0])
    longest = 0
    for r in range(r0, r1):
        longest = max(longest, tree_ptr[r + 1] - tree_ptr[r])
    h = np.empty(longest)
    ahead = run_start[run_start.shape[0] - 1] >= PREFETCH_MIN_STATES
    reached = np.zeros(r1 - r0, dtype=np.bool_)  # whether any mass enters a run (its kernel or its entry rows)
    n_cut = _tiers_below(tier_lo, cond_limit)
    for r in range(r0, r1):
        lo, hi = run_start[r], run_start[r + 1]
        for j in range(lo, hi):
            nb[_U(j)] = 0.0
        if live[r]:
            u = run_kernel[r]
            _kernel_run(g, nb, lo, hi, kw, kern_ptr[u], kc_u[u])
            reached[r - r0] = True
    for r in range(r0, r1):
        # a run's entry rows and its tree's weights lie where no hardware prefetcher looks (the rows of the runs
        # skipped or cut off lie between, the tree's sources end other runs): named PREFETCH_RUNS runs ahead,
        # every line of the rows' first tier, and the weights of the tree's prefix its first row reaches
        ra = r + PREFETCH_RUNS
        if ahead and ra < r1 and own_hi[ra] > own_lo[ra]:
            ia = row_base[ra]
            a = row_ptr[0, ia]
            for c in range(a, row_ptr[0, ia + own_hi[ra] - own_lo[ra]], CODES_PER_LINE):
                prefetch(codes, c)
            t0 = tree_ptr[ra]
            for q in range(t0, t0 + row_ptr[0, ia + 1] - a, TREE_PREFETCH_STRIDE):
                prefetch(g, other[q])
        j0, hi_o, base, tb = own_lo[r], own_hi[r], row_base[r] - own_lo[r], tree_ptr[r]
        if j0 == hi_o:
            continue
        # how far the first row reaches within the cut-off: most often within its first tier
        a, c1 = row_ptr[0, base + j0], row_ptr[0, base + j0 + 1]
        n_h = 0
        while a + n_h < c1 and codes[a + n_h] <= cond_limit:
            n_h += 1
        if a + n_h == c1 and (n_cut > 1 or c1 == a):
            j0, n_h = _first_reach(row_ptr, codes, base, j0, hi_o, n_cut, cond_limit)
        if n_h == 0:
            continue  # every later row's codes are no smaller: none within the cut-off
        any_h = False
        for k in range(n_h):
            hk = g[_U(other[_U(tb + k)])] * ev_tab[_U(ev[_U(tb + k)])]
            h[_U(k)] = hk
            any_h |= hk != 0.0
        if not any_h:
            continue
        reached[r - r0] = True
        cnt = n_h
        for j in range(j0, hi_o):
            i = base + j
            a, c1 = row_ptr[0, _U(i)], row_ptr[0, _U(i + 1)]
            if c1 > a and codes[_U(a)] > cond_limit:
                break  # every later row with codes starts no lower (compact_crossings, bounded): they add nothing
            # the row's codes within the cut-off, a prefix (they ascend): at most the first row's reach, and at
            # most the row before's count when the code there lies beyond (checked, so nothing is assumed); then
            # summed without a test per code
            m = min(c1 - a, n_h)
            if cnt < m and codes[_U(a + cnt)] > cond_limit:
                m = cnt
            while m > 0 and codes[_U(a + m - 1)] > cond_limit:
                m -= 1
            cnt = m
            acc = 0.0
            for c in range(m):
                acc += h[_U(c)] * cond_tab[codes[_U(a + c)]]
            if n_cut > 1 and a + n_h > c1 and (c1 == a or codes[c1 - 1] <= cond_limit):
                acc = _later_tiers(acc, row_ptr, codes, i, n_cut, c1 - a, n_h, h, cond_tab, cond_limit)
            nb[_U(j)] += acc
    moved, kept, best, best_v, n_big = 0.0, 0.0, 0, 0.0, 0
    for r in range(r0, r1):
        lo, hi = run_start[r], run_start[r + 1]
        if not reached[r - r0] and not (k_exc < n_exc and exc_owner[k_exc] < hi):
            continue  # nothing enters the run: its states stay 0
        for j in range(lo, hi):
            acc = nb[_U(j)]
            if k_exc < n_exc and exc_owner[k_exc] == j:
                for c in range(exc_ptr[k_exc], exc_ptr[k_exc + 1]):
                    x = exc[c]
                    cc = _cond(x)
                    if cc > cond_limit:
                        break
                    acc += g[_far(x)] * (ev_tab[_ev(x)] * cond_tab[cc])
                k_exc += 1
            if fuse:
                i = _U(j) if lik_direct else _U(lik_at[_U(j)])
                lj = np.exp(lik[i] - hi_ll) if log_lik else lik[i]
                v = acc * post * lj
                nb[_U(j)] = v
                kept += v
                if v > best_v:
                    best, best_v = j, v
                n_big += v > threshold * best_v
            else:
                v = acc * post
                nb[_U(j)] = v
                moved += v
    return moved, kept, best, best_v, n_big


def _predict_dense(road, b, b_scale, floor, has_cond, ev_tab, cond_tab, cond_limit, g, nb, fuse, need_moved, lik,
                   lik_at, lik_direct, log_lik, hi_ll, threshold):
    """``nb`` ← the belief ``b · b_scale`` moved one step, at every state (× the likelihood with ``fuse``).

    Each source moves ``g = b · (b_scale / z)`` with a conditional model
    (``z``: its moves' conditional weights; a source at or below ``floor`` does
    not move), else ``b · inv_count`` (then scaled by ``b_scale``). Codes above
    ``cond_limit`` weigh 0 and end a kernel or a row. ``g``: (N,) scratch.

    With ``fuse`` each run's states are updated as soon as they are predicted
    (``v = pred · lik``, the likelihood ``lik[j]`` with ``lik_direct``, else
    ``lik[lik_at[j]]`` (a class's); linear or ``exp(lik - hi_ll)``) and the
    update's sums come back: (moved, kept, best, best_v, n_big) — ``n_big`` the
    states above ``threshold`` × the largest value so far within their chunk
    (an over-count of those above ``threshold`` × the final largest, which is
    all the caller needs). Without it ``nb`` holds the prediction and only
    ``moved`` (with ``need_moved``) is summed.

    Written once and compiled twice (:data:`predict_dense`, and
    :data:`predict_dense_threaded` for one large map stepped alone): each pass
    hands :data:`STEP_CHUNKS` chunks of runs to a serial kernel (``prange``
    over the chunks, a plain loop in the serial build). Pass 2 reads the
    weights ``g`` of other runs' sources (the entry trees), so the passes
    cannot be fused.
    """
    run_start, run_kernel, kern_ptr, inv_count = road.run_start, road.run_kernel, road.kern_ptr, road.inv_count
    tier_lo = road.tier_lo
    x_lo, x_hi, x_base, x_ptr, x_codes = road.x_own_lo, road.x_own_hi, road.x_row_base, road.x_row_ptr, road.x_codes
    x_exc_owner, x_exc_ptr, x_exc = road.x_exc_owner, road.x_exc_ptr, road.x_exc
    e_tree, e_other, e_ev, e_lo, e_hi = road.e_tree_ptr, road.e_other, road.e_ev, road.e_own_lo, road.e_own_hi
    e_base, e_ptr, e_codes = road.e_row_base, road.e_row_ptr, road.e_codes
    e_exc_owner, e_exc_ptr, e_exc = road.e_exc_owner, road.e_exc_ptr, road.e_exc
    n_runs = run_start.shape[0] - 1
    kc_u, kw, zp = _kernel_tables(road, ev_tab, cond_tab, cond_limit)
    n_chunks = min(STEP_CHUNKS, n_runs)
    live = np.empty(n_runs, dtype=np.bool_)
    for ch in prange(n_chunks):
        _weights(run_start, run_kernel, kern_ptr, inv_count, tier_lo, x_lo, x_hi, x_base, x_ptr, x_codes, x_exc_owner,
                 x_exc_ptr, x_exc, kc_u, zp, b, b_scale, floor, has_cond, cond_tab, cond_limit, g, live,
                 ch * n_runs // n_chunks, (ch + 1) * n_runs // n_chunks)
    post = 1.0 if has_cond else b_scale
    sums = np.zeros((n_chunks, 3))  # moved, kept, best_v of each chunk
    best_c = np.zeros(n_chunks, dtype=np.int64)
    big_c = np.zeros(n_chunks, dtype=np.int64)
    for ch in prange(n_chunks):
        m, k, bi, bv, nbg = _moved(run_start, run_kernel, kern_ptr, tier_lo, e_tree, e_other, e_ev, e_lo, e_hi, e_base,
                                   e_ptr, e_codes, e_exc_owner, e_exc_ptr, e_exc, kc_u, kw, g, live, nb, post, ev_tab,
                                   cond_tab, cond_limit, fuse, lik, lik_at, lik_direct, log_lik, hi_ll, threshold,
                                   ch * n_runs // n_chunks, (ch + 1) * n_runs // n_chunks)
        sums[ch, 0], sums[ch, 1], sums[ch, 2] = m, k, bv
        best_c[ch], big_c[ch] = bi, nbg
    moved, kept = in_chunk_order(sums[:, 0]), in_chunk_order(sums[:, 1])
    best, best_v = first_largest(best_c, sums[:, 2], 0.0)
    n_big = states_above(sums[:, 2], big_c, threshold * best_v)
    return moved, kept, best, best_v, n_big


@njit(cache=True)
def chunk_scratch(n, n_sums):
    """The scratch of a pass over ``n`` states in :data:`STEP_CHUNKS` chunks: (how many chunks, (chunks, n_sums)
    sums, (chunks,) best state, (chunks,) count)."""
    n_chunks = max(1, min(STEP_CHUNKS, n))
    return (n_chunks, np.zeros((n_chunks, n_sums)), np.zeros(n_chunks, dtype=np.int64),
            np.zeros(n_chunks, dtype=np.int64))


@njit(cache=True)
def in_chunk_order(chunk_sums):
    """The chunks' sums added in chunk order, as one pass over the states adds them."""
    total = 0.0
    for ch in range(chunk_sums.shape[0]):
        total += chunk_sums[ch]
    return total


@njit(cache=True)
def first_largest(chunk_best, chunk_max, floor):
    """(state, value) of the largest of the chunks' largest values above ``floor``, the first chunk's on a tie:
    the state one pass over all the states finds (state 0 when none lies above ``floor``)."""
    best, best_v = 0, floor
    for ch in range(chunk_max.shape[0]):
        if chunk_max[ch] > best_v:
            best, best_v = chunk_best[ch], chunk_max[ch]
    return best, best_v


@njit(cache=True)
def states_above(chunk_max, chunk_big, floor):
    """An upper bound of the states above ``floor`` from each chunk's largest value and its running count (the
    states above the threshold of its own largest so far): a chunk whose largest lies below ``floor`` holds none.
    (Summed over every chunk, the counts of a localised belief's empty chunks, each against its own tiny largest,
    kept every later step off the active set.)"""
    n = 0
    for ch in range(chunk_max.shape[0]):
        if chunk_max[ch] > floor:
            n += chunk_big[ch]
    return n


def compiled(fn: Any, name: str, **flags: Any) -> Any:
    """``fn`` compiled under its own name: numba's cache keys a function by its name and code, not by its flags,
    so two builds of one function would load each other's code."""
    copy = types.FunctionType(fn.__code__, fn.__globals__, name, fn.__defaults__, fn.__closure__)
    copy.__qualname__ = name
    copy.__doc__ = fn.__doc__
    return njit(cache=True, **flags)(copy)


#: the dense step, serial (inside the batch's ``prange`` over routes, and for small maps)
predict_dense = compiled(_predict_dense, "predict_dense")
#: the same step on every thread (one large map stepped alone: ``HistogramFilter.step``)
predict_dense_threaded = compiled(_predict_dense, "predict_dense_threaded", parallel=True)


@njit(cache=True)
def push_active(road, act, n_act, b, b_scale, has_cond, ev_tab, cond_tab, cond_limit, nb, nact):
    """Push the mass of the active states ``act[:n_act]`` (ascending) along their moves into ``nb`` (zero where
    not listed), listing each state reached once in ``nact``. Returns (states listed, mass moved); the mass is
    ``b · b_scale`` moved with a conditional model, else ``b`` moved (the caller scales by ``b_scale``).

    The weights are :func:`predict_dense`'s (its normalisers summed in the same order).
    """
    run_start, kern_ptr, kern_ev, kern_cond = road.run_start, road.kern_ptr, road.kern_ev, road.kern_cond
    n_exc = road.x_exc_owner.shape[0]
    n_tiers = road.tier_lo.shape[0]
    n_new = 0
    moved = 0.0
    r = 0
    kp, kc, hi = 0, 0, 0
    r_now = -1
    k_exc = 0
    for i in range(n_act):
        s = act[i]
        while run_start[r + 1] <= s:
            r += 1
        if r != r_now:
            r_now = r
            u = road.run_kernel[r]
            kp, hi = kern_ptr[u], run_start[r + 1]
            kc = _kernel_size(kern_cond, kp, kern_ptr[u + 1] - kp, cond_limit)
        while k_exc < n_exc and road.x_exc_owner[k_exc] < s:
            k_exc += 1
        exc_s = k_exc < n_exc and road.x_exc_owner[k_exc] == s
        e0, e1 = (road.x_exc_ptr[k_exc], road.x_exc_ptr[k_exc + 1]) if exc_s else (0, 0)
        i_row = _row(road.x_own_lo, road.x_own_hi, road.x_row_base, r, s)
        tb = road.x_tree_ptr[r]
        m = min(kc, hi - s)
        if has_cond:
            z = 0.0
            for k in range(m):
                z += cond_tab[kern_cond[kp + k]]
            for t in range(n_tiers if i_row >= 0 else 0):
                if road.tier_lo[t] > cond_limit:
                    break
                c, c1 = road.x_row_ptr[t, i_row], road.x_row_ptr[t, i_row + 1]
                while c < c1:
                    cc = np.int64(road.x_codes[c])
                    if cc > cond_limit:
                        break
                    z += cond_tab[cc]
                    c += 1
                if c < c1:
                    break
            for c in range(e0, e1):
                cc = _cond(road.x_exc[c])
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
        pos = 0
        for t in range(n_tiers if i_row >= 0 else 0):
            if road.tier_lo[t] > cond_limit:
                break
            a, c1 = road.x_row_ptr[t, i_row], road.x_row_ptr[t, i_row + 1]
            c = a
            while c < c1:
                cc = np.int64(road.x_codes[c])
                if cc > cond_limit:
                    break
                q = tb + pos + c - a
                v = f * (ev_tab[road.x_ev[q]] * cond_tab[cc])
                if v > 0.0:
                    j = road.x_other[q]
                    if nb[j] == 0.0:
                        nact[n_new] = j
                        n_new += 1
                    nb[j] += v
                    moved += v
                c += 1
            if c < c1:
                break
            pos += c1 - a
        for c in range(e0, e1):
            y = road.x_exc[c]
            cc = _cond(y)
            if cc > cond_limit:
                break
            v = f * (ev_tab[_ev(y)] * cond_tab[cc])
            if v > 0.0:
                j = _far(y)
                if nb[j] == 0.0:
                    nact[n_new] = j
                    n_new += 1
                nb[j] += v
                moved += v
    return n_new, moved
