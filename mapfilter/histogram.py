"""The histogram filter: the exact discrete Bayes filter over every state of a location graph, sparse or dense.

Per step: move through the motion model's chain (uniform over successors by
default; :class:`~mapfilter.odometry.OdometryMotion` on a dense map), weigh
every move by the transition models (turn code, heading change, odometry),
multiply by the observation models' likelihoods and normalise (the largest
log-likelihood is subtracted first: no underflow). When the evidence excludes
every state the filter restarts from its prior times the current likelihood
and flags the step; it never returns NaN. A model that returns NaN or +inf is
refused with a :class:`~maps.errors.DataError` naming it.

**Cost that follows the belief.** With ``active_threshold > 0`` (the
default) states holding less than that share of the most probable one are
dropped after each update and the filter renormalises; once the belief is
concentrated a step touches only the states that hold mass (they push along
their moves) and the likelihood only there (tabulated models; any other model
still returns its (N,) vector). What is dropped, and the jump's mass spread
over the prior, is kept as one number: the *background*, the share of the mass
assumed spread like the prior. When the evidence turns against the active set
the background's share grows; with a jump probability, past
:data:`FALLBACK_SHARE` the next step runs on the full map with the background
written out (re-localisation), as it does whenever the evidence excludes
every active state. ``active_threshold = 0`` is the
exact filter on the full map every step.

Examples
--------
>>> import numpy as np
>>> from maps.location_graph import LocationGraph, csr_from_lists
>>> from observation_models import BSDModel
>>> ip, ix = csr_from_lists([[1], [2], [0]])
>>> bits = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]])
>>> g = LocationGraph(np.zeros((3, 2)), np.zeros(3), ip, ix, bits)
>>> hf = HistogramFilter(g, observations=BSDModel(0.9))
>>> [b.argmax for b in hf.run(bits[[1, 2, 0]])]
[1, 2, 0]
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from mapfilter import _histogram_kernel as K
from mapfilter._base import FilterBase
from mapfilter.belief import Belief
from mapfilter.collect import BatchResult, Collector, collect_steps, kernel_query
from mapfilter.motion import MotionModel
from maps.errors import DataError
from maps.location_graph import LocationGraph

_BATCH_BYTES = 256 << 20  # memory for per-route tables and beliefs in one chunk of routes
_WEIGHT_ROW_BYTES = 64 << 20  # distinct evidence tables precomputed as per-transition weights, up to this size
#: default active-set threshold: states below this share of the most probable one are dropped
ACTIVE_THRESHOLD = 1e-30
#: with a jump, a background (the dropped mass and the jump's, spread like the prior) beyond this multiple of the
#: most probable active state's share could hold the mode: the next step runs on the full map
FALLBACK_SHARE = 1.0
#: active sets up to this share of the filter states push along their moves; larger ones pull, state by state
PUSH_SHARE = 1 / 32

_NO_QUERY = np.zeros((0, 0), dtype=np.int64)  # no StateProbability asked: the kernels skip it
_NO_INDEX = np.zeros(0, dtype=np.int64)

#: a dense step on at least this many states runs on every thread (numba's): the parallel region costs tens of
#: µs, such a step milliseconds. Along the roads the numbers are the serial step's; the common pull of a chain
#: sums its mass in chunks (the same states and estimate, the normaliser within a few ulps)
THREADED_STATES = 1 << 14
#: memory of the filter beyond its chain and setup (bytes per filter state): two beliefs, two active lists
BYTES_PER_STATE = 8 + 8 + 4 + 4


class HistogramFilter(FilterBase):
    """Exact Bayes filter over all states of ``graph`` (or, with an active-set threshold, over those with mass).

    Parameters
    ----------
    graph
        The location graph (a sparse 10–15 m map or a dense 1–2 m one).
    observations
        Observation model(s) (:class:`~observation_models.base.ObservationModel`): one, or a sequence.
    transitions
        Transition model(s) (:class:`~observation_models.base.TransitionModel`) scoring what is
        measured between observations: turn codes, heading change, odometry.
    motion
        Motion model (default :class:`~mapfilter.motion.UniformSuccessors`).
    prior
        (N,) initial weights over graph states (default uniform).
    active_threshold
        Drop states below this share of the most probable state after each
        update, in [0, 1) (default :data:`ACTIVE_THRESHOLD`; 0: the exact filter, every state every step).

    Attributes
    ----------
    n_fallbacks
        Steps since :meth:`reset` that fell back to the full map (the background written out).
    """

    bytes_per_state = BYTES_PER_STATE
    along_road = True

    def __init__(self, graph: LocationGraph, observations: Any = None, transitions: Any = None,
                 motion: MotionModel | None = None, prior: np.ndarray | None = None,
                 active_threshold: float = ACTIVE_THRESHOLD) -> None:
        if isinstance(active_threshold, bool) or not (np.isfinite(active_threshold) and 0.0 <= active_threshold < 1.0):
            raise DataError(f"active_threshold: expected a share in [0, 1), got {active_threshold!r}")
        self.active_threshold = float(active_threshold)
        self._pull_rows: dict[bytes, np.ndarray | None] = {}  # evidence table → weights (None: seen once)
        super().__init__(graph, observations, transitions, motion, prior)

    def _own_state(self) -> None:
        super()._own_state()
        self._b = None  # reset allocates new buffers
        self._pull_rows = dict(self._pull_rows)

    # ------------------------------------------------------------- one route
    def reset(self, prior: np.ndarray | None = None) -> None:
        """Restart from ``prior`` (N,) over graph states (the filter's prior if None)."""
        s = self.setup
        if prior is not None:
            s.reset_prior(prior)
        n_s = s.chain.n_states
        if getattr(self, "_b", None) is None or self._b.shape[0] != n_s:
            self._b, self._nb = np.zeros(n_s), np.zeros(n_s)
            self._act, self._nact = np.empty(n_s, dtype=np.int32), np.empty(n_s, dtype=np.int32)
            self._scale = np.empty(n_s if (s.trans.has_conditional or s.road is not None) else 0)
            self._node = np.zeros(0 if s.identity else self.graph.n_states)
        self._n_act, self._b_scale, self._b_max, self._bg = -1, 1.0, 1.0, 0.0
        self._nb_dirty, self._materialise = True, self.active_threshold <= 0.0
        self._push_limit = max(0, min(n_s - 1, int(PUSH_SHARE * n_s)))
        self.n_fallbacks = 0
        self.t = 0

    def step(self, observation: Any = None, between: Any = None) -> Belief:
        """Absorb one observation and what was measured since the previous one.

        Parameters
        ----------
        observation
            The observation of the (single) observation model, or a sequence with
            one entry per model (None where a sensor gave nothing this step).
        between
            The measurement of the (single) transition model since the previous
            observation, or a sequence with one per model (None: not measured).
            Ignored at the first step.
        """
        s = self.setup
        first = self.t == 0
        lik, log_lik, lik_hi, log_hi, mean, lik_at, lik_direct = self._step_likelihood(observation, first)
        ev, cond, ev_hi = self._step_tables(None if first else between)
        has_ev = bool(s.trans.groups["evidence"]) and not first and between is not None
        w_pull, pull_has_ev = self._pull_weights(ev) if has_ev else (s.w_pull, False)
        if sys.getrefcount(self._nb) > 2:  # a belief handed out still holds this buffer: write a new one
            self._nb, self._nb_dirty = np.empty_like(self._nb), True
        bg_moved = self._bg * (float(ev @ s.ev_mass) if s.ev_mass.size and not first else 1.0)
        # one serial pass, except the dense step of a large map, which splits over the threads
        threaded = s.chain.n_states >= THREADED_STATES
        z, kept, flag, best, best_v, n_new, bg_mass, b_dirty, fallback = K.step_route(
            self._b, self._b_scale, self._b_max, self._nb, self._nb_dirty, self._act, self._n_act, self._nact,
            self._scale, first, self._materialise, lik_at, lik_direct, s.start, s.start_idx, s.chain.indptr,
            s.chain.indices, s.w_fwd, s.trans.fwd["evidence"], s.trans.fwd["conditional"], s.pred_indptr,
            s.pred_src, w_pull, s.trans.pull["evidence"], s.trans.pull["conditional"], has_ev, pull_has_ev, ev,
            s.trans.has_conditional, cond, s.trans.cond_sorted, s.prune, 0.0 if first else s.jump, bg_moved, lik,
            log_lik, lik_hi, mean, self.active_threshold, self._push_limit, s.road_tables, s.road is not None,
            threaded)
        self._materialise_was = self._materialise
        self._b, self._nb = self._nb, self._b
        self._act, self._nact = self._nact, self._act
        self._n_act, self._nb_dirty = n_new, b_dirty
        self._b_scale, self._b_max, self._bg = 1.0 / z, best_v, bg_mass / z
        self._materialise = self._fallback_due(self._bg, best_v / z)
        self.n_fallbacks += int(fallback or (self._materialise_was and self.active_threshold > 0.0))
        inv = 1.0 / kept
        log_ev = -np.inf if flag else float(np.log(z) + log_hi + ev_hi)
        common = {"step": self.t, "reinitialised": bool(flag), "log_evidence": log_ev, "graph": self.graph,
                  "outside_mass": self._bg, "background": s.start_graph if self._bg > 0.0 else None}
        self.t += 1
        if n_new >= 0:
            idx, p, g_best, _ = K.normalised_support(self._b, self._act, n_new, inv, s.chain.loc, s.identity,
                                                     self._node)
            return Belief(support=(idx, p), n_states=self.graph.n_states, best=int(g_best), **common)
        if s.identity:  # the buffer itself, normalised when read (the next step writes elsewhere)
            return Belief(self._b, best=int(best), scale=inv, **common)
        marginal = K.marginal_threaded if threaded and s.loc_ascending else K.marginal_dense
        probs, g_best = marginal(self._b, inv, s.chain.loc, self.graph.n_states)
        return Belief(probs, best=int(g_best), **common)

    def _fallback_due(self, background: float, best: float) -> bool:
        """Whether the next step runs on the full map: the exact filter, or a jump model whose background could
        hold the most probable state (its share above :data:`FALLBACK_SHARE` × the best active state's).

        Without a jump the background is only the dropped tails: it is
        reported (:attr:`Belief.outside_mass`) but never written out (the
        exact filter would restart only when the evidence excludes every
        state: the active set's collapse, handled in the kernel).
        """
        return self.active_threshold <= 0.0 or (self.setup.jump > 0.0 and background > FALLBACK_SHARE * best)

    def _pull_weights(self, ev: np.ndarray) -> tuple[np.ndarray, bool]:
        """Prior × evidence weight of every move in pull order for the evidence table ``ev``, when it recurs.

        Turn codes give a few distinct tables; a table seen before gets its
        weights materialised (one multiply less per move and step, and no
        gather of codes), up to :data:`_WEIGHT_ROW_BYTES`. Returns (weights,
        whether the kernel must still multiply by ``ev``).
        """
        s = self.setup
        if s.road is not None:  # the along-road moves weigh their evidence in the kernel
            return s.w_pull, True
        key = ev.tobytes()
        row = self._pull_rows.get(key, False)
        if row is None:
            cached = sum(r.nbytes for r in self._pull_rows.values() if r is not None)
            if cached + s.w_pull.nbytes <= _WEIGHT_ROW_BYTES:
                row = self._pull_rows[key] = s.w_pull * ev[s.trans.pull["evidence"]]
        elif row is False and len(self._pull_rows) < 8:
            self._pull_rows[key] = None  # seen once: materialised at the next sighting
        if row is None or row is False:
            return s.w_pull, True
        return row, False

    def _step_likelihood(self, observation: Any, first: bool
                         ) -> tuple[np.ndarray, bool, float, float, float, np.ndarray, bool]:
        """The likelihood of one step for the kernel: (values, in log form?, their max, log of the scale, prior mean,
        and where each filter state reads it: ``lik_at`` and ``lik_direct`` of :func:`~mapfilter._histogram_kernel.
        step_route`).

        One tabulated model: its linear table row (gathered at the states a
        step touches; a row of classes for a model held by classes of states).
        Otherwise the summed (N,) log-likelihood of the models.
        """
        s = self.setup
        if len(s.obs.models) == 1 and s.obs.tabulated(0) and observation is not None:
            code = s.obs.code(0, s.obs.check(observation)[0])
            lik_t, row_hi, means, at, direct = self._tabulated_likelihood(0)
            return lik_t[code], False, 0.0, float(row_hi[code]), float(means[code]), at, direct
        ll = s.obs.log_likelihood(observation)
        hi = float(ll.max()) if ll.size else -np.inf
        if not hi > -np.inf:  # every state excluded: each likelihood is exp(-inf) = 0
            return ll, True, np.inf, -np.inf, 0.0, s.chain.loc, s.identity
        need_mean = not first and not self._materialise and (self._bg > 0.0 or s.jump > 0.0)
        mean = K.prior_mean_likelihood(ll, hi, s.start_graph) if need_mean else 0.0
        return ll, True, hi, hi, mean, s.chain.loc, s.identity

    # ---------------------------------------------------------- many routes
    def run_batch(self, observations: Any, between: Any = None,
                  collect: Sequence[Collector] | None = None) -> BatchResult:
        """Filter many routes from the prior, in parallel (numba ``prange`` over routes).

        Parameters
        ----------
        observations
            (R, L, ...) observations of the observation model (a list with one
            batch per model when there are several).
        between
            (R, L-1, ...) measurements of the transition model (a list with one per model), or None.
        collect
            Per-step summaries (:mod:`mapfilter.collect`); default: estimate,
            max probability, reinitialised, computed inside the kernel, as is
            :class:`~mapfilter.collect.StateProbability`. Others need the whole
            belief and run route by route through :meth:`step`.
        """
        s = self.setup
        obs, n_routes, n_steps = s.obs.check_batch(observations)
        trans = self._check_between(between, n_routes, n_steps)
        if collect is not None and any(not c.in_kernel for c in collect):
            return collect_steps(self, obs, trans, n_routes, n_steps, collect)
        asked = kernel_query(collect)
        est = np.empty((n_routes, n_steps), dtype=np.int64)
        pmax = np.empty((n_routes, n_steps))
        reinit = np.zeros((n_routes, n_steps), dtype=bool)
        p_query = np.empty((n_routes, n_steps)) if asked is not None else None
        width = max(s.trans.fwd["evidence"].shape[0], 1) if not all(s.trans.coded.values()) else 1
        per_route = 8 * width * max(n_steps, 1) + 24 * s.chain.n_states
        chunk = max(1, min(n_routes, _BATCH_BYTES // per_route))
        for lo in range(0, n_routes, chunk):
            rows = slice(lo, min(lo + chunk, n_routes))
            query = _NO_QUERY if asked is None else asked.rows(rows, n_routes, n_steps)
            est[rows], pmax[rows], reinit[rows], pq = self._run_chunk(obs, trans, rows, rows.stop - lo, n_steps, query)
            if p_query is not None:
                p_query[rows] = pq
        out = {"estimates": est, "max_probability": pmax, "reinitialised": reinit}
        if asked is not None:
            out[asked.name] = p_query
        return BatchResult(out)

    def _run_chunk(self, obs: list[Any], trans: list[Any] | None, rows: slice, n_rows: int, n_steps: int,
                   query: np.ndarray):
        s = self.setup
        loc_ptr, loc_members = s.loc_members if query.size else (_NO_INDEX, _NO_INDEX)
        ev, cond = self._batch_tables(trans, rows, n_rows, n_steps)
        ev, cond = np.ascontiguousarray(ev), np.ascontiguousarray(cond)
        n = self.graph.n_states
        n_s = s.chain.n_states
        push_limit = max(0, min(n_s - 1, int(PUSH_SHARE * n_s)))
        has_ev = bool(s.trans.groups["evidence"]) and trans is not None
        thr = self.active_threshold
        if len(s.obs.models) == 1 and s.obs.all_tabulated:
            m = s.obs.models[0]
            codes = np.ascontiguousarray(np.asarray(m.encode(m.select(obs[0], rows)), dtype=np.int64))
            w_fwd_rows, w_pull_rows = s.w_fwd[None, :], s.w_pull[None, :]
            row_of = np.zeros(ev.shape[:2], dtype=np.int64)
            if has_ev and not s.trans.has_conditional and s.road is None:
                rows_ev, inverse = np.unique(ev.reshape(-1, ev.shape[-1]), axis=0, return_inverse=True)
                if rows_ev.shape[0] * s.chain.n_transitions * 16 <= _WEIGHT_ROW_BYTES:
                    # few distinct evidence tables (turn codes): prior × evidence per move, one gather per move
                    w_fwd_rows = np.ascontiguousarray(s.w_fwd[None, :] * rows_ev[:, s.trans.fwd["evidence"]])
                    w_pull_rows = np.ascontiguousarray(s.w_pull[None, :] * rows_ev[:, s.trans.pull["evidence"]])
                    row_of = np.ascontiguousarray(inverse.reshape(ev.shape[:2]), dtype=np.int64)
                    has_ev = False
            lik_t, _, means, at, direct = self._tabulated_likelihood(0)
            return K.run_routes(s.chain.loc, s.start, s.start_idx, s.chain.indptr, s.chain.indices, w_fwd_rows,
                                s.trans.fwd["evidence"], s.trans.fwd["conditional"], s.pred_indptr, s.pred_src,
                                w_pull_rows, s.trans.pull["evidence"], s.trans.pull["conditional"], row_of, has_ev, ev,
                                s.trans.has_conditional, cond, s.trans.cond_sorted, s.prune, s.jump, lik_t, at, direct,
                                means, codes, n, thr, push_limit, FALLBACK_SHARE, s.ev_mass, s.road_tables,
                                s.road is not None, query, loc_ptr, loc_members, s.start_graph)
        bs, nbs = np.zeros((n_rows, n_s)), np.zeros((n_rows, n_s))
        acts, nacts = np.empty((n_rows, n_s), dtype=np.int32), np.empty((n_rows, n_s), dtype=np.int32)
        n_acts = np.full(n_rows, -1, dtype=np.int64)
        b_scales, b_maxs, bgs = np.ones(n_rows), np.ones(n_rows), np.zeros(n_rows)
        dirty, mat = np.ones(n_rows, dtype=bool), np.full(n_rows, thr <= 0.0)
        est = np.empty((n_rows, n_steps), dtype=np.int64)
        pmax = np.empty((n_rows, n_steps))
        reinit = np.zeros((n_rows, n_steps), dtype=bool)
        p_query = np.empty((n_rows, n_steps)) if query.size else np.zeros((0, 0))
        for m in range(n_steps):
            ll = np.ascontiguousarray(s.obs.log_likelihood_many(obs, rows, m, n_rows))
            mm = max(m - 1, 0)
            q_m = np.ascontiguousarray(query[:, m]) if query.size else _NO_INDEX
            est[:, m], pmax[:, m], reinit[:, m], pq = K.step_routes(
                bs, nbs, acts, nacts, n_acts, b_scales, b_maxs, bgs, dirty, mat, m == 0, s.chain.loc, s.start,
                s.start_idx, s.chain.indptr, s.chain.indices, s.w_fwd, s.trans.fwd["evidence"],
                s.trans.fwd["conditional"], s.pred_indptr, s.pred_src, s.w_pull, s.trans.pull["evidence"],
                s.trans.pull["conditional"], has_ev and m > 0, np.ascontiguousarray(ev[:, mm]),
                s.trans.has_conditional, np.ascontiguousarray(cond[:, mm]), s.trans.cond_sorted, s.prune,
                0.0 if m == 0 else s.jump, ll, s.start_graph, n, thr, push_limit, FALLBACK_SHARE, s.ev_mass,
                s.road_tables, s.road is not None, q_m, loc_ptr, loc_members)
            if query.size:
                p_query[:, m] = pq
            bs, nbs = nbs, bs
            acts, nacts = nacts, acts
            if (est[:, m] < 0).any():  # a model's output held NaN / +inf: name it
                r = int(np.flatnonzero(est[:, m] < 0)[0])
                self._explain_bad_likelihood(obs, rows, m, r)
        return est, pmax, reinit, p_query
