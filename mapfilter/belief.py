"""The belief a filter reports after each step, on sparse and dense maps alike."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from maps.geodesy import offset_latlon
from maps.location_graph import LocationGraph


@dataclass(frozen=True, eq=False)
class Belief:
    """Posterior over the graph states after one step.

    Attributes
    ----------
    probabilities
        (N,) posterior probability of each graph state (sums to 1, never NaN).
    step
        0-based index of the observation just absorbed.
    reinitialised
        True when the evidence excluded every state and the filter restarted from its prior.
    log_evidence
        ``log p(observation_t, measurement_t | past)`` (-inf when reinitialised).
    graph
        The graph the belief is over (needed for positions: :meth:`mode_position`).
    best
        The most probable state when the filter already knows it (else computed).

    Examples
    --------
    >>> import numpy as np
    >>> b = Belief(np.array([0.1, 0.7, 0.2]), step=0)
    >>> b.argmax, b.top_k(2)[0].tolist(), round(b.entropy, 3)
    (1, [1, 2], 0.802)
    """

    probabilities: np.ndarray
    step: int
    reinitialised: bool = False
    log_evidence: float = 0.0
    graph: LocationGraph | None = None
    best: int | None = None

    @property
    def argmax(self) -> int:
        """Most probable graph state (lowest index on ties)."""
        return int(np.argmax(self.probabilities)) if self.best is None else int(self.best)

    @property
    def max_probability(self) -> float:
        return float(self.probabilities[self.argmax])

    def top_k(self, k: int = 5) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` most probable states (descending) and their probabilities."""
        k = min(int(k), self.probabilities.shape[0])
        idx = np.argpartition(-self.probabilities, k - 1)[:k]
        idx = idx[np.lexsort((idx, -self.probabilities[idx]))]
        return idx, self.probabilities[idx]

    @functools.cached_property
    def entropy(self) -> float:
        """Shannon entropy of the posterior in nats."""
        p = self.probabilities[self.probabilities > 0]
        return float(-(p * np.log(p)).sum())

    @property
    def posterior(self) -> np.ndarray:
        """The (N,) posterior (alias of :attr:`probabilities`)."""
        return self.probabilities

    @property
    def log_posterior(self) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return np.log(self.probabilities)

    def mode(self, radius_m: float = 10.0) -> tuple[np.ndarray, float]:
        """States of the best mode (within ``radius_m`` of the most probable one) and the mode's mass."""
        g = self._graph()
        head = self.argmax
        if radius_m <= 0 or not g.positions_known:
            return np.array([head]), self.max_probability
        near = np.flatnonzero(np.sum((g.xy - g.xy[head]) ** 2, axis=1) <= radius_m * radius_m)
        return near, float(self.probabilities[near].sum())

    def mode_xy(self, radius_m: float = 10.0) -> np.ndarray:
        """(2,) posterior mean position (metres) of the best mode.

        The mean of the best mode, not of the whole posterior: a multi-modal
        belief would average to a point between the modes.
        """
        g = self._graph()
        near, mass = self.mode(radius_m)
        w = self.probabilities[near]
        if not mass > 0:
            return g.xy[self.argmax].copy()
        return (g.xy[near] * w[:, None]).sum(axis=0) / w.sum()

    def mode_position(self, radius_m: float = 10.0) -> np.ndarray:
        """(2,) latitude/longitude of the best mode's mean when the graph has them, else its metric xy."""
        g = self._graph()
        xy = self.mode_xy(radius_m)
        if g.latlon is None:
            return xy
        head = self.argmax
        return offset_latlon(g.latlon[head], xy - g.xy[head])  # metres → degrees about the most probable state

    def _graph(self) -> LocationGraph:
        if self.graph is None:
            raise ValueError("this belief carries no graph: positions are unknown")
        return self.graph
