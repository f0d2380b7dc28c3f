"""What the histogram and the particle filter share: models, the step-by-step interface, batch inputs."""

from __future__ import annotations

import copy
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from mapfilter._setup import FilterSetup, checked, per_model, scaled_exp, scaled_exp_rows
from mapfilter.belief import Belief
from mapfilter.motion import MotionModel
from maps.errors import DataError
from maps.location_graph import LocationGraph


class FilterBase:
    """A Bayes filter over a graph: motion model, observation models, transition models, prior.

    Subclasses implement :meth:`reset`, :meth:`step` and ``run_batch``.
    """

    #: memory the filter adds per filter state to its chain and setup (checked before anything is allocated)
    bytes_per_state: float = 0.0
    #: whether the filter steps a motion's along-road moves where it has them (:mod:`mapfilter.along_road`)
    along_road: bool = False

    def __init__(self, graph: LocationGraph, observations: Any = None, transitions: Any = None,
                 motion: MotionModel | None = None, prior: np.ndarray | None = None) -> None:
        self._tabulated: dict[int, tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]] = {}
        self.setup = FilterSetup(graph, motion, observations, transitions, prior,
                                 extra_per_state=self._extra_bytes_per_state(), what=type(self).__name__,
                                 along_road=self.along_road)
        self.graph = graph
        self.reset()

    def copy(self) -> FilterBase:
        """A filter sharing this one's models, chain and tables, with a belief of its own (for another thread)."""
        other = copy.copy(self)
        other._own_state()
        other.reset()
        return other

    def _own_state(self) -> None:
        """Detach the per-route state a shallow copy would share (subclasses)."""
        self._tabulated = dict(self._tabulated)

    def _extra_bytes_per_state(self) -> float:
        return float(self.bytes_per_state)

    def reset(self, prior: np.ndarray | None = None) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def step(self, observation: Any = None, between: Any = None) -> Belief:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def observation_models(self) -> list[Any]:
        return self.setup.obs.models

    @property
    def transition_models(self) -> list[Any]:
        return self.setup.trans.models

    @property
    def longest_move_m(self) -> float:
        """The longest path length of a move the motion model makes in one step, metres (NaN if unknown)."""
        if self.setup.road is not None:  # the along-road motion holds its moves itself (the chain is the identity)
            return self.setup.road.longest_m
        length = np.asarray(self.setup.chain.moves.length_m, dtype=np.float64)
        return float(np.nanmax(length)) if length.size and not np.isnan(length).all() else float("nan")

    def run(self, observations: Iterable[Any], between: Iterable[Any] | None = None) -> Iterator[Belief]:
        """Iterate :meth:`step` over a route (from the current belief); ``between[m-1]`` precedes ``observations[m]``."""
        between_list = None if between is None else list(between)
        for m, obs in enumerate(observations):
            yield self.step(obs, None if (m == 0 or between_list is None) else between_list[m - 1])

    def _step_tables(self, between: Any) -> tuple[np.ndarray, np.ndarray, float]:
        """Linear evidence and conditional tables of one step (ones when nothing is measured)."""
        tr = self.setup.trans
        if between is None or not tr.models:
            return np.ones(tr.table_size("evidence")), np.ones(tr.table_size("conditional")), 0.0
        logs = tr.log_tables(tr.measurements(between))
        ev, ev_hi = scaled_exp(logs["evidence"])
        cond, _ = scaled_exp(logs["conditional"])
        return ev, cond, ev_hi

    def _check_between(self, between: Any, n_routes: int, n_steps: int) -> list[Any] | None:
        tr = self.setup.trans
        if between is None or not tr.models:
            return None
        parts = per_model(between, len(tr.models), "between")
        for m, b in zip(tr.models, parts):
            if b is not None and m.batch_shape(b) != (n_routes, max(n_steps - 1, 0)):
                raise DataError(f"between: {type(m).__name__} expected ({n_routes}, {max(n_steps - 1, 0)}) "
                                f"measurements, got {m.batch_shape(b)}")
        return parts

    def _batch_tables(self, trans: list[Any] | None, rows: slice, n_rows: int, n_steps: int
                      ) -> tuple[np.ndarray, np.ndarray]:
        """(R, max(L-1, 1), C) linear evidence and conditional tables of a chunk of routes."""
        tr = self.setup.trans
        if trans is None or n_steps < 2:
            ones_ev, ones_cond, _ = self._step_tables(None)
            n_meas = max(n_steps - 1, 1)
            return (np.broadcast_to(ones_ev, (n_rows, n_meas, ones_ev.size)),
                    np.broadcast_to(ones_cond, (n_rows, n_meas, ones_cond.size)))
        logs = tr.log_tables_many(trans, rows, n_rows, n_steps - 1)
        return scaled_exp_rows(logs["evidence"]), scaled_exp_rows(logs["conditional"])

    def _explain_bad_likelihood(self, obs: list[Any], rows: slice, m: int, r: int) -> None:
        for model, b in zip(self.setup.obs.models, obs):
            part = model.select(b, rows, m)
            checked(model.log_likelihood_many(part, self.graph), (rows.stop - rows.start, self.graph.n_states),
                    model, "log_likelihood_many")
        raise DataError(f"observations: route {rows.start + r} step {m}: the summed log-likelihood holds NaN or +inf")

    def _tabulated_likelihood(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
        """Tabulated model ``k``: (K, C) likelihood per outcome (rows scaled to a maximum of 1 over the states),
        the log of each row's scale, each row averaged over the start prior, and where each filter state reads
        its column: ``lik_at`` and ``lik_direct`` of :func:`~mapfilter._histogram_kernel.step_route` (state ``j``
        reads column ``j`` when direct, else ``lik_at[j]``).

        The columns are the graph states (``lik_at`` the chain's locations) or, for a model held by classes of
        states on a large map (:meth:`~mapfilter._setup.ObservationSetup.reads_classes`), the classes (``lik_at``
        the class of each filter state): a 16-pattern BSD model's likelihood on a 10⁶-state map is then 16 × 16
        numbers, not a 128 MB table. On a small map the classes' rows are spread out over the graph states: the
        numbers of the full table, which is never built.
        """
        s = self.setup
        hit = self._tabulated.get(k)
        if hit is None:
            classed = s.obs.classed[k]
            log_t = np.asarray(s.obs.table(k) if classed is None else classed[1])
            # the scale of each outcome's row: its largest value over the states (over the classes that occur)
            occurs = None if classed is None else np.bincount(classed[0], minlength=log_t.shape[0]) > 0
            hi = (log_t if occurs is None else log_t[occurs]).max(axis=0)
            hi = np.where(np.isfinite(hi), hi, 0.0)
            lik_t = np.array(log_t.T, dtype=np.float64, order="C")  # a copy: the model's table stays its own
            lik_t -= hi[:, None]
            if occurs is not None:
                lik_t[:, ~occurs] = -np.inf  # no state reads them: 0 (nor may they overflow)
            np.exp(lik_t, out=lik_t)
            at, direct = s.chain.loc, s.identity
            if classed is not None and not s.obs.reads_classes(k):  # a small map: each state's row spread out
                lik_t = np.ascontiguousarray(lik_t[:, classed[0]])
            elif classed is not None:
                at, direct = (classed[0] if s.identity else classed[0][s.chain.loc]), False
            hit = (-1, lik_t, hi, np.zeros(lik_t.shape[0]), at, direct)
        if hit[0] != s.prior_version:
            weight = np.bincount(s.obs.classed[k][0], weights=s.start_graph, minlength=hit[1].shape[1]) \
                if s.obs.reads_classes(k) else s.start_graph
            hit = (s.prior_version, *hit[1:3], hit[1] @ weight, *hit[4:])
        self._tabulated[k] = hit
        return hit[1], hit[2], hit[3], hit[4], hit[5]
