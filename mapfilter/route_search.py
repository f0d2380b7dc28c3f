"""Exhaustive route search: the published StreetLearn matcher and its embedding twin.

:class:`HammingRouteMatcher` is the baseline of the benchmark: every location
starts a candidate route, each observation adds the Hamming distance between
the observed BSD and each candidate's map BSD, candidates are kept sorted by
accumulated distance and extended to every successor not already on them.
With turns, only candidates whose turn equals the observed turn survive. Ties
are broken as the published MATLAB code breaks them (a stable sort over the
candidates in extension order), so rankings are reproduced exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapfilter._route_search_kernel import edge_cycle_lengths, route_search, route_search_batch
from maps.descriptors import bsd_codes, check_bsd, hamming_costs, hamming_table
from maps.errors import DataError
from maps.location_graph import LocationGraph
from maps.turns import PUBLISHED_THRESHOLD_DEG, TURN_MODES, check_turn_mode


@dataclass(frozen=True)
class RouteSearchResult:
    """Result of one route search.

    Attributes
    ----------
    top_routes
        (L, k, L) int32; ``top_routes[m, j, :m + 1]`` is the j-th best route after
        ``m + 1`` observations (-1 where fewer than j + 1 candidates survived).
    top_cost
        (L, k) accumulated cost of those routes.
    n_candidates
        (L,) number of candidates kept after each observation.
    """

    top_routes: np.ndarray
    top_cost: np.ndarray
    n_candidates: np.ndarray

    def best_route(self, step: int) -> np.ndarray:
        """The best route after ``step + 1`` observations (empty if none survived)."""
        route = self.top_routes[step, 0, : step + 1]
        return route if route[0] >= 0 else route[:0]

    @property
    def estimates(self) -> np.ndarray:
        """(L,) estimated current state after each observation (-1 if none)."""
        steps = np.arange(self.top_routes.shape[0])
        return self.top_routes[steps, 0, steps]


def _check_turns(turns: np.ndarray | None, mode: str, n_steps: int) -> tuple[int, np.ndarray]:
    code = TURN_MODES.index(check_turn_mode(mode, "turns"))
    if code == 0:
        return 0, np.zeros(max(n_steps - 1, 0), dtype=np.int64)
    if turns is None:
        raise DataError(f"turns: mode {mode!r} needs the observed turn codes")
    arr = np.asarray(turns).astype(np.int64).ravel()
    if arr.shape[0] != n_steps - 1:
        raise DataError(f"turns: expected {n_steps - 1} codes for {n_steps} observations, got {arr.shape[0]}")
    return code, arr


class RouteSearchMatcher:
    """Exhaustive candidate-route search over a per-step cost.

    Parameters
    ----------
    graph
        The location graph.
    turn_threshold
        Degrees; a turn is ``|Δheading| > turn_threshold`` (published: 30).
    cull_percent
        Percentage of candidates kept per step (100 = no culling, as published).
    min_candidates
        Culling applies only above this many candidates (published: 100).
    top_k
        Number of best routes reported per step.
    """

    def __init__(self, graph: LocationGraph, turn_threshold: float = PUBLISHED_THRESHOLD_DEG,
                 cull_percent: float = 100.0, min_candidates: int = 100, top_k: int = 5) -> None:
        if not 0 < cull_percent <= 100:
            raise DataError(f"cull_percent: expected a percentage in (0, 100], got {cull_percent}")
        if min_candidates < 0 or top_k < 1:
            raise DataError("min_candidates must be >= 0 and top_k >= 1")
        self.graph = graph
        self.turn_threshold = float(turn_threshold)
        self.cull_percent = float(cull_percent)
        self.min_candidates = int(min_candidates)
        self.top_k = int(top_k)
        self._edge_cycle = np.zeros(0, dtype=np.int32)
        self._edge_cycle_cap = -1

    def edge_cycles(self, n_steps: int) -> np.ndarray:
        """Shortest cycle through each edge, computed once per graph up to ``n_steps`` edges."""
        if self._edge_cycle_cap < n_steps:
            g = self.graph
            self._edge_cycle = edge_cycle_lengths(g.succ_indptr, g.succ_indices, n_steps)
            self._edge_cycle_cap = n_steps
        return self._edge_cycle

    def search_costs(self, costs: np.ndarray, turns: np.ndarray | None = None, turn_mode: str = "none",
                     integral: bool = False) -> RouteSearchResult:
        """Search with an explicit (L, N) cost matrix (cost of step m at each state)."""
        costs = np.ascontiguousarray(costs, dtype=np.float64)
        if costs.ndim != 2 or costs.shape[1] != self.graph.n_states:
            raise DataError(f"costs: expected shape (L, {self.graph.n_states}), got {costs.shape}")
        if not np.all(np.isfinite(costs)):
            raise DataError("costs: contain NaN or inf")
        mode, turn_codes = _check_turns(turns, turn_mode, costs.shape[0])
        g = self.graph
        top, cost, n_cand = route_search(g.succ_indptr, g.succ_indices, self.edge_cycles(costs.shape[0]),
                                         g.heading, costs, turn_codes, mode,
                                         self.turn_threshold, np.full(costs.shape[0], self.cull_percent),
                                         self.min_candidates, integral, self.top_k)
        return RouteSearchResult(top_routes=top, top_cost=cost, n_candidates=n_cand)


class HammingRouteMatcher(RouteSearchMatcher):
    """The published exhaustive route search with Hamming cost on BSD bits.

    Examples
    --------
    >>> from maps.synthetic import synthetic_city
    >>> g = synthetic_city(seed=0)
    >>> route = [0, *g.successors(0)[:1]]
    >>> res = HammingRouteMatcher(g).search(g.bsd[route])
    >>> res.n_candidates.shape
    (2,)
    """

    def search(self, observed_bits: np.ndarray, turns: np.ndarray | None = None,
               turn_mode: str = "none") -> RouteSearchResult:
        """Search one route of observed bits (L, 4), optionally with observed turn codes (L-1,)."""
        obs = check_bsd(observed_bits, "observations")
        if obs.ndim != 2:
            raise DataError(f"observations: expected shape (L, 4), got {obs.shape}")
        return self.search_costs(hamming_costs(self.graph.bsd, obs), turns, turn_mode, integral=True)

    def search_many(self, observed_bits: np.ndarray, turns: np.ndarray | None = None,
                    turn_mode: str = "none", progress: bool = True,
                    chunk: int = 50) -> tuple[np.ndarray, np.ndarray]:
        """Search many routes in parallel (numba ``prange``).

        Parameters
        ----------
        observed_bits
            (R, L, 4) observed bits.
        turns
            (R, L-1) observed turn codes (needed unless ``turn_mode == "none"``).
        progress
            Show a progress bar (routes are searched ``chunk`` at a time).

        Returns
        -------
        best_routes : (R, L, L) int32, ``best_routes[r, m, :m+1]`` the best route after m + 1 steps.
        n_candidates : (R, L) candidates kept per step.
        """
        obs = check_bsd(observed_bits, "observations")
        if obs.ndim != 3:
            raise DataError(f"observations: expected shape (R, L, 4), got {obs.shape}")
        n_routes, n_steps, _ = obs.shape
        if TURN_MODES.index(check_turn_mode(turn_mode, "turns")):
            if turns is None or np.shape(turns) != (n_routes, n_steps - 1):
                raise DataError(f"turns: expected shape {(n_routes, n_steps - 1)}, got "
                                f"{None if turns is None else np.shape(turns)}")
            codes = np.asarray(turns, dtype=np.int64)
        else:
            codes = np.zeros((n_routes, max(n_steps - 1, 0)), dtype=np.int64)
        from tqdm import tqdm

        g = self.graph
        table, obs_codes = hamming_table(g.bsd), bsd_codes(obs)
        best = np.empty((n_routes, n_steps, n_steps), dtype=np.int32)
        n_cand = np.empty((n_routes, n_steps), dtype=np.int64)
        cull = np.full(n_steps, self.cull_percent)
        cycles = self.edge_cycles(n_steps)
        with tqdm(total=n_routes, desc="route search", unit="route", disable=not progress, leave=False) as bar:
            for lo in range(0, n_routes, chunk):
                hi = min(lo + chunk, n_routes)
                best[lo:hi], n_cand[lo:hi] = route_search_batch(
                    g.succ_indptr, g.succ_indices, cycles, g.heading, table, obs_codes[lo:hi], codes[lo:hi],
                    TURN_MODES.index(turn_mode), self.turn_threshold, cull, self.min_candidates)
                bar.update(hi - lo)
        return best, n_cand


class EmbeddingRouteMatcher(RouteSearchMatcher):
    """The published route search with Euclidean cost between learned embeddings (ES / MES).

    Parameters
    ----------
    graph
        The location graph.
    map_embeddings
        (N, D) embedding of each map location (``x`` of the benchmark files).
    """

    def __init__(self, graph: LocationGraph, map_embeddings: np.ndarray, **kwargs: float) -> None:
        super().__init__(graph, **kwargs)  # type: ignore[arg-type]
        emb = np.asarray(map_embeddings, dtype=np.float64)
        if emb.ndim != 2 or emb.shape[0] != graph.n_states:
            raise DataError(f"map_embeddings: expected shape ({graph.n_states}, D), got {emb.shape}")
        self.map_embeddings = emb

    def search(self, observed: np.ndarray, turns: np.ndarray | None = None,
               turn_mode: str = "none") -> RouteSearchResult:
        """Search one route of observed embeddings (L, D)."""
        obs = np.asarray(observed, dtype=np.float64)
        if obs.ndim != 2 or obs.shape[1] != self.map_embeddings.shape[1]:
            raise DataError(f"observations: expected shape (L, {self.map_embeddings.shape[1]}), got {obs.shape}")
        diff = obs[:, None, :] - self.map_embeddings[None, :, :]
        return self.search_costs(np.sqrt(np.einsum("lnd,lnd->ln", diff, diff)), turns, turn_mode)
