"""Dense odometry motion along the roads: runs of states with one kernel each, the other moves as crossings.

On a dense map every state of :class:`mapfilter.odometry.OdometryMotion` may
move to every state within ``max_distance_m`` along the roads — 19 per state
at 2 m within 30 m, 151 within the trial's 136 m. Stored pair by pair (the
:class:`~mapfilter.motion.Chain`), a step reads them all. Here they are
grouped along the roads:

* a **run** is a stretch of consecutive states of one road piece (each the
  only successor of the one before, all with the same heading); runs end at
  junctions, at junction-area shortcuts and at bends, where the heading
  changes. Within a run every move ``s → s + k`` has the same path length and,
  since the heading is constant, the same heading change (0): one **kernel**
  over the offset ``k`` per run (shared by the runs with the same codes),
  applied to the run's slice of the belief as a 1-D convolution;
* every other move — the mass that runs off the end of a piece into the pieces
  after it, through the junction (with the turn or heading change of that
  junction) and on up to the reach, a bend, a junction area's shortcut — is a
  **crossing**. Mass leaves a run only by its last state, so its sources'
  crossings are prefixes of one **exit tree** (the states beyond its end, by
  distance), stored once per run; each source keeps only its row of
  conditional codes, two bytes a crossing, and the same backwards for each
  state's entries (:mod:`mapfilter._road_kernel`). A step reads the rows
  within its odometry's cut-off.

The moves, their lengths and therefore every model's codes are exactly the
pairwise chain's: the reachable states and lengths come from the same search
(:func:`mapfilter.odometry._reachable`), a kernel offset is kept only where
*every* source of the run has that move with the run's length (float32, as the
chain stores it) and where every transition model gives it the same codes at
every source — anything else is a crossing. Lengths across a junction are not
multiples of one spacing (each road piece has its own, and the step over the
node is a chord), so crossings keep a code each rather than a shifted kernel.
The step is then the pairwise step up to the rounding of its sums (tested:
L1 ≤ 1e-9 after 40 steps; measured ≤ 1.3e-12).

It needs every transition model to have move codes (the discrete fast path):
a model scoring moves one by one in Python (``move_codes`` None) gets the
pairwise chain, as does the particle filter, which draws moves one by one.
States are taken in their own order: a run is consecutive state ids (as
:func:`maps.sampling.sample_locations` numbers them); a graph numbered in
another order still works, with shorter runs.
"""

from __future__ import annotations

import weakref
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mapfilter import _road_kernel as K
from mapfilter._road_kernel import RoadTables
from mapfilter.joint_codes import JointCodes
from maps.errors import DataError
from maps.location_graph import LocationGraph
from observation_models.base import Moves

#: moves per chunk while the representation is built (bounds the memory of the search and of the models' codes)
CHUNK_MOVES = 1 << 20
#: bytes of the along-road filter per state (the crossings' pointers by source and by target, the prior weight,
#: the sources' weights) and per crossing move (packed twice, and at the build's peak its target, length, joint
#: codes and the models' codes of a chunk); tests/test_filters_active.py checks the estimate stays above what
#: tracemalloc measures
ROAD_BYTES_PER_STATE = 40
ROAD_BYTES_PER_CROSSING = 40


@dataclass(frozen=True, eq=False)
class RoadMoves:
    """The moves of an odometry motion on one graph, grouped along the roads (geometry: no model codes yet).

    Attributes
    ----------
    run_start
        (R+1,) int64: run ``r`` is states ``run_start[r] .. run_start[r+1] - 1``.
    kern_ptr, kern_len
        Run ``r``'s kernel: ``kern_len[kern_ptr[r] + k]`` (float32) is the length of every move ``s → s + k``
        of the run, for ``k < K_r`` (``s + k`` within the run).
    cross_ptr, cross_dst, cross_len
        (N+1,) int64, (C,) int32, (C,) float32: every other move of each source.
    n_moves
        (N,) int32: moves of each source in all (the pairwise chain's row lengths).
    """

    run_start: np.ndarray
    kern_ptr: np.ndarray
    kern_len: np.ndarray
    cross_ptr: np.ndarray
    cross_dst: np.ndarray
    cross_len: np.ndarray
    n_moves: np.ndarray

    @property
    def n_states(self) -> int:
        return int(self.n_moves.shape[0])

    @property
    def n_runs(self) -> int:
        return int(self.run_start.shape[0] - 1)

    @property
    def n_crossing(self) -> int:
        return int(self.cross_dst.shape[0])

    @property
    def n_moves_total(self) -> int:
        return int(self.n_moves.sum())

    def kernel_sizes(self) -> np.ndarray:
        return np.diff(self.kern_ptr)

    @property
    def longest_m(self) -> float:
        """The longest path length of any move, metres (0 with no moves)."""
        lengths = [float(a.max()) for a in (self.kern_len, self.cross_len) if a.size]
        return max(lengths, default=0.0)


def runs_of(indptr: np.ndarray, indices: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """(R+1,) starts of the runs of a successor graph: maximal ranges of consecutive states ``s → s + 1`` where
    ``s + 1`` is the only successor of ``s``, ``s`` its only predecessor and the heading does not change."""
    n = heading.shape[0]
    out_deg = np.diff(indptr)
    in_deg = np.bincount(indices, minlength=n)
    s = np.arange(n - 1)
    first_succ = indices[np.minimum(indptr[:-2], max(indices.shape[0] - 1, 0))] if indices.size else np.zeros(0)
    same = (out_deg[:-1] == 1) & (first_succ == s + 1) & (in_deg[1:] == 1) & (heading[:-1] == heading[1:])
    return np.concatenate([[0], np.flatnonzero(~same) + 1, [n]]).astype(np.int64)


def build_road_moves(indptr: np.ndarray, indices: np.ndarray, graph: LocationGraph, max_distance_m: float,
                     reachable: Any) -> RoadMoves:
    """The along-road moves of the successor graph ``indptr, indices`` (the motion's: junction areas included).

    ``reachable`` is the pairwise search (:func:`mapfilter.odometry._reachable`),
    run here a chunk of runs at a time, so its pairs never exist all at once.
    """
    run_start = runs_of(indptr, indices, graph.heading)
    n_runs = run_start.shape[0] - 1
    ksizes, kerns, counts, dsts, lens = [], [], [], [], []
    n_moves = np.empty(graph.n_states, dtype=np.int32)
    for r0, r1 in _run_chunks(run_start, indptr, max_distance_m):
        sources = np.arange(run_start[r0], run_start[r1], dtype=np.int64)
        ptr, dst, length = reachable(indptr, indices, graph.xy, max_distance_m, sources)
        n_moves[sources] = np.diff(ptr)
        ks, kern, cnt, cd, cl = K.classify_runs(run_start, r0, r1, ptr, dst, length)
        del ptr, dst, length
        ksizes.append(ks), kerns.append(kern), counts.append(cnt), dsts.append(cd), lens.append(cl)
    ksize = np.concatenate(ksizes) if ksizes else np.zeros(n_runs, dtype=np.int64)
    count = np.concatenate(counts)
    return RoadMoves(run_start=run_start, kern_ptr=np.concatenate([[0], np.cumsum(ksize)]).astype(np.int64),
                     kern_len=np.concatenate(kerns), cross_ptr=np.concatenate([[0], np.cumsum(count)]).astype(np.int64),
                     cross_dst=np.concatenate(dsts).astype(np.int32), cross_len=np.concatenate(lens),
                     n_moves=n_moves)


def _run_chunks(run_start: np.ndarray, indptr: np.ndarray, max_distance_m: float) -> Iterator[tuple[int, int]]:
    """Ranges of runs whose sources' reachable pairs take about :data:`CHUNK_MOVES` (estimated from the first)."""
    n_runs = run_start.shape[0] - 1
    n = int(run_start[-1])
    # pairs per source grow with the reach; a first guess from a dense map's 19 per 30 m, at least 1
    per_source = max(1.0, 19.0 * (max_distance_m / 30.0) ** 1.5)
    per_chunk = max(1, int(CHUNK_MOVES / per_source))
    r0 = 0
    while r0 < n_runs:
        target = min(n, int(run_start[r0]) + per_chunk)
        r1 = int(np.searchsorted(run_start, target, side="left"))
        r1 = min(max(r1, r0 + 1), n_runs)
        yield r0, r1
        r0 = r1


# ============================================================================ codes: what the filter reads
@dataclass(frozen=True, eq=False)
class RoadSetup:
    """The along-road motion with the transition models' codes: the tables a step reads, and what they hold.

    Attributes
    ----------
    tables
        :class:`~mapfilter._road_kernel.RoadTables` for the kernels.
    n_codes
        Codes of each transition model (as the pairwise chain's :class:`~mapfilter._setup.TransitionSetup`).
    layout
        How each group's models are joined into one code (:class:`~mapfilter.joint_codes.JointCodes`).
    cond_sorted
        Conditional codes ascend along every kernel (a step may stop at the cut-off; crossings are sorted by code).
    n_moves, n_crossing, n_demoted
        All moves; the crossing ones; kernel moves the models' codes turned into crossings.
    longest_m
        The longest path length of any move, metres (:attr:`RoadMoves.longest_m`).
    """

    tables: RoadTables
    n_codes: list[int]
    layout: dict[str, JointCodes]
    cond_sorted: bool
    n_moves: int
    n_crossing: int
    n_demoted: int
    longest_m: float

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in self.tables if isinstance(a, np.ndarray)))

    @property
    def n_exceptions(self) -> int:
        """Crossings listed one by one (their source's or target's do not fit its run's tree), in both views."""
        return int(self.tables.x_exc.shape[0] + self.tables.e_exc.shape[0])

    def streamed(self) -> list[np.ndarray]:
        """The arrays a dense step at the full reach reads beside the belief and the likelihood: the run starts, each
        view's row pointers and codes, and the exceptions (the trees are a few entries per run, read from cache)."""
        t = self.tables
        return [t.run_start, t.x_row_ptr[0], t.x_codes, t.x_exc, t.e_row_ptr[0], t.e_codes, t.e_exc]


def codes_available(models: Sequence[Any], graph: LocationGraph) -> bool:
    """Whether every transition model has move codes (asked on one move of ``graph``)."""
    probe = Moves(graph, np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.float32))
    return all(m.move_codes(probe) is not None for m in models)


class SharedRoadSetups:
    """The along-road tables of the filters alive, by graph, motion and transition models' codes, so that filters
    on one graph share them instead of each building its own.

    A setup is found by the graph (the same object) and the keys of the motion
    (:meth:`~mapfilter.motion.MotionModel.road_key`) and of each transition
    model (:meth:`~observation_models.base.TransitionModel.move_codes_key`):
    equal keys promise the same moves and codes, so the tables are the very
    ones a build would make. A motion or model without a key (None: a user's,
    by default) gets its own tables. Setups are held by weak reference: they go
    with the last filter that uses them. The tables are read, never written, by
    every filter.
    """

    def __init__(self) -> None:
        self._held: dict[tuple[Any, ...], tuple[weakref.ref[LocationGraph], weakref.ref[RoadSetup]]] = {}

    @staticmethod
    def key(motion: Any, models: Sequence[Any], groups: dict[str, list[int]], max_joint: int
            ) -> tuple[Any, ...] | None:
        """The key of the tables of ``motion`` and ``models`` (None: not to be shared)."""
        owners = [(motion, "road_key"), *((m, "move_codes_key") for m in models)]
        parts = []
        for owner, method in owners:
            get = getattr(owner, method, None)
            part = get() if callable(get) else None
            try:
                hash(part)
            except TypeError:
                raise DataError(f"{type(owner).__name__}.{method}: expected a hashable key or None, "
                                f"got {type(part).__name__}") from None
            parts.append(part)
        if any(p is None for p in parts):
            return None
        return (*parts, tuple((g, tuple(ks)) for g, ks in sorted(groups.items())), int(max_joint))

    def get(self, graph: LocationGraph, key: tuple[Any, ...] | None) -> RoadSetup | None:
        """The setup held for ``graph`` and ``key``, or None."""
        held = self._held.get((id(graph), key)) if key is not None else None
        if held is None or held[0]() is not graph:
            return None
        return held[1]()

    def put(self, graph: LocationGraph, key: tuple[Any, ...] | None, setup: RoadSetup) -> None:
        """Hold ``setup`` for ``graph`` and ``key`` (while a filter holds it)."""
        if key is None:
            return
        full = (id(graph), key)

        def gone(ref: weakref.ref[Any], full: tuple[Any, ...] = full) -> None:
            held = self._held.get(full)
            if held is not None and ref in held:  # not a newer setup of the same key
                del self._held[full]

        self._held[full] = (weakref.ref(graph, gone), weakref.ref(setup, gone))

    def __len__(self) -> int:
        return sum(1 for g, s in self._held.values() if g() is not None and s() is not None)


#: the tables of every filter alive (:class:`SharedRoadSetups`)
SHARED_SETUPS = SharedRoadSetups()


def road_setup(graph: LocationGraph, road: RoadMoves, models: Sequence[Any], groups: dict[str, list[int]],
               max_joint: int) -> RoadSetup | None:
    """The tables of ``road`` for ``models``, or None when a group's joint codes would exceed ``max_joint`` or
    what the tables hold (:data:`~mapfilter._road_kernel.EV_LIMIT` evidence codes,
    :data:`~mapfilter._road_kernel.CODE_LIMIT` conditional ones).

    Codes are the models' own (``move_codes`` on the very moves the pairwise
    chain holds); joint codes per group (evidence, conditional) are formed as
    :class:`~mapfilter._setup.TransitionSetup` forms them: all combinations
    when they fit, else those the moves hold (:class:`~mapfilter.joint_codes.JointCodes`).
    """
    if graph.n_states >= K.STATE_LIMIT:  # an exception's packed crossing holds the far state in 30 bits
        return None
    # ---- pass 1: how many codes each model uses (the joint layout needs them all), then how they are joined
    n_codes = _code_counts(graph, road, models)
    layout = _layouts(graph, road, models, groups, n_codes, max_joint)
    if layout is None:
        return None

    def joint(moves: Moves) -> tuple[np.ndarray, np.ndarray]:
        per_model = [_checked_codes(m, moves) for m in models]
        ev, cond = (layout[g].encode([per_model[k] for k in groups[g]], len(moves)).astype(np.int32)
                    for g in ("evidence", "conditional"))
        return ev, cond

    # ---- pass 2: the kernels' codes, cut where a model's codes differ between the sources of a run
    ksize, rep_ev, rep_cond = _kernel_codes(graph, road, joint)
    # ---- kernel moves beyond a cut become crossings
    cross_ptr, cross_dst, cross_len = road.cross_ptr, road.cross_dst, road.cross_len
    cut = np.flatnonzero(ksize < road.kernel_sizes())
    n_demoted = 0
    if cut.size:
        cross_ptr, cross_dst, cross_len, n_demoted = _demote(road, ksize, cut)
    # ---- the kernels, cut, and shared by the runs with the same codes
    keep = np.concatenate([np.arange(road.kern_ptr[r], road.kern_ptr[r] + ksize[r]) for r in range(road.n_runs)]) \
        if cut.size else np.arange(road.kern_len.shape[0])
    run_kernel, kern_ptr, kern_ev, kern_cond = _shared_kernels(ksize, rep_ev[keep], rep_cond[keep])
    ascending = bool(np.all((np.diff(kern_cond.astype(np.int64)) >= 0) | _kernel_starts(kern_ptr)))
    run_start, n_moves, longest_m = road.run_start, road.n_moves, road.longest_m
    del keep, rep_ev, rep_cond
    # ---- crossing codes; the crossings by source (exits) and by target (entries) as trees and rows
    codes = _crossing_codes(graph, cross_ptr, cross_dst, cross_len, joint, layout["evidence"].size)
    if codes is None:
        return None  # a row holds each code in 16 bits (an exception packs them so): more codes, the pairwise chain
    c_ev, c_cond = codes
    tier_lo = K.tier_bounds(int(c_cond.max(initial=0)))
    exits = _view(run_start, cross_ptr, cross_dst, cross_len, c_ev, c_cond, tier_lo, bounded=False)
    n_crossing = int(c_cond.shape[0])
    del c_ev, c_cond, codes
    # the crossings by target, scattered (a stable counting sort: no permutation array), then, with the moves freed
    # (unless the caller holds them: the motion keeps them only by weak reference), their codes asked of the models
    # again, target by target: scattering the codes by source instead held them in both orders beside the moves
    # and the exits (the build's peak: 30 MiB more at 10⁶ states, measured with tracemalloc; asking again took
    # 0.1-0.3 s there, within the setup's spread in bench_memory)
    entry_ptr, e_src, e_len = K.by_target(cross_ptr, cross_dst, cross_len)
    del road, cross_len, cross_ptr, cross_dst
    codes = _crossing_codes(graph, entry_ptr, e_src, e_len, joint, layout["evidence"].size, by_target=True)
    if codes is None:  # pragma: no cover - the same moves as above, whose codes fit
        return None
    e_ev, e_cond = codes
    del codes
    entries = _view(run_start, entry_ptr, e_src, e_len, e_ev, e_cond, tier_lo, bounded=True)
    del e_src, e_len, e_ev, e_cond
    lengths = np.diff(run_start)
    tables = K.road_tables(run_start=run_start, run_kernel=run_kernel, kern_ptr=kern_ptr, kern_ev=kern_ev,
                           kern_cond=kern_cond, tier_lo=tier_lo, exits=exits, entries=entries,
                           inv_count=1.0 / np.maximum(n_moves, 1).astype(np.float64),
                           max_kernel=int(ksize.max(initial=0)), max_run=int(lengths.max(initial=0)))
    return RoadSetup(tables=tables, n_codes=n_codes, layout=layout, cond_sorted=ascending, n_moves=int(n_moves.sum()),
                     n_crossing=n_crossing, n_demoted=n_demoted, longest_m=longest_m)


def _layouts(graph: LocationGraph, road: RoadMoves, models: Sequence[Any], groups: dict[str, list[int]],
             n_codes: list[int], max_joint: int) -> dict[str, JointCodes] | None:
    """How each group's codes are joined (all combinations, else those the moves hold), or None where they do not
    fit the tables. A function of its own: the moves' iterator it may leave unread holds ``road``, which the
    caller frees before its peak."""
    limits = {"evidence": min(max_joint, K.EV_LIMIT), "conditional": min(max_joint, K.CODE_LIMIT)}
    layout: dict[str, JointCodes] = {}
    for g, ks in groups.items():
        per_group = ([_checked_codes(models[k], moves) for k in ks] for moves in _all_moves(graph, road))
        found = JointCodes.of_moves([n_codes[k] for k in ks], per_group, limits[g])
        if found is None:
            return None
        layout[g] = found
    return layout


def _code_counts(graph: LocationGraph, road: RoadMoves, models: Sequence[Any]) -> list[int]:
    """How many codes each model uses on the moves of ``road`` (its largest code + 1, at least 1)."""
    n_codes = [1] * len(models)
    for moves in _all_moves(graph, road):
        for k, m in enumerate(models):
            c = _checked_codes(m, moves)
            if c.size:
                n_codes[k] = max(n_codes[k], int(c.max()) + 1)
    return n_codes


def _kernel_codes(graph: LocationGraph, road: RoadMoves, joint: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kernel size of each run, cut where a model's codes differ between its sources; the codes at each offset)."""
    ksize = road.kernel_sizes().copy()
    rep_ev = np.full(road.kern_len.shape[0], -1, dtype=np.int32)
    rep_cond = np.zeros(road.kern_len.shape[0], dtype=np.int32)
    for r0, r1 in _kernel_chunks(road):
        src, dst, run, off = K.kernel_moves(road.run_start, road.kern_ptr, r0, r1)
        ev, cond = joint(Moves(graph, src, dst, road.kern_len[road.kern_ptr[run] + off]))
        K.first_mismatch(run, off, ev, cond, road.kern_ptr, rep_ev, rep_cond, ksize)
    return ksize, rep_ev, rep_cond


def _view(run_start: np.ndarray, own_ptr: np.ndarray, other: np.ndarray, length: np.ndarray, ev: np.ndarray,
          cond: np.ndarray, tier_lo: np.ndarray, bounded: bool) -> K.Crossings:
    """One view of the crossings (by owner: CSR ``own_ptr``) as trees and rows, the rows cut in tiers;
    ``bounded``: each row within its run's first (:func:`~mapfilter._road_kernel.compact_crossings`)."""
    parts = K.compact_crossings(run_start, own_ptr, other, length, ev, cond, bounded)
    view = K.Crossings(*parts)
    if tier_lo.shape[0] == 1:  # one tier (every code below the first bound): the rows as they are, not a copy
        return view._replace(row_ptr=view.row_ptr.reshape(1, -1))
    row_ptr, codes = K.tier_rows(view.row_ptr, view.codes, tier_lo)
    return view._replace(row_ptr=row_ptr, codes=codes)


def _shared_kernels(ksize: np.ndarray, kern_ev: np.ndarray, kern_cond: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The distinct kernels of the runs (same size, same codes): (kernel of each run, their CSR pointers, codes)."""
    n_runs = ksize.shape[0]
    width = int(ksize.max(initial=0))
    if n_runs == 0:
        return np.zeros(0, np.int32), np.zeros(1, np.int64), np.zeros(0, np.int32), np.zeros(0, np.int32)
    ptr = np.concatenate([[0], np.cumsum(ksize)]).astype(np.int64)
    table = np.full((n_runs, 2 * width + 1), -1, dtype=np.int64)
    table[:, 0] = ksize
    col = np.arange(int(ptr[-1])) - np.repeat(ptr[:-1], ksize)
    row = np.repeat(np.arange(n_runs), ksize)
    table[row, 1 + col] = kern_ev
    table[row, 1 + width + col] = kern_cond
    unique, run_kernel = np.unique(table, axis=0, return_inverse=True)
    sizes = unique[:, 0]
    uptr = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    ucol = np.arange(int(uptr[-1])) - np.repeat(uptr[:-1], sizes)
    urow = np.repeat(np.arange(unique.shape[0]), sizes)
    return (run_kernel.reshape(-1).astype(np.int32), uptr, unique[urow, 1 + ucol].astype(np.int32),
            unique[urow, 1 + width + ucol].astype(np.int32))


def _kernel_starts(kern_ptr: np.ndarray) -> np.ndarray:
    """(ΣK - 1,) True where entry ``i + 1`` of the kernel arrays starts a new run's kernel."""
    total = int(kern_ptr[-1])
    starts = np.zeros(max(total - 1, 0), dtype=bool)
    inner = kern_ptr[1:-1]
    inner = inner[(inner > 0) & (inner < total)]
    starts[inner - 1] = True
    return starts


def _checked_codes(model: Any, moves: Moves) -> np.ndarray:
    c = model.move_codes(moves)
    if c is None:
        raise DataError(f"{type(model).__name__}.move_codes: returned None on the along-road moves "
                        "(a model has codes for every move or for none)")
    c = np.asarray(c)
    if c.shape != (len(moves),) or c.dtype.kind not in "iu" or (c.size and c.min() < 0):
        raise DataError(f"{type(model).__name__}.move_codes: expected {len(moves)} non-negative integers, "
                        f"got {c.dtype} {c.shape}")
    return c.astype(np.int64, copy=False)


def _kernel_chunks(road: RoadMoves) -> Iterator[tuple[int, int]]:
    """Ranges of runs with about :data:`CHUNK_MOVES` kernel moves."""
    sizes = road.kernel_sizes()
    lengths = np.diff(road.run_start)
    per_run = np.minimum(sizes, lengths) * lengths  # an upper bound of each run's kernel moves
    ends = np.cumsum(per_run)
    r0 = 0
    while r0 < road.n_runs:
        base = ends[r0 - 1] if r0 else 0
        r1 = int(np.searchsorted(ends, base + CHUNK_MOVES, side="right"))
        r1 = min(max(r1, r0 + 1), road.n_runs)
        yield r0, r1
        r0 = r1


def _all_moves(graph: LocationGraph, road: RoadMoves) -> Iterator[Moves]:
    """Every move of ``road`` (kernel moves, then crossings), a chunk at a time."""
    for r0, r1 in _kernel_chunks(road):
        src, dst, run, off = K.kernel_moves(road.run_start, road.kern_ptr, r0, r1)
        yield Moves(graph, src, dst, road.kern_len[road.kern_ptr[run] + off])
    for s0, s1 in _source_chunks(road.cross_ptr):
        if road.cross_ptr[s1] > road.cross_ptr[s0]:
            yield _crossings_of(graph, road.cross_ptr, road.cross_dst, road.cross_len, s0, s1)


def _source_chunks(cross_ptr: np.ndarray) -> Iterator[tuple[int, int]]:
    """Ranges of owners ``s0 .. s1-1`` (CSR ``cross_ptr``: sources or targets) with about :data:`CHUNK_MOVES`
    crossings (at least one owner each)."""
    n = cross_ptr.shape[0] - 1
    s0 = 0
    while s0 < n:
        s1 = int(np.searchsorted(cross_ptr, cross_ptr[s0] + CHUNK_MOVES, side="right")) - 1
        s1 = min(max(s1, s0 + 1), n)
        yield s0, s1
        s0 = s1


def _crossings_of(graph: LocationGraph, own_ptr: np.ndarray, other: np.ndarray, length: np.ndarray,
                  s0: int, s1: int, by_target: bool = False) -> Moves:
    """The crossings of owners ``s0 .. s1-1`` (CSR ``own_ptr``; their sources, else their targets) as moves."""
    lo, hi = int(own_ptr[s0]), int(own_ptr[s1])
    owner = np.repeat(np.arange(s0, s1, dtype=np.int64), np.diff(own_ptr[s0:s1 + 1]))
    far = other[lo:hi].astype(np.int64)
    return Moves(graph, far, owner, length[lo:hi]) if by_target else Moves(graph, owner, far, length[lo:hi])


def _crossing_codes(graph: LocationGraph, own_ptr: np.ndarray, other: np.ndarray, length: np.ndarray,
                    joint: Any, n_ev: int, by_target: bool = False) -> tuple[np.ndarray, np.ndarray] | None:
    """(evidence, conditional) joint codes of every crossing listed by owner (its source, else its target), the
    conditional ones uint16 (what the rows hold), the evidence ones too where they fit, or None where a code
    reaches :data:`~mapfilter._road_kernel.EV_LIMIT` or :data:`~mapfilter._road_kernel.CODE_LIMIT`."""
    c_ev = np.empty(other.shape[0], dtype=np.uint16 if n_ev <= 1 << 16 else np.uint32)
    c_cond = np.empty(other.shape[0], dtype=np.uint16)
    for s0, s1 in _source_chunks(own_ptr):
        lo, hi = int(own_ptr[s0]), int(own_ptr[s1])
        if hi == lo:
            continue
        ev, cond = joint(_crossings_of(graph, own_ptr, other, length, s0, s1, by_target))
        if int(ev.max(initial=0)) >= K.EV_LIMIT or int(cond.max(initial=0)) >= K.CODE_LIMIT:
            return None
        c_ev[lo:hi], c_cond[lo:hi] = ev, cond
    return c_ev, c_cond


def _demote(road: RoadMoves, ksize: np.ndarray, cut: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The crossings with the kernel moves of runs ``cut`` at offsets from ``ksize[r]`` on added (by source)."""
    src, dst, lens = [], [], []
    for r in cut:
        lo, hi = int(road.run_start[r]), int(road.run_start[r + 1])
        old = int(road.kern_ptr[r + 1] - road.kern_ptr[r])
        for s in range(lo, hi):
            ks = np.arange(ksize[r], min(old, hi - s))
            src.append(np.full(ks.size, s, dtype=np.int64))
            dst.append(s + ks)
            lens.append(road.kern_len[road.kern_ptr[r] + ks])
    extra_src, extra_dst, extra_len = np.concatenate(src), np.concatenate(dst), np.concatenate(lens)
    old_src = np.repeat(np.arange(road.n_states, dtype=np.int64), np.diff(road.cross_ptr))
    all_src = np.concatenate([old_src, extra_src])
    order = np.argsort(all_src, kind="stable")
    dst = np.concatenate([road.cross_dst.astype(np.int64), extra_dst])[order].astype(np.int32)
    lens = np.concatenate([road.cross_len, extra_len.astype(np.float32)])[order]
    counts = np.bincount(all_src, minlength=road.n_states)
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), dst, lens, int(extra_src.size)
