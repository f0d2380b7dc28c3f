"""The Viterbi matcher: the exact best route of length L by dynamic programming (no enumeration).

It minimises the accumulated cost ``Σ_t -log p(z_t | s_t) - log P(s_t | s_t-1) -
log p(u_t | s_t-1 → s_t)`` over all routes (min-sum on the motion model's
chain; ``u_t`` what the transition models measured between the observations),
in O(L · (states + transitions)) time. Without observation models the cost is
the Hamming distance between observed and map BSD bits with free transitions
(the published route search's cost), turns acting as hard constraints.

**The no-revisit rule is relaxed**: the published search never puts a
location twice on a route; a DP over states cannot remember the whole route,
so routes may revisit (with :class:`~mapfilter.motion.NoUTurn`, at least never
straight back). Wherever the best route has no revisit and is unique (no tie)
it is also the published search's best route — the tests check exactly that.

Examples
--------
>>> import numpy as np
>>> from maps.location_graph import LocationGraph, csr_from_lists
>>> ip, ix = csr_from_lists([[1], [2], [0]])
>>> bits = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]])
>>> g = LocationGraph(np.zeros((3, 2)), np.zeros(3), ip, ix, bits)
>>> ViterbiMatcher(g).match(bits[[2, 0, 1]]).route.tolist()
[2, 0, 1]
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mapfilter import _viterbi_kernel as K
from mapfilter._setup import FilterSetup, per_model
from mapfilter.motion import MotionModel
from maps.descriptors import bsd_codes, check_bsd, hamming_table
from maps.errors import DataError
from maps.location_graph import LocationGraph


@dataclass(frozen=True)
class ViterbiResult:
    """Best routes of one observation sequence.

    Attributes
    ----------
    routes
        (L, L) ``routes[m, :m+1]`` the best route after ``m + 1`` observations (-1 where none is feasible).
    cost
        (L,) its accumulated cost.
    tie
        (L,) another route reaches the same cost.
    """

    routes: np.ndarray
    cost: np.ndarray
    tie: np.ndarray

    @property
    def route(self) -> np.ndarray:
        """The best route over all observations."""
        return self.routes[-1]


def _log_safe(p: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return -np.log(p)


class ViterbiMatcher:
    """Exact min-cost route matcher.

    Parameters
    ----------
    graph
        The location graph.
    observations
        Observation model(s) (cost ``-log p``); None = Hamming distance on BSD bits.
    transitions
        Transition model(s); their ``-log`` weights add to the cost (``TurnModel`` with eps = 0: a hard
        constraint, as in the published search).
    motion
        Motion model (default uniform successors).
    prior
        (N,) prior over the first state (ignored for the Hamming cost).
    """

    def __init__(self, graph: LocationGraph, observations: Any = None, transitions: Any = None,
                 motion: MotionModel | None = None, prior: np.ndarray | None = None) -> None:
        self.graph = graph
        self.setup = FilterSetup(graph, motion, observations, transitions, prior)
        self.hamming = not self.setup.obs.models
        c = self.setup.chain
        self.w_log = -_log_safe(c.weight)
        start_p = self.setup.start if not self.hamming else c.start.astype(float)
        self.start_cost = _log_safe(start_p) if not self.hamming else np.where(c.start, 0.0, np.inf)

    def match(self, observations: Any, between: Any = None) -> ViterbiResult:
        """Best routes for one observation sequence (L, ...) and its (L-1, ...) measurements between."""
        models = self.setup.obs.models
        if len(models) > 1:
            batch: Any = [np.asarray(o)[None] for o in observations]
        else:
            batch = np.asarray(observations)[None]
        trans = None
        if between is not None:
            parts = per_model(between, len(self.setup.trans.models), "between")
            trans = [None if b is None else np.asarray(b)[None] for b in parts]
            trans = trans if len(trans) > 1 else trans[0]
        routes, cost, tie = self._run(batch, trans)
        return ViterbiResult(routes[0], cost[0], tie[0])

    def match_batch(self, observations: Any, between: Any = None) -> np.ndarray:
        """(R, L, L) best routes of R observation sequences (R, L, ...)."""
        return self._run(observations, between)[0]

    def _run(self, observations: Any, between: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = self.setup
        if self.hamming:
            obs_bits = check_bsd(observations, "observations")
            if obs_bits.ndim != 3:
                raise DataError(f"observations: expected (routes, steps, 4) bits, got shape {obs_bits.shape}")
            n_routes, n_steps = obs_bits.shape[:2]
            obs = [obs_bits]
        else:
            obs, n_routes, n_steps = s.obs.check_batch(observations)
        trans = None
        if between is not None and s.trans.models:
            trans = per_model(between, len(s.trans.models), "between")
            for m, b in zip(s.trans.models, trans):
                if b is not None and m.batch_shape(b) != (n_routes, max(n_steps - 1, 0)):
                    raise DataError(f"between: {type(m).__name__} expected ({n_routes}, {max(n_steps - 1, 0)}) "
                                    f"measurements, got {m.batch_shape(b)}")
        c, tr = s.chain, s.trans
        rows = slice(0, n_routes)
        if trans is None or n_steps < 2:
            ev = np.zeros((n_routes, 1, tr.fwd["evidence"].max(initial=0) + 1))
            cond = np.zeros((n_routes, 1, tr.fwd["conditional"].max(initial=0) + 1))
            ev = np.repeat(ev, max(n_steps - 1, 1), axis=1)
            cond = np.repeat(cond, max(n_steps - 1, 1), axis=1)
        else:
            logs = tr.log_tables_many(trans, rows, n_routes, n_steps - 1)
            ev, cond = logs["evidence"], logs["conditional"]
        ev, cond = np.ascontiguousarray(ev), np.ascontiguousarray(cond)
        args = (c.loc, self.start_cost, c.indptr, c.indices, self.w_log, tr.fwd["evidence"], ev, tr.fwd["conditional"],
                cond, tr.has_conditional, not self.hamming)
        if self.hamming:
            return K.viterbi_batch_table(hamming_table(self.graph.bsd), bsd_codes(obs[0]), *args)
        if len(s.obs.models) == 1 and s.obs.all_tabulated:
            m = s.obs.models[0]
            codes = np.ascontiguousarray(np.asarray(m.encode(obs[0]), dtype=np.int64))
            return K.viterbi_batch_table(np.ascontiguousarray(-s.obs.table_t(0)), codes, *args)
        out = np.empty((n_routes, n_steps, n_steps), dtype=np.int64)
        costs = np.empty((n_routes, n_steps))
        ties = np.empty((n_routes, n_steps), dtype=bool)
        for r in range(n_routes):
            cost = -np.stack([s.obs.log_likelihood_many(obs, [r], m, 1)[0] for m in range(n_steps)])
            out[r], costs[r], ties[r] = K.viterbi_route(cost, c.loc, self.start_cost, c.indptr, c.indices, self.w_log,
                                                        tr.fwd["evidence"], ev[r], tr.fwd["conditional"], cond[r],
                                                        tr.has_conditional, not self.hamming)
        return out, costs, ties
