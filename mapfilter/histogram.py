"""The histogram filter: the exact discrete Bayes filter over every state of a location graph, sparse or dense.

Per step: move through the motion model's chain (uniform over successors by
default; :class:`~mapfilter.odometry.OdometryMotion` on a dense map), weigh
every move by the transition models (turn code, heading change, odometry),
multiply by the observation models' likelihoods and normalise (the largest
log-likelihood is subtracted first: no underflow). When the evidence excludes
every state the filter restarts from its prior times the current likelihood
and flags the step; it never returns NaN. A model that returns NaN or +inf is
refused with a :class:`~maps.errors.DataError` naming it.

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

from collections.abc import Sequence
from typing import Any

import numpy as np

from mapfilter import _histogram_kernel as K
from mapfilter._base import FilterBase
from mapfilter._setup import scaled_exp_rows
from mapfilter.belief import Belief
from mapfilter.collect import BatchResult, Collector, collect_steps
from mapfilter.motion import MotionModel
from maps.location_graph import LocationGraph

_BATCH_BYTES = 256 << 20  # memory for per-route transition tables in one chunk of routes
_MAX_WEIGHT_ROWS = 64  # distinct evidence tables precomputed as per-transition weights (run_many_rows)


class HistogramFilter(FilterBase):
    """Exact Bayes filter over all states of ``graph``.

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
    """

    def __init__(self, graph: LocationGraph, observations: Any = None, transitions: Any = None,
                 motion: MotionModel | None = None, prior: np.ndarray | None = None) -> None:
        super().__init__(graph, observations, transitions, motion, prior)
        self._lik_t: list[np.ndarray | None] = [None] * len(self.setup.obs.models)

    # ------------------------------------------------------------- one route
    def reset(self, prior: np.ndarray | None = None) -> None:
        """Restart from ``prior`` (N,) over graph states (the filter's prior if None)."""
        if prior is not None:
            self.setup.reset_prior(prior)
        self._belief = self.setup.start.copy()
        self._scratch = np.empty_like(self._belief)
        self._scale = np.empty_like(self._belief) if self.setup.trans.has_conditional else self._scratch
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
        first, lik, hi, ev, cond, ev_hi = self._step_inputs(observation, between)
        # one serial fused pass: on a loaded machine parallel regions per step cost more than they save
        total, flag, best, best_v = K._route_step(
            self._belief, 1.0, self._scratch, self._scale, first, s.chain.loc, s.start, s.chain.indptr, s.w_fwd,
            s.pred_indptr, s.pred_src, s.w_pull, s.trans.pull["evidence"], ev, s.trans.fwd["conditional"],
            s.trans.pull["conditional"], cond, s.trans.has_conditional, 0.0 if first else s.jump, lik,
            s.trans.cond_sorted, s.prune)
        self._scratch *= 1.0 / total
        self._belief, self._scratch = self._scratch, self._belief
        if not s.trans.has_conditional:
            self._scale = self._scratch
        if s.identity:
            probs = self._belief.copy()
        else:
            probs = np.bincount(s.chain.loc, weights=self._belief, minlength=self.graph.n_states)
            best = int(np.argmax(probs))
        log_ev = -np.inf if flag else float(np.log(total) + hi + ev_hi)
        belief = Belief(probs, step=self.t, reinitialised=bool(flag), log_evidence=log_ev, graph=self.graph,
                        best=int(best))
        self.t += 1
        return belief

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
            max probability, reinitialised, computed inside the kernel. Others
            need the whole belief and run route by route through :meth:`step`.
        """
        s = self.setup
        obs, n_routes, n_steps = s.obs.check_batch(observations)
        trans = self._check_between(between, n_routes, n_steps)
        if collect is not None and any(not c.in_kernel for c in collect):
            return collect_steps(self, obs, trans, n_routes, n_steps, collect)
        est = np.empty((n_routes, n_steps), dtype=np.int64)
        pmax = np.empty((n_routes, n_steps))
        reinit = np.zeros((n_routes, n_steps), dtype=bool)
        width = max(s.trans.fwd["evidence"].shape[0], 1) if not all(s.trans.coded.values()) else 1
        chunk = max(1, min(n_routes, _BATCH_BYTES // (8 * width * max(n_steps, 1))))
        for lo in range(0, n_routes, chunk):
            rows = slice(lo, min(lo + chunk, n_routes))
            est[rows], pmax[rows], reinit[rows] = self._run_chunk(obs, trans, rows, rows.stop - lo, n_steps)
        return BatchResult({"estimates": est, "max_probability": pmax, "reinitialised": reinit})

    def _run_chunk(self, obs: list[Any], trans: list[Any] | None, rows: slice, n_rows: int, n_steps: int):
        s = self.setup
        ev, cond = self._batch_tables(trans, rows, n_rows, n_steps)
        ev, cond = np.ascontiguousarray(ev), np.ascontiguousarray(cond)
        n = self.graph.n_states
        if len(s.obs.models) == 1 and s.obs.all_tabulated:
            m = s.obs.models[0]
            codes = np.ascontiguousarray(np.asarray(m.encode(m.select(obs[0], rows)), dtype=np.int64))
            if not s.trans.has_conditional:
                rows_ev, row_of = np.unique(ev.reshape(-1, ev.shape[-1]), axis=0, return_inverse=True)
                if rows_ev.shape[0] <= _MAX_WEIGHT_ROWS:  # few distinct tables (turn codes): one gather per move
                    w_rows = np.ascontiguousarray(s.w_pull[None, :] * rows_ev[:, s.trans.pull["evidence"]])
                    return K.run_many_rows(s.chain.loc, s.start, s.pred_indptr, s.pred_src, w_rows,
                                           np.ascontiguousarray(row_of.reshape(ev.shape[:2]), dtype=np.int64),
                                           s.jump, self._likelihood_table(0), codes, n)
            return K.run_many_tables(s.chain.loc, s.start, s.chain.indptr, s.w_fwd, s.pred_indptr, s.pred_src, s.w_pull,
                                     s.trans.pull["evidence"], ev, s.trans.fwd["conditional"],
                                     s.trans.pull["conditional"], cond, s.trans.has_conditional, s.jump,
                                     self._likelihood_table(0), codes, n, s.trans.cond_sorted, s.prune)
        beliefs = np.tile(s.start, (n_rows, 1))
        est = np.empty((n_rows, n_steps), dtype=np.int64)
        pmax = np.empty((n_rows, n_steps))
        reinit = np.zeros((n_rows, n_steps), dtype=bool)
        for m in range(n_steps):
            ll = np.ascontiguousarray(s.obs.log_likelihood_many(obs, rows, m, n_rows))
            mm = max(m - 1, 0)
            est[:, m], pmax[:, m], reinit[:, m] = K.step_many(
                beliefs, m == 0, s.chain.loc, s.start, s.chain.indptr, s.w_fwd, s.pred_indptr, s.pred_src, s.w_pull,
                s.trans.pull["evidence"], np.ascontiguousarray(ev[:, mm]), s.trans.fwd["conditional"],
                s.trans.pull["conditional"], np.ascontiguousarray(cond[:, mm]), s.trans.has_conditional,
                0.0 if m == 0 else s.jump, ll, n, s.trans.cond_sorted, s.prune)
            if (est[:, m] < 0).any():  # a model's output held NaN / +inf: name it
                r = int(np.flatnonzero(est[:, m] < 0)[0])
                self._explain_bad_likelihood(obs, rows, m, r)
        return est, pmax, reinit

    def _likelihood_table(self, k: int) -> np.ndarray:
        """(K, N) likelihood per outcome of tabulated model ``k``, each row scaled to a maximum of 1."""
        if self._lik_t[k] is None:
            self._lik_t[k] = np.ascontiguousarray(scaled_exp_rows(self.setup.obs.table_t(k)))
        return self._lik_t[k]  # type: ignore[return-value]
