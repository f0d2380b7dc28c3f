"""The thesis's route matcher: a route database indexed by BK-trees, grown dynamically.

Algorithm (Panphattarasap, PhD thesis, ch. 5–6)
-----------------------------------------------
* **Route descriptor**: the BSD bits of the L locations of a route packed into
  one integer (4 bits per location, location ``i`` in bits ``4i .. 4i+3``), so
  the Hamming distance between two descriptors is the summed per-location
  Hamming distance of the exhaustive search.
* **Turn pattern**: the L-1 turn codes of a route; candidates must match the
  observed pattern *exactly*, so the database is grouped by pattern.
* **Route database**: every non-revisiting route of length 1 … ``db_length``
  (15) on the map, stored as a prefix trie (parent index + last state per
  route) with its descriptor and turn-pattern key. Each (length, pattern)
  group gets a :class:`~mapfilter.bktree.BKTree`, built lazily on its first query.
* **Dynamic database**: while the route is at most ``db_length`` long the
  whole database of that length is searched (BK-tree k-nearest); after that
  only the ``top_k`` (20) best candidates are extended by their successors.
* **Bootstrapping**: the matcher is *localised* once the best routes of
  successive steps overlap by at least ``overlap`` (80 %) for ``hold`` (5)
  successive steps (:func:`route_overlap`, :func:`first_bootstrapped`).
* **Tracking**: once localised the candidates are ranked by their cost over
  the last ``window`` observations only, so old errors stop mattering.

If every candidate dies (no successor matches the observed turn), the matcher
re-bootstraps from the database with the last ``db_length`` observations.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapfilter.bktree import BKTree
from maps.descriptors import N_BSD_BITS, bsd_codes, check_bsd, pack_route
from maps.errors import DataError
from maps.location_graph import LocationGraph
from maps.turns import DEFAULT_THRESHOLD_DEG, check_turn_mode, edge_turns

SEED_DATABASE_ROUTES = 40_000_000  # the seed's London database: 40 × 10⁶ routes of 40 locations
SEED_DATABASE_BYTES = 800 * 1024**2  # ≈ 800 MB raw


# ------------------------------------------------------------------ bootstrapping
def route_overlap(prev: np.ndarray, cur: np.ndarray, window: int = 15) -> float:
    """Share of the last ``window`` known states of ``prev`` that are on ``cur`` (-1 entries ignored)."""
    p = np.asarray(prev)
    p = p[p >= 0][-window:]
    if p.size == 0:
        return 0.0
    c = np.asarray(cur)
    return float(np.isin(p, c[c >= 0]).mean())


def first_bootstrapped(consistent: np.ndarray, hold: int = 5) -> int:
    """First step index at which ``consistent`` has held for ``hold`` successive steps (-1 if never).

    ``consistent[m]`` says whether step m agrees with step m-1 (``consistent[0]`` is False).
    """
    run = 0
    for m, ok in enumerate(np.asarray(consistent, dtype=bool)):
        run = run + 1 if ok else 0
        if run >= hold:
            return m
    return -1


# ------------------------------------------------------------------ database
@dataclass
class RouteDatabase:
    """All non-revisiting routes of length 1 … ``max_length`` as a prefix trie.

    Attributes
    ----------
    parent
        ``parent[L-1]`` (n_L,) int32: index of each length-L route's prefix among the
        length-(L-1) routes (-1 for L = 1).
    last
        ``last[L-1]`` (n_L,) int32: last state of each route.
    desc
        ``desc[L-1]`` (n_L,) uint64 route descriptors.
    pattern
        ``pattern[L-1]`` (n_L,) int64 turn-pattern keys (base-3 digits of the codes).
    """

    parent: list[np.ndarray]
    last: list[np.ndarray]
    desc: list[np.ndarray]
    pattern: list[np.ndarray]
    turn_mode: str
    _trees: dict[tuple[int, int], tuple[BKTree, np.ndarray]] = field(default_factory=dict, repr=False)

    @property
    def max_length(self) -> int:
        return len(self.last)

    @property
    def n_routes(self) -> int:
        """Routes stored, all lengths together."""
        return int(sum(a.shape[0] for a in self.last))

    @property
    def nbytes(self) -> int:
        """Bytes of the stored arrays (trie, descriptors, pattern keys)."""
        return int(sum(a.nbytes for arrs in (self.parent, self.last, self.desc, self.pattern) for a in arrs))

    @property
    def raw_nbytes(self) -> int:
        """Bytes the same routes would take stored flat, one int32 per location (the seed's layout)."""
        return int(sum(4 * (i + 1) * a.shape[0] for i, a in enumerate(self.last)))

    def routes(self, length: int, idx: np.ndarray) -> np.ndarray:
        """(len(idx), length) states of the given routes of ``length``."""
        idx = np.asarray(idx, dtype=np.int64)
        out = np.empty((idx.shape[0], length), dtype=np.int32)
        for pos in range(length - 1, -1, -1):
            out[:, pos] = self.last[pos][idx]
            idx = self.parent[pos][idx]
        return out

    def group(self, length: int, key: int) -> tuple[BKTree, np.ndarray]:
        """BK-tree of the routes of ``length`` with pattern ``key`` (ids index the returned array)."""
        cache_key = (length, key)
        if cache_key not in self._trees:
            ids = np.flatnonzero(self.pattern[length - 1] == key)
            desc = self.desc[length - 1][ids].tolist()
            self._trees[cache_key] = (BKTree(zip(desc, range(len(desc)))), ids)
        return self._trees[cache_key]

    def scan(self, length: int, key: int, query: int, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Exhaustive numpy alternative to the BK-tree: (route ids, distances) of the k nearest."""
        ids = np.flatnonzero(self.pattern[length - 1] == key)
        d = np.bitwise_count(self.desc[length - 1][ids] ^ np.uint64(query)).astype(np.int64)
        order = np.argsort(d, kind="stable")[:k]
        return ids[order], d[order]


def build_route_database(graph: LocationGraph, max_length: int = 15, turn_mode: str = "lr",
                         turn_threshold: float = DEFAULT_THRESHOLD_DEG) -> RouteDatabase:
    """Enumerate every non-revisiting route of up to ``max_length`` states (vectorised, level by level).

    A route never visits a state twice (the revisit rule of the exhaustive search).
    """
    if not 1 <= max_length <= 64 // N_BSD_BITS:
        raise DataError(f"db_length: expected 1 … {64 // N_BSD_BITS} (descriptors are 64-bit), got {max_length}")
    check_turn_mode(turn_mode, "turns")
    ip, ix = graph.succ_indptr, graph.succ_indices
    codes = (np.zeros(graph.n_edges, dtype=np.int64) if turn_mode == "none" else
             edge_turns(graph.heading, graph.edge_sources(), ix, turn_mode, turn_threshold).astype(np.int64))
    nib = bsd_codes(graph.bsd, "map bits").astype(np.uint64)
    n = graph.n_states
    full = np.arange(n, dtype=np.int32)[:, None]
    parent = [np.full(n, -1, dtype=np.int32)]
    last = [full[:, 0].copy()]
    desc = [nib.copy()]
    pattern = [np.zeros(n, dtype=np.int64)]
    for length in range(2, max_length + 1):
        tail = full[:, -1]
        deg = ip[tail + 1] - ip[tail]
        rep = np.repeat(np.arange(full.shape[0]), deg)
        # edge ids: ip[tail[r]] + j for j < deg[r]
        first = np.repeat(ip[tail] - np.concatenate([[0], np.cumsum(deg)[:-1]]), deg)
        edge = first + np.arange(rep.shape[0])
        nxt = ix[edge]
        keep = ~(full[rep] == nxt[:, None]).any(axis=1)
        rep, edge, nxt = rep[keep], edge[keep], nxt[keep]
        full = np.concatenate([full[rep], nxt[:, None]], axis=1)
        parent.append(rep.astype(np.int32))
        last.append(nxt.astype(np.int32))
        desc.append(desc[-1][rep] | (nib[nxt] << np.uint64(N_BSD_BITS * (length - 1))))
        pattern.append(pattern[-1][rep] * 3 + codes[edge])
        if full.shape[0] == 0:
            raise DataError(f"{graph.name}: no route of {length} states without revisits")
    return RouteDatabase(parent=parent, last=last, desc=desc, pattern=pattern, turn_mode=turn_mode)


# ------------------------------------------------------------------ matcher
@dataclass(frozen=True)
class ThesisResult:
    """Result of matching one route.

    Attributes
    ----------
    best_routes
        (L, L) int32; ``best_routes[m, :m+1]`` the best route after m+1 observations
        (-1 where a re-bootstrapped route does not reach back that far).
    best_cost
        (L,) cost of the best route (over the tracking window once localised).
    localised_step
        Step index at which the bootstrapping criterion fired (-1 if never).
    n_rebootstraps
        Times every candidate died and the matcher restarted from the database.
    """

    best_routes: np.ndarray
    best_cost: np.ndarray
    localised_step: int
    n_rebootstraps: int

    @property
    def estimates(self) -> np.ndarray:
        steps = np.arange(self.best_routes.shape[0])
        return self.best_routes[steps, steps]


class ThesisMatcher:
    """The thesis matcher (see the module docstring).

    Parameters
    ----------
    graph
        The location graph (map BSDs in ``graph.bsd``).
    turn_mode
        ``"none"``, ``"binary"`` or ``"lr"``; observed turns must then match exactly.
    turn_threshold
        Degrees; a turn is ``|Δheading| > turn_threshold``.
    db_length
        Length of the full route database (15).
    top_k
        Candidates kept and extended once the route is longer than ``db_length`` (20).
    overlap, hold
        Bootstrapping: best routes overlap ≥ ``overlap`` for ``hold`` successive steps.
    window
        Observations the ranking looks back over once localised, and the overlap window.
    index
        ``"bktree"`` (the thesis) or ``"scan"`` (exhaustive numpy popcount; same answers).

    Examples
    --------
    >>> from maps.synthetic import synthetic_city
    >>> g = synthetic_city(seed=0)
    >>> m = ThesisMatcher(g, turn_mode="none", db_length=4)
    >>> m.match(g.bsd[[0, *g.successors(0)[:1]]]).best_routes.shape
    (2, 2)
    """

    def __init__(self, graph: LocationGraph, turn_mode: str = "lr", turn_threshold: float = DEFAULT_THRESHOLD_DEG,
                 db_length: int = 15, top_k: int = 20, overlap: float = 0.8, hold: int = 5, window: int = 15,
                 index: str = "bktree") -> None:
        if top_k < 1 or hold < 1 or window < 1:
            raise DataError("top_k, hold and window must be >= 1")
        if not 0.0 < overlap <= 1.0:
            raise DataError(f"overlap: expected a share in (0, 1], got {overlap}")
        if index not in ("bktree", "scan"):
            raise DataError(f"index: expected 'bktree' or 'scan', got {index!r}")
        self.graph = graph
        self.turn_mode = turn_mode
        self.turn_threshold = float(turn_threshold)
        self.top_k, self.overlap, self.hold, self.window, self.index = top_k, overlap, hold, window, index
        self.db = build_route_database(graph, db_length, turn_mode, turn_threshold)
        self._edge_code = (np.zeros(graph.n_edges, dtype=np.int64) if turn_mode == "none" else
                           edge_turns(graph.heading, graph.edge_sources(), graph.succ_indices, turn_mode,
                                      turn_threshold).astype(np.int64))

    # -------------------------------------------------------------- database query
    def _query(self, obs: np.ndarray, turns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Top-k database routes of length len(obs) for these observations: (routes (k, L), step costs (k, L))."""
        length = obs.shape[0]
        key = 0
        for c in turns[: length - 1].tolist():
            key = key * 3 + int(c)
        query = pack_route(obs)
        if self.index == "bktree":
            tree, ids = self.db.group(length, key)
            hits = tree.nearest(query, self.top_k)
            idx = ids[np.array([i for _, i in hits], dtype=np.int64)]
        else:
            idx, _ = self.db.scan(length, key, query, self.top_k)
        routes = self.db.routes(length, idx)
        return routes, (self.graph.bsd[routes] != obs[None]).sum(axis=2).astype(np.int64)

    def _extend(self, routes: np.ndarray, costs: np.ndarray, obs_bits: np.ndarray,
                turn: int) -> tuple[np.ndarray, np.ndarray]:
        """Every non-revisiting successor of each candidate whose turn equals ``turn``."""
        g = self.graph
        new_r, new_c = [], []
        for route, cost in zip(routes, costs):
            s = int(route[-1])
            lo, hi = int(g.succ_indptr[s]), int(g.succ_indptr[s + 1])
            for e in range(lo, hi):
                t = int(g.succ_indices[e])
                if self._edge_code[e] != turn or t in route:
                    continue
                new_r.append(np.append(route, t))
                new_c.append(np.append(cost, int((g.bsd[t] != obs_bits).sum())))
        if not new_r:
            return routes[:0], costs[:0]
        return np.stack(new_r).astype(np.int32), np.stack(new_c)

    # ---------------------------------------------------------------- match
    def match(self, observed_bits: np.ndarray, turns: np.ndarray | None = None) -> ThesisResult:
        """Match one route of observed bits (L, 4) with observed turn codes (L-1,)."""
        obs = check_bsd(observed_bits, "observations")
        if obs.ndim != 2:
            raise DataError(f"observations: expected shape (L, 4), got {obs.shape}")
        n_steps = obs.shape[0]
        if self.turn_mode == "none":
            tcodes = np.zeros(max(n_steps - 1, 0), dtype=np.int64)
        else:
            if turns is None or np.shape(turns) != (n_steps - 1,):
                raise DataError(f"turns: expected {n_steps - 1} codes for {n_steps} observations")
            tcodes = np.asarray(turns, dtype=np.int64)
        db_len = self.db.max_length
        best = np.full((n_steps, n_steps), -1, dtype=np.int32)
        best_cost = np.zeros(n_steps, dtype=np.int64)
        routes = np.zeros((0, 0), dtype=np.int32)
        costs = np.zeros((0, 0), dtype=np.int64)
        run, localised, rebootstraps = 0, -1, 0
        prev_best: np.ndarray | None = None
        prev_cost = np.zeros(0, dtype=np.int64)
        for m in range(n_steps):
            length = m + 1
            if length <= db_len:
                routes, costs = self._query(obs[:length], tcodes)
            else:
                routes, costs = self._extend(routes, costs, obs[m], int(tcodes[m - 1]))
                if routes.shape[0] == 0:  # every candidate died: restart from the database
                    rebootstraps += 1
                    sub, sub_c = self._query(obs[length - db_len:length], tcodes[length - db_len:length - 1])
                    routes = np.concatenate([np.full((sub.shape[0], length - db_len), -1, np.int32), sub], 1)
                    costs = np.concatenate([np.zeros((sub.shape[0], length - db_len), np.int64), sub_c], 1)
            if length <= db_len and prev_best is not None and prev_best.shape[0] == length - 1:
                # Ties: the extensions of the previous best route come first, so an
                # equally good but unrelated route does not break the bootstrapping run.
                ext, ext_c = self._extend(prev_best[None], prev_cost[None], obs[m], int(tcodes[m - 1]))
                if ext.shape[0]:
                    routes, costs = np.concatenate([ext, routes]), np.concatenate([ext_c, costs])
                    _, first = np.unique(routes, axis=0, return_index=True)
                    keep = np.sort(first)
                    routes, costs = routes[keep], costs[keep]
            if routes.shape[0] == 0:
                prev_best, run = None, 0
                continue
            rank_cost = costs[:, -self.window:].sum(axis=1) if localised >= 0 else costs.sum(axis=1)
            order = np.argsort(rank_cost, kind="stable")[: self.top_k]
            routes, costs = routes[order], costs[order]
            best[m, :length] = routes[0]
            best_cost[m] = rank_cost[order[0]]
            if prev_best is not None and route_overlap(prev_best, routes[0], self.window) >= self.overlap:
                run += 1
            else:
                run = 0
            if localised < 0 and run >= self.hold:
                localised = m
            prev_best, prev_cost = routes[0], costs[0]
        return ThesisResult(best_routes=best, best_cost=best_cost, localised_step=localised,
                            n_rebootstraps=rebootstraps)

    def memory_report(self) -> dict[str, float]:
        """Route-database size against the seed's (40 × 10⁶ routes ≈ 800 MB)."""
        db = self.db
        return {"db_routes": db.n_routes, "db_length": db.max_length, "db_mbytes": round(db.nbytes / 2**20, 3),
                "db_raw_mbytes": round(db.raw_nbytes / 2**20, 3),
                "seed_db_routes": SEED_DATABASE_ROUTES, "seed_db_mbytes": SEED_DATABASE_BYTES / 2**20,
                "share_of_seed_memory": round(db.nbytes / SEED_DATABASE_BYTES, 6)}
