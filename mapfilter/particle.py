"""The particle filter: a sampled Bayes filter over the graph, sparse or dense.

Each particle is a filter state of the motion model's chain (a graph state;
the edge just travelled under :class:`~mapfilter.motion.NoUTurn`; any state on
a dense map under :class:`~mapfilter.odometry.OdometryMotion`). Each step it
moves along a transition drawn in proportion to the prior move probability ×
the transition models' evidence (the optimal proposal for the measurements
between observations), its importance weight gaining the evidence it
explained, then weighs by the observation models. With the motion's jump
probability a particle is redrawn from the prior instead (re-localisation).

Weights live in log space; when the effective sample size falls below
``ess_threshold · n_particles`` the particles are resampled (systematic,
stratified, residual or multinomial: :mod:`mapfilter.resampling`) with
uniforms from the filter's own seeded generator only. The first particles are
drawn from prior × first likelihood (the optimal initial proposal). When every
weight is zero the filter re-initialises from its prior times the current
likelihood and flags the step.

Examples
--------
>>> import numpy as np
>>> from maps.location_graph import LocationGraph, csr_from_lists
>>> from observation_models import BSDModel
>>> ip, ix = csr_from_lists([[1], [2], [0]])
>>> bits = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]])
>>> g = LocationGraph(np.zeros((3, 2)), np.zeros(3), ip, ix, bits)
>>> pf = ParticleFilter(g, BSDModel(0.9), n_particles=200, seed=1)
>>> [b.argmax for b in pf.run(bits[[1, 2, 0]])]
[1, 2, 0]
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numba
import numpy as np

from mapfilter import _particle_kernel as K
from mapfilter._base import FilterBase
from mapfilter._setup import scaled_exp, scaled_exp_rows
from mapfilter.belief import Belief
from mapfilter.collect import BatchResult, Collector, collect_steps, kernel_query
from mapfilter.motion import MotionModel
from mapfilter.resampling import check_scheme
from maps.errors import DataError
from maps.location_graph import LocationGraph

_NO_QUERY = np.zeros(0, dtype=np.int64)  # no StateProbability asked: the kernel skips it


class ParticleFilter(FilterBase):
    """Sequential Monte Carlo over a location graph.

    Parameters
    ----------
    graph, observations, transitions, motion, prior
        As for :class:`~mapfilter.histogram.HistogramFilter`.
    n_particles
        Number of particles (positive).
    resampling
        One of :data:`mapfilter.resampling.SCHEMES`.
    ess_threshold
        Resample when ESS < ``ess_threshold · n_particles``.
    seed
        Seed of the filter's generator (``reset`` restarts it).
    """

    #: memory per filter state beyond the chain and setup: the start prior's CDF and the marginal scratch
    bytes_per_state = 16

    def __init__(self, graph: LocationGraph, observations: Any = None, n_particles: int = 10000,
                 transitions: Any = None, motion: MotionModel | None = None, resampling: str = "systematic",
                 ess_threshold: float = 0.5, seed: int = 0, prior: np.ndarray | None = None) -> None:
        if isinstance(n_particles, bool) or int(n_particles) != n_particles or n_particles < 1:
            raise DataError(f"n_particles: expected a positive count, got {n_particles}")
        if not (np.isfinite(ess_threshold) and 0.0 <= ess_threshold <= 1.0):
            raise DataError(f"ess_threshold: expected a fraction in [0, 1], got {ess_threshold}")
        self.n_particles, self.resampling, self.ess_threshold = int(n_particles), resampling, float(ess_threshold)
        self._scheme = check_scheme(resampling)
        self.seed = int(seed)
        super().__init__(graph, observations, transitions, motion, prior)

    def reset(self, prior: np.ndarray | None = None) -> None:
        """Restart from ``prior`` (the filter's prior if None) and restart the generator from the seed."""
        if prior is not None:
            self.setup.reset_prior(prior)
        self.rng = np.random.default_rng(self.seed)
        self.state = np.zeros(self.n_particles, dtype=np.int64)
        self.logw = np.zeros(self.n_particles)
        self._start_cdf = np.cumsum(self.setup.start)
        self._node = np.zeros(self.graph.n_states)
        self.n_resampled = 0
        self.t = 0

    @property
    def locations(self) -> np.ndarray:
        """(P,) graph state of each particle."""
        return self.setup.chain.loc[self.state]

    def step(self, observation: Any = None, between: Any = None) -> Belief:
        """Absorb one observation and what was measured since the previous one (see HistogramFilter.step)."""
        s = self.setup
        lik, lik_at = self._step_likelihood(observation)
        first = self.t == 0
        ev, cond, _ = self._step_tables(None if first else between)
        best, _, reinit, resampled, _ = K.route_step(
            self.state, self.logw, first, s.chain.loc, s.start, self._start_cdf, s.chain.indptr, s.chain.indices,
            s.w_fwd, s.trans.fwd["evidence"], ev, s.trans.fwd["conditional"], cond, 0.0 if first else s.jump, lik,
            lik_at, self.rng.random((3, self.n_particles)), self._scheme, self.ess_threshold, self._node, -1)
        self.n_resampled += int(resampled)
        w = np.ones(self.n_particles) if resampled else np.exp(self.logw - self.logw.max())
        idx, p = K.particle_support(self.locations, w / w.sum(), self._node)
        belief = Belief(support=(idx, p), n_states=self.graph.n_states, step=self.t, reinitialised=bool(reinit),
                        graph=self.graph, best=int(best))
        self.t += 1
        return belief

    def _step_likelihood(self, observation: Any) -> tuple[np.ndarray, np.ndarray]:
        """The likelihood, maximum 1, and the entry each filter state reads: a tabulated model's row (over graph
        states, or over its classes of states), else exp of the summed models over graph states."""
        s = self.setup
        if len(s.obs.models) == 1 and s.obs.tabulated(0) and observation is not None:
            lik_t, _, _, at, _ = self._tabulated_likelihood(0)  # the kernels read every state through ``at``
            return lik_t[s.obs.code(0, s.obs.check(observation)[0])], at
        return scaled_exp(s.obs.log_likelihood(observation))[0], s.chain.loc

    def run_batch(self, observations: Any, between: Any = None, collect: Sequence[Collector] | None = None,
                  chunk: int = 64, first_route: int = 0) -> BatchResult:
        """Filter many routes in parallel with numba (same algorithm as :meth:`step`).

        Uniforms come from a counter-based generator seeded from the filter's
        generator and keyed by each route's index, so the result depends only
        on ``seed`` (not on the number of threads or the chunking).
        ``first_route`` is the index of the first route: a slice of a larger
        batch given its offset draws what the whole batch would for it.
        """
        s = self.setup
        obs, n_routes, n_steps = s.obs.check_batch(observations)
        trans = self._check_between(between, n_routes, n_steps)
        if collect is not None and any(not c.in_kernel for c in collect):
            return collect_steps(self, obs, trans, n_routes, n_steps, collect)
        asked = kernel_query(collect)
        p_query = np.empty((n_routes, n_steps)) if asked is not None else None
        seed = int(np.random.default_rng(self.seed).integers(2**62))
        n = self.graph.n_states
        est = np.empty((n_routes, n_steps), dtype=np.int64)
        pmax = np.empty((n_routes, n_steps))
        reinit = np.zeros((n_routes, n_steps), dtype=bool)
        tabulated = len(s.obs.models) == 1 and s.obs.all_tabulated
        nodes = np.zeros((max(1, min(chunk, n_routes, numba.get_num_threads())), n))
        for lo in range(0, n_routes, chunk):
            rows = slice(lo, min(lo + chunk, n_routes))
            k = rows.stop - lo
            ev_all, cond_all = self._batch_tables(trans, rows, k, n_steps)
            states = np.zeros((k, self.n_particles), dtype=np.int64)
            logws = np.zeros((k, self.n_particles))
            ids = np.arange(lo, rows.stop, dtype=np.int64) + int(first_route)
            query = None if asked is None else asked.rows(rows, n_routes, n_steps)
            if tabulated:  # the outcome's row of the linear table: no (R, N) likelihoods per step
                m0 = s.obs.models[0]
                codes = np.asarray(m0.encode(m0.select(obs[0], rows)), dtype=np.int64).reshape(k, n_steps)
                lik_t, _, _, tab_at, _ = self._tabulated_likelihood(0)
            for m in range(n_steps):
                if tabulated:
                    lik_rows, row_of, lik_at = lik_t, np.ascontiguousarray(codes[:, m]), tab_at
                else:
                    ll = s.obs.log_likelihood_many(obs, rows, m, k)
                    if np.isnan(ll).any() or np.isposinf(ll).any():
                        self._explain_bad_likelihood(obs, rows, m, 0)
                    lik_rows = scaled_exp_rows(ll)
                    row_of, lik_at = np.arange(k, dtype=np.int64), s.chain.loc
                mm = max(m - 1, 0)
                q_m = _NO_QUERY if query is None else np.ascontiguousarray(query[:, m])
                est[rows, m], pmax[rows, m], reinit[rows, m], pq = K.run_many(
                    states, logws, m == 0, s.chain.loc, s.start, self._start_cdf, s.chain.indptr, s.chain.indices,
                    s.w_fwd, s.trans.fwd["evidence"], np.ascontiguousarray(ev_all[:, mm]),
                    s.trans.fwd["conditional"], np.ascontiguousarray(cond_all[:, mm]), 0.0 if m == 0 else s.jump,
                    lik_rows, lik_at, row_of, self._scheme, self.ess_threshold, seed, ids, m, nodes, q_m)
                if p_query is not None:
                    p_query[rows, m] = pq
        out = {"estimates": est, "max_probability": pmax, "reinitialised": reinit}
        if asked is not None:
            out[asked.name] = p_query
        return BatchResult(out)

