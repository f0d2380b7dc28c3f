"""Per-step summaries of a filter run: pluggable collectors, as ``particles``' ``collect=[...]``.

``run_batch(..., collect=[Estimate(), ModeMean(10.0), Entropy()])`` returns a
:class:`BatchResult` mapping each collector's name to an (R, L, ...) array.
The default (estimate, its probability, reinitialised) is computed inside the
numba kernels, and so is :class:`StateProbability` (the posterior of given
states, e.g. the true ones: the log score a calibration maximises); any other
collector needs the whole belief, so the routes then run step by step through
the filter's :meth:`step`. A collector is one small class: a ``name``, and
``value(belief)`` for one step (``value_at(belief, route, step)`` when it
needs to know which).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mapfilter.belief import Belief
from maps.errors import DataError


class BatchResult(dict):
    """Collected summaries, name → (R, L, ...) array; the names are also attributes.

    Examples
    --------
    >>> r = BatchResult({"estimates": np.zeros((2, 3))})
    >>> r.estimates.shape
    (2, 3)
    """

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError:
            raise AttributeError(f"no collected summary {name!r}; collected: {sorted(self)}") from None


class Collector:
    """Base collector: ``value(belief)`` per step; ``in_kernel`` ones the batch kernels compute themselves."""

    name = "value"
    in_kernel = False

    def value(self, belief: Belief) -> Any:  # pragma: no cover - abstract
        raise NotImplementedError

    def value_at(self, belief: Belief, route: int, step: int) -> Any:
        """The value at ``step`` of ``route`` (default: :meth:`value`, which needs only the belief)."""
        return self.value(belief)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class Estimate(Collector):
    """The most probable graph state."""

    name, in_kernel = "estimates", True

    def value(self, belief: Belief) -> int:
        return belief.argmax


class MaxProbability(Collector):
    """The posterior probability of the most probable graph state."""

    name, in_kernel = "max_probability", True

    def value(self, belief: Belief) -> float:
        return belief.max_probability


class Reinitialised(Collector):
    """Whether the step restarted from the prior (the evidence excluded every state)."""

    name, in_kernel = "reinitialised", True

    def value(self, belief: Belief) -> bool:
        return belief.reinitialised


class StateProbability(Collector):
    """The posterior probability of given graph states, one per route and step: ``states`` (R, L).

    With the true states this is what a proper scoring rule scores: the mean
    of its log over every step is the log score of the filter's posterior
    (:mod:`evaluation.calibration.through_filter` fits models by it). It is
    the whole posterior's (:meth:`~mapfilter.belief.Belief.posterior_of`): a
    state an active set dropped keeps its share of the background, the mass
    the filter holds spread like its prior, rather than 0. The histogram and
    particle filters compute it inside their batch kernels.

    Examples
    --------
    >>> c = StateProbability(np.array([[0, 1]]))
    >>> c.value_at(Belief(np.array([0.25, 0.75]), step=1), route=0, step=1)
    0.75
    """

    name, in_kernel = "state_probability", True

    def __init__(self, states: np.ndarray) -> None:
        st = np.asarray(states)
        if st.ndim != 2 or st.dtype.kind not in "iu" or (st.size and st.min() < 0):
            raise DataError(f"StateProbability: expected (routes, steps) graph states >= 0, got {st.dtype} "
                            f"{st.shape}")
        self.states = np.ascontiguousarray(st, dtype=np.int64)

    def value(self, belief: Belief) -> float:  # pragma: no cover - needs the route and step
        raise TypeError("StateProbability needs the route and step: value_at(belief, route, step)")

    def value_at(self, belief: Belief, route: int, step: int) -> float:
        return belief.posterior_of(int(self.states[route, step]))

    def rows(self, rows: slice, n_routes: int, n_steps: int) -> np.ndarray:
        """The states of the routes ``rows`` (checked against the batch's shape)."""
        if self.states.shape != (n_routes, n_steps):
            raise DataError(f"StateProbability: {self.states.shape} states for a batch of ({n_routes}, {n_steps}) "
                            "observations")
        return self.states[rows]


def kernel_query(collect: Sequence[Collector] | None) -> StateProbability | None:
    """The :class:`StateProbability` among in-kernel collectors, if asked (at most one)."""
    asked = [c for c in (collect or ()) if isinstance(c, StateProbability)]
    if len(asked) > 1:
        raise DataError("collect: give at most one StateProbability")
    return asked[0] if asked else None


class ModeMean(Collector):
    """Position of the best mode: the posterior mean within ``radius_m`` of the most probable state.

    Latitude/longitude when the graph has them, else metric xy.
    """

    name = "mode_position"

    def __init__(self, radius_m: float = 10.0) -> None:
        self.radius_m = float(radius_m)

    def value(self, belief: Belief) -> np.ndarray:
        return belief.mode_position(self.radius_m)


class TopK(Collector):
    """The ``k`` most probable states and their probabilities, as (k, 2) [state, probability] rows."""

    name = "top_k"

    def __init__(self, k: int = 5) -> None:
        self.k = int(k)

    def value(self, belief: Belief) -> np.ndarray:
        idx, p = belief.top_k(self.k)
        out = np.full((self.k, 2), np.nan)
        out[: idx.size, 0], out[: idx.size, 1] = idx, p
        return out


class Entropy(Collector):
    """Shannon entropy of the posterior (nats)."""

    name = "entropy"

    def value(self, belief: Belief) -> float:
        return belief.entropy


class LogEvidence(Collector):
    """``log p(observation_t | past)`` (-inf at a restart)."""

    name = "log_evidence"

    def value(self, belief: Belief) -> float:
        return belief.log_evidence


DEFAULT_COLLECTORS: tuple[Collector, ...] = (Estimate(), MaxProbability(), Reinitialised())


def collect_steps(filt: Any, observations: list[Any], between: list[Any] | None, n_routes: int, n_steps: int,
                  collectors: Sequence[Collector]) -> BatchResult:
    """Run every route through ``filt.reset()`` / ``filt.step()`` and apply the collectors after each step."""
    obs_models = filt.observation_models
    trans_models = filt.transition_models
    single_obs, single_trans = len(obs_models) == 1, len(trans_models) == 1
    values: dict[str, list[list[Any]]] = {c.name: [] for c in collectors}
    for r in range(n_routes):
        filt.reset()
        rows: dict[str, list[Any]] = {c.name: [] for c in collectors}
        for m in range(n_steps):
            o = [model.item(b, r, m) for model, b in zip(obs_models, observations)]
            t: Any = None
            if m > 0 and between is not None:
                t = [None if b is None else model.item(b, r, m - 1) for model, b in zip(trans_models, between)]
                t = t[0] if single_trans else t
            belief = filt.step(o[0] if single_obs else o, t)
            for c in collectors:
                rows[c.name].append(c.value_at(belief, r, m))
        for c in collectors:
            values[c.name].append(rows[c.name])
    return BatchResult({name: np.asarray(v) for name, v in values.items()})
