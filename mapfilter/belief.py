"""The belief a filter reports after each step, on sparse and dense maps alike.

A belief is either dense — one probability per graph state — or held on its
*support*, the states with mass (an active-set step of the histogram filter,
the particles' states): then every summary (best state, top-k, entropy, the
best mode's mean position) costs the support, not the map, and the (N,)
vector is only built when asked for (:attr:`Belief.probabilities`).
"""

from __future__ import annotations

import functools
import weakref

import numpy as np
from scipy.spatial import cKDTree

from maps.geodesy import offset_latlon
from maps.location_graph import LocationGraph

_TREES: weakref.WeakKeyDictionary[LocationGraph, cKDTree] = weakref.WeakKeyDictionary()


def _tree(graph: LocationGraph) -> cKDTree:
    """The k-d tree of a graph's positions (built once per graph)."""
    tree = _TREES.get(graph)
    if tree is None:
        tree = _TREES[graph] = cKDTree(graph.xy)
    return tree


class Belief:
    """Posterior over the graph states after one step.

    Parameters
    ----------
    probabilities
        (N,) posterior probability of each graph state (sums to 1, never NaN); or None with ``support``.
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
    support
        ``(states, probabilities)``: the states holding mass (ascending) and
        theirs (summing to 1); every other state has probability 0.
    n_states
        N, with ``support`` (default: the graph's).
    outside_mass
        Share of the filter's mass outside the states the belief holds
        (dropped below an active-set threshold, or the jump's mass spread over
        the prior); 0 for the exact filter. ``probabilities`` and
        :meth:`probability_of` are the held states' shares among themselves;
        :meth:`posterior_of` and :attr:`max_probability` count it.
    background
        (N,) the distribution that ``outside_mass`` is assumed spread over (the
        filter's prior over graph states), read by :meth:`posterior_of`; None
        when nothing is left out.
    scale
        With ``probabilities``: they are ``probabilities · scale`` (unnormalised
        weights, normalised when first read: a filter hands over its buffer, no copy per step).

    Examples
    --------
    >>> import numpy as np
    >>> b = Belief(np.array([0.1, 0.7, 0.2]), step=0)
    >>> b.argmax, b.top_k(2)[0].tolist(), round(b.entropy, 3)
    (1, [1, 2], 0.802)
    >>> s = Belief(step=0, support=(np.array([1, 2]), np.array([0.7, 0.3])), n_states=5)
    >>> s.argmax, s.probabilities.tolist()
    (1, [0.0, 0.7, 0.3, 0.0, 0.0])
    """

    def __init__(self, probabilities: np.ndarray | None = None, step: int = 0, reinitialised: bool = False,
                 log_evidence: float = 0.0, graph: LocationGraph | None = None, best: int | None = None,
                 support: tuple[np.ndarray, np.ndarray] | None = None, n_states: int | None = None,
                 outside_mass: float = 0.0, scale: float = 1.0, background: np.ndarray | None = None) -> None:
        if (probabilities is None) == (support is None):
            raise ValueError("Belief: give either probabilities or support")
        self.step, self.reinitialised, self.log_evidence = step, reinitialised, log_evidence
        self.graph, self.best, self.outside_mass = graph, best, float(outside_mass)
        self.background = background
        self._dense = probabilities
        self._scale = float(scale)
        self._support = support
        self._modes: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._around: dict[float, np.ndarray] = {}
        if support is not None:
            n = n_states if n_states is not None else (graph.n_states if graph is not None else None)
            if n is None:
                raise ValueError("Belief: a support needs n_states or a graph")
            self._n = int(n)
        else:
            self._n = int(np.shape(probabilities)[0])

    # ------------------------------------------------------------------ the distribution
    @property
    def n_states(self) -> int:
        return self._n

    @property
    def is_sparse(self) -> bool:
        """True when the belief is held on its support (the (N,) vector is built on demand)."""
        return self._support is not None

    @property
    def support(self) -> tuple[np.ndarray, np.ndarray]:
        """The states with non-zero probability (ascending) and their probabilities."""
        if self._support is None:
            p = self.probabilities
            idx = np.flatnonzero(p)
            self._support = (idx, p[idx])
        return self._support

    @functools.cached_property
    def probabilities(self) -> np.ndarray:
        """(N,) posterior probability of each graph state."""
        if self._dense is not None:
            return self._dense if self._scale == 1.0 else self._dense * self._scale
        idx, p = self._support  # type: ignore[misc]
        out = np.zeros(self._n)
        out[idx] = p
        return out

    @property
    def posterior(self) -> np.ndarray:
        """The (N,) posterior (alias of :attr:`probabilities`)."""
        return self.probabilities

    @property
    def argmax(self) -> int:
        """Most probable graph state (lowest index on ties)."""
        if self.best is not None:
            return int(self.best)
        if self._dense is not None:
            return int(np.argmax(self._dense))
        idx, p = self._support  # type: ignore[misc]
        return int(idx[np.argmax(p)]) if idx.size else 0

    @property
    def max_probability(self) -> float:
        """The probability of :attr:`argmax` in the filter's whole posterior (:meth:`posterior_of`).

        What a robot would act on: the states the belief holds are reported
        at their share of the filter's mass, not as if they held all of it.
        """
        return self.posterior_of(self.argmax)

    def probability_of(self, state: int) -> float:
        """The posterior probability of one graph state (costs the support, not the map, when sparse)."""
        if not 0 <= state < self._n:
            raise IndexError(f"state {state} outside 0..{self._n - 1}")
        if self._dense is not None:
            return float(self._dense[state] * self._scale)
        idx, p = self._support  # type: ignore[misc]
        k = np.searchsorted(idx, state)
        return float(p[k]) if k < idx.size and idx[k] == state else 0.0

    def posterior_of(self, state: int) -> float:
        """The probability of one graph state in the filter's whole posterior, the left-out mass counted.

        :meth:`probability_of` is the state's share among the states the
        belief holds; they hold ``1 - outside_mass`` of the filter's mass, and
        the rest is spread like :attr:`background`. This is the probability a
        proper score reads (:class:`~mapfilter.collect.StateProbability`): a
        state dropped from an active set keeps its share of the background
        instead of a probability of 0.
        """
        p = self.probability_of(state)
        if self.outside_mass <= 0.0 or self.background is None:
            return p
        return p * (1.0 - self.outside_mass) + self.outside_mass * float(self.background[state])

    def top_k(self, k: int = 5) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` most probable states (descending; lowest index first on ties) and their probabilities."""
        k = min(int(k), self._n)
        if self._dense is not None or self._support[0].size < k:  # type: ignore[index]
            p_all = self.probabilities
            idx = np.argpartition(-p_all, k - 1)[:k]
            idx = idx[np.lexsort((idx, -p_all[idx]))]
            return idx, p_all[idx]
        states, p = self._support  # type: ignore[misc]
        pick = np.argpartition(-p, k - 1)[:k] if k < p.size else np.arange(p.size)
        pick = pick[np.lexsort((states[pick], -p[pick]))]
        return states[pick], p[pick]

    @functools.cached_property
    def entropy(self) -> float:
        """Shannon entropy of the posterior in nats."""
        # a dense belief is read as it is: building its support first (a search for the non-zero states and a
        # gather) cost half of the entropy on a 36,594-state map, a tenth of a live step (measured)
        p = self.support[1] if self._support is not None else self.probabilities
        if p.size == 0 or not p.min() > 0.0:
            p = p[p > 0]  # (with a jump every state holds mass: then no copy, 29 instead of 48 µs on that map)
        x = np.log(p)
        x *= p
        return float(-x.sum())

    # ------------------------------------------------------------------ positions
    def _around_head(self, radius_m: float) -> np.ndarray:
        """Every graph state within ``radius_m`` of the most probable one, held or not (ascending): the graph's
        k-d tree asked near the head, then the exact test (squared distance ≤ r²) that the support gets too."""
        hit = self._around.get(radius_m)
        if hit is None:
            g = self._graph()
            head = self.argmax
            cand = np.sort(np.asarray(_tree(g).query_ball_point(g.xy[head], radius_m * (1 + 1e-9) + 1e-9),
                                      dtype=np.int64))
            self._around[radius_m] = hit = cand[np.sum((g.xy[cand] - g.xy[head]) ** 2, axis=1) <= radius_m * radius_m]
        return hit

    def _near_head(self, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
        """The states with mass within ``radius_m`` of the most probable one (ascending) and their probabilities.

        A dense belief reads the states around the head (:meth:`_around_head`)
        instead of the whole map; a support gets the same exact test, so both
        give the same states.
        """
        hit = self._modes.get(radius_m)
        if hit is not None:
            return hit
        if self._dense is not None and self._support is None:
            cand = self._around_head(radius_m)
            p = self._dense[cand] * self._scale if self._scale != 1.0 else self._dense[cand]
            hit = (cand[p != 0], p[p != 0])
        else:
            g = self._graph()
            cand, p = self.support
            near = np.sum((g.xy[cand] - g.xy[self.argmax]) ** 2, axis=1) <= radius_m * radius_m
            hit = (cand[near], p[near])
        self._modes[radius_m] = hit
        return hit

    def mode(self, radius_m: float = 10.0) -> tuple[np.ndarray, float]:
        """States of the best mode (within ``radius_m`` of the most probable one, holding mass) and its mass.

        The mass is the whole posterior's, as :attr:`max_probability`: the held
        states' at ``1 - outside_mass``, plus the background's share over
        every state within the radius.
        """
        g = self._graph()
        head = self.argmax
        if radius_m <= 0 or not g.positions_known:
            return np.array([head]), self.max_probability
        idx, w = self._near_head(radius_m)
        if self.outside_mass <= 0.0 or self.background is None:
            return idx, float(w.sum())
        around = self.background[self._around_head(radius_m)].sum()
        return idx, float(w.sum() * (1.0 - self.outside_mass) + self.outside_mass * around)

    def mode_xy(self, radius_m: float = 10.0) -> np.ndarray:
        """(2,) posterior mean position (metres) of the best mode.

        The mean of the best mode, not of the whole posterior: a multi-modal
        belief would average to a point between the modes.
        """
        g = self._graph()
        head = self.argmax
        if radius_m <= 0 or not g.positions_known:
            return g.xy[head].copy()
        idx, w = self._near_head(radius_m)
        if not w.sum() > 0:
            return g.xy[head].copy()
        return (g.xy[idx] * w[:, None]).sum(axis=0) / w.sum()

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

    def __repr__(self) -> str:
        kind = f"support of {self.support[0].size:,}" if self.is_sparse else "dense"
        return (f"Belief(step={self.step}, argmax={self.argmax}, p={self.max_probability:.3g}, {kind} over "
                f"{self._n:,} states{', reinitialised' if self.reinitialised else ''})")
