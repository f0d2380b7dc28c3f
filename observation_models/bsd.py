"""Likelihoods of observed BSD bits (4 bits per location, order [front junction, right gap, back junction, left gap]).

* :class:`BSDModel` — Appendix A of the seed: ``P(d̂ | d) ∝ q^(4-h) (1-q)^h``.
* :class:`ConfusionBSDModel` — a 2×2 confusion per bit (TPR / TNR).
* :class:`RawConfusionBSDModel` — the confusion conditioned also on the *raw*
  map measurement behind each bit (distance to the junction, ray-cast gap run):
  a CNN rarely misses a junction 5 m ahead but often one 28 m ahead.
* :class:`JointBSDModel` — a 16 × 16 confusion of the whole pattern, so the
  errors of the four bits of one panorama may be correlated (a CNN that
  misses the junction ahead often misses the one behind too).

The last three are fitted from a labelled table (observed CNN bits against the
map bits of the same locations). **Fit them on another area than the one you
test on**: fitting on the test area itself uses the test ground truth
(leakage) and inflates accuracy. A CNN is not equally accurate everywhere, so
each fitted model can keep its *shape* and have its *level* set to a given
mean accuracy (``scaled_to_accuracy``; the thesis' q = 0.75): the accuracy
of the CNN on an unseen area is unknown, the calibration area's is not it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from maps.descriptors import N_BSD_BITS, PATTERN_BITS, bsd_codes, check_bsd
from maps.errors import DataError
from maps.location_graph import LocationGraph
from observation_models.base import ObservationModel
from observation_models.parameters import FreeParameter
from observation_models.values import numeric_array, real, shown


def _bits_log_table(p1: np.ndarray) -> np.ndarray:
    """(n, 16) log-likelihood of each observed code from (n, 4) per-bit ``P(observed bit = 1)`` (bits independent)."""
    p1 = np.clip(p1, 1e-12, 1 - 1e-12)
    lp1, lp0 = np.log(p1), np.log1p(-p1)
    return lp0 @ (1 - PATTERN_BITS.T) + lp1 @ PATTERN_BITS.T


class _BitTableModel(ObservationModel):
    """Shared machinery: a tabulated model of the 16 bit patterns, by default from a per-state, per-bit
    probability ``p1[s, k] = P(observed bit k = 1 | state s)`` (bits independent given the state)."""

    consumes = "bsd bits (4,) 0/1, order [front junction, right gap, back junction, left gap]"

    def p_one(self, graph: LocationGraph) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def p_one_by_pattern(self) -> np.ndarray | None:
        """(16, 4) ``P(observed bit k = 1 | the state's map pattern)`` when :meth:`p_one` depends on a state only
        through its four map bits (the model is then tabulated by pattern: :meth:`class_table`), else None."""
        return None

    def pattern_log_table(self) -> np.ndarray | None:
        """(16, 16) log-likelihood of each observed code (columns) given each map pattern (rows), or None when
        the likelihood depends on more than a state's map bits."""
        p1 = self.p_one_by_pattern() if self._written_with("p_one_by_pattern", "p_one") else None
        return None if p1 is None else _bits_log_table(p1)

    def _written_with(self, name: str, *others: str) -> bool:
        """Whether method ``name`` is defined at or below every one of ``others`` in this class's hierarchy: a
        subclass that overrides one of them (a user's own ``p_one``) is computed its way, state by state, and
        never bypassed by a class form written for its parent."""
        mro = type(self).__mro__

        def owner(attr: str) -> type:
            return next(c for c in mro if attr in c.__dict__)

        return all(issubclass(owner(name), owner(o)) for o in others)

    def _log_table(self, graph: LocationGraph) -> np.ndarray:
        """(N, 16) log-likelihood table, computed (``table`` caches it): by pattern where it can be (each row
        then is its pattern's, the filters' :meth:`class_table` exactly), else state by state."""
        rows = self.pattern_log_table()
        if rows is not None:
            return rows[bsd_codes(graph.bsd, "map bits")]
        return _bits_log_table(self.p_one(graph))

    def class_table(self, graph: LocationGraph) -> tuple[np.ndarray, np.ndarray] | None:
        """(the map pattern of each state as uint8, :meth:`pattern_log_table`), or None (see
        :meth:`~observation_models.base.ObservationModel.class_table`)."""
        rows = self.pattern_log_table() if self._written_with("pattern_log_table", "_log_table") else None
        if rows is None:
            return None
        return bsd_codes(graph.bsd, "map bits").astype(np.uint8), rows

    def table(self, graph: LocationGraph) -> np.ndarray:
        """(N, 16) log-likelihood of each of the 16 outcomes (code = Σ bit_k 2^k) at each state."""
        cached = getattr(self, "_cache", None)
        if cached is not None and cached[0] is graph:  # graphs are immutable: one table per graph
            return cached[1]
        table = self._log_table(graph)
        table.flags.writeable = False
        self._cache = (graph, table)
        return table

    def encode(self, observations: np.ndarray) -> np.ndarray:
        return bsd_codes(observations)

    def check_observation(self, observation: Any) -> np.ndarray:
        """Four bits 0/1 (a list or array; not ``true``/``false``, not text) as a (4,) uint8 array."""
        arr = numeric_array(observation, "bsd bits", "4 bits 0/1 [front, right, back, left]")
        if arr.shape != (N_BSD_BITS,):
            raise DataError(f"bsd bits: expected 4 bits 0/1 [front, right, back, left], got {shown(observation)}")
        return check_bsd(arr, "bsd bits")

    def log_likelihood(self, observation: np.ndarray, graph: LocationGraph) -> np.ndarray:
        obs = check_bsd(observation)
        if obs.ndim != 1:
            raise DataError(f"BSD observation: expected shape (4,), got {obs.shape}")
        return self.table(graph)[:, int(self.encode(obs))]

    def log_likelihood_many(self, observations: np.ndarray, graph: LocationGraph) -> np.ndarray:
        return self.table(graph)[:, self.encode(observations)].T

    def simulate(self, state: int, graph: LocationGraph, rng: np.random.Generator) -> np.ndarray:
        return self.simulate_many(np.array([state]), graph, rng)[0]

    def simulate_many(self, states: np.ndarray, graph: LocationGraph, rng: np.random.Generator) -> np.ndarray:
        """Observed bits at ``states`` (any shape): each map bit is kept with probability P(observed = map bit).

        One uniform per bit, drawn in one call, so virtual users are the same
        for every model that keeps bits with the same probabilities (for
        :class:`BSDModel` ``q``: each bit flipped with probability ``1 - q``).
        """
        states = np.asarray(states, dtype=np.int64)
        p1 = self.p_one(graph)[states]
        bits = graph.bsd[states]
        keep = np.where(bits == 1, p1, 1.0 - p1)
        return np.where(rng.random(bits.shape) < keep, bits, 1 - bits).astype(np.uint8)


class BSDModel(_BitTableModel):
    """All bits equally reliable with accuracy ``q``: ``log P = (4-h) log q + h log(1-q)``.

    Parameters
    ----------
    q
        Classifier accuracy, in [0.5, 1] (q = 1: only exact matches are possible; q = 0.5: the bits carry
        no information, as a simulated classifier at chance level).

    Examples
    --------
    >>> BSDModel(0.8).q
    0.8
    """

    FREE_PARAMETERS = (FreeParameter("q", 0.5, 1.0, search=(0.501, 0.999), log=False),)

    def __init__(self, q: float = 0.8) -> None:
        self.q = real(q, "q", "a classifier accuracy in [0.5, 1]", lambda v: 0.5 <= v <= 1.0)

    def p_one(self, graph: LocationGraph) -> np.ndarray:
        return np.where(graph.bsd == 1, self.q, 1.0 - self.q)

    def p_one_by_pattern(self) -> np.ndarray:
        return np.where(PATTERN_BITS == 1, self.q, 1.0 - self.q)

    def __repr__(self) -> str:
        return f"BSDModel(q={self.q:g})"


class ConfusionBSDModel(_BitTableModel):
    """A 2×2 confusion per bit: ``tpr[k] = P(obs 1 | map 1)``, ``tnr[k] = P(obs 0 | map 0)``.

    Examples
    --------
    >>> import numpy as np
    >>> m = ConfusionBSDModel.fit(np.array([[1, 0, 1, 0], [0, 1, 0, 1]]), np.array([[1, 0, 0, 0], [0, 1, 0, 1]]),
    ...                           smoothing=0)
    >>> m.tpr.tolist(), m.tnr.tolist()
    ([1.0, 1.0, 0.0, 1.0], [1.0, 1.0, 1.0, 1.0])
    """

    def __init__(self, tpr: np.ndarray, tnr: np.ndarray) -> None:
        for name, v in (("tpr", tpr), ("tnr", tnr)):
            arr = numeric_array(v, name, "4 probabilities in [0, 1] (one per bit)")
            if arr.shape not in ((), (N_BSD_BITS,)):
                raise DataError(f"{name}: expected 4 probabilities in [0, 1] (one per bit), got {shown(v)}")
        self.tpr = np.broadcast_to(np.asarray(tpr, dtype=np.float64), (N_BSD_BITS,)).copy()
        self.tnr = np.broadcast_to(np.asarray(tnr, dtype=np.float64), (N_BSD_BITS,)).copy()
        for name, v in (("tpr", self.tpr), ("tnr", self.tnr)):
            if not np.all((v >= 0) & (v <= 1)):
                raise DataError(f"{name}: expected probabilities in [0, 1], got {v.tolist()}")

    @classmethod
    def fit(cls, map_bits: np.ndarray, observed_bits: np.ndarray, smoothing: float = 1.0) -> ConfusionBSDModel:
        """Fit from a labelled table: ``observed_bits[i]`` seen where the map says ``map_bits[i]``.

        Fit on another area than the test area (fitting on the test area is leakage).
        ``smoothing`` is a Laplace pseudo-count per cell.
        """
        m, o = check_bsd(map_bits, "map bits"), check_bsd(observed_bits, "observed bits")
        if m.shape != o.shape:
            raise DataError(f"fit: map bits {m.shape} and observed bits {o.shape} differ in shape")
        pos, neg = m == 1, m == 0
        tpr = ((o == 1) & pos).sum(0) + smoothing
        tnr = ((o == 0) & neg).sum(0) + smoothing
        npos, nneg = pos.sum(0) + 2 * smoothing, neg.sum(0) + 2 * smoothing
        # a class never seen in training carries no information: 0.5
        return cls(np.where(npos > 0, tpr / np.maximum(npos, 1e-300), 0.5),
                   np.where(nneg > 0, tnr / np.maximum(nneg, 1e-300), 0.5))

    def p_one(self, graph: LocationGraph) -> np.ndarray:
        return np.where(graph.bsd == 1, self.tpr, 1.0 - self.tnr)

    def p_one_by_pattern(self) -> np.ndarray:
        return np.where(PATTERN_BITS == 1, self.tpr, 1.0 - self.tnr)

    def scaled_to_accuracy(self, q: float, map_bits: np.ndarray) -> ConfusionBSDModel:
        """The same confusion with each bit's mean accuracy on ``map_bits`` (the training table) set to ``q``.

        ``P(obs 1) = 0.5 + s_k (p - 0.5)`` with the factor ``s_k`` of
        :func:`accuracy_scale`: which bit value is more reliable is kept.
        """
        m = check_bsd(map_bits, "map bits")
        p = np.where(m == 1, self.tpr, 1.0 - self.tnr)
        s = accuracy_scale(p, m, q)
        return ConfusionBSDModel(0.5 + s * (self.tpr - 0.5), 0.5 + s * (self.tnr - 0.5))

    def __repr__(self) -> str:
        return f"ConfusionBSDModel(tpr={np.round(self.tpr, 3).tolist()}, tnr={np.round(self.tnr, 3).tolist()})"


# raw map measurement behind each bit, and bin edges (metres for junctions, ray-cast run for gaps)
RAW_KEYS: tuple[str, ...] = ("dist_front_junction_m", "gap_run_max_right", "dist_back_junction_m", "gap_run_max_left")
JUNCTION_BINS = np.array([5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0001])
GAP_BINS = np.array([1.5, 5.0, 10.0, 20.0, 30.0, 40.0, 44.5])


def raw_bin(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Bin of each raw value: ``searchsorted(edges, v)``; beyond the last edge and missing (NaN) share the last."""
    v = np.asarray(values, dtype=np.float64)
    return np.minimum(np.searchsorted(edges, np.nan_to_num(v, nan=np.inf)), len(edges))


def raw_table(graph: LocationGraph, states: np.ndarray | None = None) -> np.ndarray:
    """(n, 4) the raw measurement behind each bit (:data:`RAW_KEYS` order) at ``states`` (default all); NaN where
    the graph has no such measurement."""
    idx = np.arange(graph.n_states) if states is None else np.asarray(states, dtype=np.int64)
    cols = [graph.raw[k][idx] if k in graph.raw else np.full(len(idx), np.nan) for k in RAW_KEYS]
    return np.column_stack(cols).astype(np.float64) if len(idx) else np.empty((0, N_BSD_BITS))


def table_categories(map_bits: np.ndarray, raw: np.ndarray, junction_edges: np.ndarray = JUNCTION_BINS,
                     gap_edges: np.ndarray = GAP_BINS) -> tuple[np.ndarray, int]:
    """(n, 4) category ``map bit * n_bins + bin of the raw measurement`` of each bit, and categories per bit.

    ``raw`` is (n, 4) in :data:`RAW_KEYS` order; ``n_bins`` is one more than the
    longer edge list (the last bin: beyond the edges, or missing).
    """
    m = np.asarray(map_bits, dtype=np.int64)
    raw = np.asarray(raw, dtype=np.float64)
    if raw.shape != m.shape or m.ndim != 2 or m.shape[1] != N_BSD_BITS:
        raise DataError(f"raw measurements {raw.shape}: expected the shape of the map bits {m.shape} (n, 4)")
    edges = (np.asarray(junction_edges, dtype=np.float64), np.asarray(gap_edges, dtype=np.float64))
    n_bins = max(len(edges[0]), len(edges[1])) + 1
    cats = np.empty_like(m)
    for k in range(N_BSD_BITS):
        cats[:, k] = m[:, k] * n_bins + raw_bin(raw[:, k], edges[k % 2])
    return cats, 2 * n_bins


def raw_categories(graph: LocationGraph) -> tuple[np.ndarray, int]:
    """(N, 4) category of each state's bits: map bit × bin of its raw measurement (last bin: missing).

    Returns the categories and the number of categories per bit.
    """
    return table_categories(graph.bsd, raw_table(graph))


class RawConfusionBSDModel(_BitTableModel):
    """Per-bit ``P(obs 1 | map bit, bin of the raw map measurement)``, shrunk towards the plain confusion.

    The raw measurements are the graph's ``raw`` arrays (:data:`RAW_KEYS`);
    where a graph lacks them every state falls into the "missing" bin and the
    model is the plain per-bit confusion.

    Parameters
    ----------
    p1
        (4, C) probability of observing 1 for each bit and category (see :func:`raw_categories`).

    Examples
    --------
    >>> # fitted on one area, used on another (never on the area it was fitted on):
    >>> # model = RawConfusionBSDModel.fit(train.graph, train.observations("bsd:resnet18").query)
    """

    def __init__(self, p1: np.ndarray, junction_edges: np.ndarray = JUNCTION_BINS,
                 gap_edges: np.ndarray = GAP_BINS) -> None:
        p1 = numeric_array(p1, "p1", "(4, C) probabilities").astype(np.float64)
        if p1.ndim != 2 or p1.shape[0] != N_BSD_BITS or not np.all((p1 >= 0) & (p1 <= 1)):
            raise DataError(f"p1: expected (4, C) probabilities, got shape {p1.shape}")
        self.p1 = p1
        self.junction_edges = np.asarray(junction_edges, dtype=np.float64)
        self.gap_edges = np.asarray(gap_edges, dtype=np.float64)

    @classmethod
    def fit(cls, graph: LocationGraph, observed_bits: np.ndarray, prior_strength: float = 10.0,
            smoothing: float = 1.0) -> RawConfusionBSDModel:
        """Fit from the observed bits at every state of ``graph`` (a *training* area, not the test area).

        Each bin's estimate is shrunk towards the bit's plain confusion with
        ``prior_strength`` pseudo-observations, so sparse bins stay sensible;
        ``smoothing`` is the Laplace pseudo-count of that plain confusion.
        """
        return cls.fit_pooled([(graph, observed_bits)], prior_strength, smoothing)

    @classmethod
    def fit_pooled(cls, pairs: list[tuple[LocationGraph, np.ndarray]], prior_strength: float = 10.0,
                   smoothing: float = 1.0) -> RawConfusionBSDModel:
        """:meth:`fit` on several training areas at once: (graph, observed bits at every state) pairs."""
        for graph, observed_bits in pairs:
            if np.shape(observed_bits) != (graph.n_states, N_BSD_BITS):
                raise DataError(f"fit: expected observed bits of shape {(graph.n_states, N_BSD_BITS)}, "
                                f"got {np.shape(observed_bits)}")
        return cls.fit_states_pooled([(g, np.arange(g.n_states), o) for g, o in pairs], prior_strength, smoothing)

    @classmethod
    def fit_states(cls, graph: LocationGraph, states: np.ndarray, observed_bits: np.ndarray,
                   prior_strength: float = 10.0, smoothing: float = 1.0) -> RawConfusionBSDModel:
        """:meth:`fit` from bits observed at some states of ``graph`` (e.g. panoramas matched to a dense map).

        ``observed_bits[i]`` was seen at state ``states[i]`` of a *training* area's graph.
        """
        return cls.fit_states_pooled([(graph, states, observed_bits)], prior_strength, smoothing)

    @classmethod
    def fit_states_pooled(cls, triples: list[tuple[LocationGraph, np.ndarray, np.ndarray]],
                          prior_strength: float = 10.0, smoothing: float = 1.0) -> RawConfusionBSDModel:
        """:meth:`fit_states` on several training areas: (graph, states, observed bits) triples."""
        bits_all, raw_all, obs_all = [], [], []
        for graph, states, observed_bits in triples:
            obs = check_bsd(observed_bits, "observed bits")
            states = np.asarray(states, dtype=np.int64)
            if obs.shape != (len(states), N_BSD_BITS):
                raise DataError(f"fit: expected observed bits of shape {(len(states), N_BSD_BITS)}, got {obs.shape}")
            if states.size and (states.min() < 0 or states.max() >= graph.n_states):
                raise DataError(f"fit: states must index the {graph.n_states} states of {graph.name}")
            bits_all.append(graph.bsd[states])
            raw_all.append(raw_table(graph, states))
            obs_all.append(obs)
        if not bits_all:
            raise DataError("fit: expected at least one training area")
        return cls.fit_table(np.concatenate(bits_all), np.concatenate(raw_all), np.concatenate(obs_all),
                             prior_strength, smoothing)

    @classmethod
    def fit_table(cls, map_bits: np.ndarray, raw: np.ndarray, observed_bits: np.ndarray,
                  prior_strength: float = 10.0, smoothing: float = 1.0, junction_edges: np.ndarray = JUNCTION_BINS,
                  gap_edges: np.ndarray = GAP_BINS) -> RawConfusionBSDModel:
        """Fit from a labelled table: map bits, the raw measurements behind them (n, 4), the observed bits.

        Every fit of this model comes here (the graph-based ones build the
        table); the bins are :data:`JUNCTION_BINS` / :data:`GAP_BINS` unless given.
        """
        obs = check_bsd(observed_bits, "observed bits")
        bits = check_bsd(map_bits, "map bits")
        cats, n_cat = table_categories(bits, raw, junction_edges, gap_edges)
        n_bins = n_cat // 2
        plain = ConfusionBSDModel.fit(bits, obs, smoothing=smoothing)
        p1 = np.empty((N_BSD_BITS, n_cat))
        for k in range(N_BSD_BITS):
            base = np.where(np.arange(n_cat) // n_bins == 1, plain.tpr[k], 1.0 - plain.tnr[k])
            ones = np.bincount(cats[:, k], weights=obs[:, k], minlength=n_cat)
            count = np.bincount(cats[:, k], minlength=n_cat)
            denom = count + prior_strength
            p1[k] = np.where(denom > 0, (ones + prior_strength * base) / np.maximum(denom, 1e-300), base)
        return cls(p1, junction_edges, gap_edges)

    def p_one_table(self, map_bits: np.ndarray, raw: np.ndarray) -> np.ndarray:
        """(n, 4) ``P(obs 1)`` at the rows of a labelled table (map bits and their raw measurements)."""
        cats, n_cat = table_categories(map_bits, raw, self.junction_edges, self.gap_edges)
        if n_cat != self.p1.shape[1]:
            raise DataError(f"RawConfusionBSDModel: fitted with {self.p1.shape[1]} categories, table gives {n_cat}")
        return self.p1[np.arange(N_BSD_BITS)[None, :], cats]

    def p_one(self, graph: LocationGraph) -> np.ndarray:
        return self.p_one_table(graph.bsd, raw_table(graph))  # p1[k, category of bit k at state s]

    def class_table(self, graph: LocationGraph) -> tuple[np.ndarray, np.ndarray] | None:
        """States classed by their four bits' categories (map bit × bin of the raw measurement), as int32, and
        each class's row; None beyond 2³¹ classes (see
        :meth:`~observation_models.base.ObservationModel.class_table`)."""
        if not self._written_with("class_table", "p_one", "_log_table", "p_one_table"):
            return None
        cats, n_cat = table_categories(graph.bsd, raw_table(graph), self.junction_edges, self.gap_edges)
        if n_cat != self.p1.shape[1]:
            raise DataError(f"RawConfusionBSDModel: fitted with {self.p1.shape[1]} categories, table gives {n_cat}")
        if n_cat ** N_BSD_BITS >= 2 ** 31:
            return None
        key = cats[:, 0].astype(np.int64)
        for k in range(1, N_BSD_BITS):
            key = key * n_cat + cats[:, k]
        present, classes = np.unique(key, return_inverse=True)
        digits = np.empty((present.size, N_BSD_BITS), dtype=np.int64)
        for k in range(N_BSD_BITS - 1, -1, -1):
            present, digits[:, k] = np.divmod(present, n_cat)
        return classes.astype(np.int32), _bits_log_table(self.p1[np.arange(N_BSD_BITS)[None, :], digits])

    def _log_table(self, graph: LocationGraph) -> np.ndarray:
        classed = self.class_table(graph)
        if classed is None:
            return _bits_log_table(self.p_one(graph))
        return classed[1][classed[0]]  # each state its class's row: the filters' class_table exactly

    def scaled_to_accuracy(self, q: float, graph: LocationGraph, states: np.ndarray) -> RawConfusionBSDModel:
        """The same model with each bit's mean accuracy at ``states`` of ``graph`` (its training table) set to ``q``."""
        states = np.asarray(states, dtype=np.int64)
        s = accuracy_scale(self.p_one(graph)[states], graph.bsd[states], q)
        return RawConfusionBSDModel(np.clip(0.5 + s[:, None] * (self.p1 - 0.5), 0.0, 1.0), self.junction_edges,
                                    self.gap_edges)

    def __repr__(self) -> str:
        return f"RawConfusionBSDModel({self.p1.shape[1]} categories per bit)"


def accuracy_scale(p_one: np.ndarray, map_bits: np.ndarray, q: float) -> np.ndarray:
    """(4,) factor ``s`` such that ``0.5 + s (p_one - 0.5)`` has mean accuracy ``q`` per bit on these map bits.

    A model's accuracy at an observation is its probability of the map bit;
    ``p_one`` (n, 4) is ``P(obs 1)`` at the n rows of ``map_bits`` (n, 4).

    Raises
    ------
    DataError
        If ``q`` is not in (0.5, 1) or the model is no better than chance on some bit.
    """
    p, m = np.asarray(p_one, dtype=np.float64), np.asarray(map_bits)
    if p.shape != m.shape or p.ndim != 2 or len(p) == 0:
        raise DataError(f"accuracy_scale: expected P(obs 1) and map bits of one shape (n, 4), got {p.shape}, {m.shape}")
    acc = np.where(m == 1, p, 1.0 - p).mean(axis=0)
    if not (np.isfinite(q) and 0.5 < q < 1.0) or np.any(acc <= 0.5):
        raise DataError(f"accuracy_scale: expected 0.5 < q < 1 and a model better than chance, got q={q}, "
                        f"accuracy {np.round(acc, 3).tolist()}")
    # a factor above 1 may push a probability past 0 or 1: cap it where it would
    room = np.where(p > 0.5, (1.0 - 1e-6 - 0.5) / np.maximum(p - 0.5, 1e-12),
                    np.where(p < 0.5, (0.5 - 1e-6) / np.maximum(0.5 - p, 1e-12), np.inf)).min(axis=0)
    return np.minimum((q - 0.5) / (acc - 0.5), room)


class JointBSDModel(_BitTableModel):
    """``P(observed pattern | map pattern)``: a 16 × 16 confusion of the four bits together.

    Where :class:`ConfusionBSDModel` treats the bits of one panorama as
    independent, this keeps their correlations: CNN errors come together
    (both junction bits of a wide avenue, both gaps of a plaza).

    Parameters
    ----------
    confusion
        (16, 16) ``confusion[m, o] = P(observed code o | map code m)``; rows sum to 1
        (codes as :func:`maps.descriptors.bsd_codes`).

    Examples
    --------
    >>> import numpy as np
    >>> m = JointBSDModel.fit(np.array([[1, 0, 0, 0]] * 3), np.array([[1, 0, 0, 0]] * 3))
    >>> round(float(m.confusion[1, 1]), 3)  # 3 of 3 seen right, plus one pseudo-count in each of 16 cells
    0.211
    """

    def __init__(self, confusion: np.ndarray, label: str = "") -> None:
        c = numeric_array(confusion, "JointBSDModel", "a (16, 16) matrix of probabilities").astype(np.float64)
        if c.shape != (16, 16) or not np.all(np.isfinite(c)) or np.any(c < 0) or \
                not np.allclose(c.sum(axis=1), 1.0, atol=1e-9):
            raise DataError(f"JointBSDModel: expected a (16, 16) matrix of probabilities whose rows sum to 1, "
                            f"got shape {c.shape}")
        self.confusion = c
        self.label = label
        self._cache: tuple[LocationGraph, np.ndarray] | None = None

    @classmethod
    def fit(cls, map_bits: np.ndarray, observed_bits: np.ndarray, smoothing: float = 1.0) -> JointBSDModel:
        """Fit from a labelled table (``observed_bits[i]`` seen where the map says ``map_bits[i]``).

        ``smoothing`` pseudo-counts per cell (a map pattern never seen in
        training gets the uniform row). Fit on another area than the test area.
        """
        m, o = bsd_codes(map_bits, "map bits"), bsd_codes(observed_bits, "observed bits")
        if m.shape != o.shape:
            raise DataError(f"fit: map bits {np.shape(map_bits)} and observed bits {np.shape(observed_bits)} differ")
        if not (np.isfinite(smoothing) and smoothing > 0):
            raise DataError(f"fit: smoothing must be > 0 (every cell possible), got {smoothing}")
        counts = np.full((16, 16), float(smoothing))
        np.add.at(counts, (m, o), 1.0)
        return cls(counts / counts.sum(axis=1, keepdims=True))

    def bit_accuracy(self, map_bits: np.ndarray) -> np.ndarray:
        """(4,) mean probability of observing each map bit right, over the rows of ``map_bits`` (n, 4)."""
        m = bsd_codes(map_bits, "map bits")
        right = (PATTERN_BITS[:, None, :] == PATTERN_BITS[None, :, :])  # [map code, observed code, bit]
        per_code = np.einsum("mo,mok->mk", self.confusion, right)
        return per_code[m].mean(axis=0)

    def scaled_to_accuracy(self, q: float, map_bits: np.ndarray) -> JointBSDModel:
        """Shrunk towards the uniform pattern so that its mean bit accuracy on ``map_bits`` is ``q``.

        ``(1 - w) confusion + w / 16``: the weight is set by the accuracy; a
        model already below ``q`` is kept as fitted (never sharpened).
        """
        if not (np.isfinite(q) and 0.5 < q < 1.0):
            raise DataError(f"scaled_to_accuracy: expected 0.5 < q < 1, got {q}")
        acc = float(self.bit_accuracy(map_bits).mean())
        keep = min(1.0, (q - 0.5) / (acc - 0.5)) if acc > 0.5 else 1.0
        return JointBSDModel(keep * self.confusion + (1.0 - keep) / 16.0,
                             label=f"shrunk to mean accuracy {q:g} (weight {keep:.3f} on the fit)")

    def pattern_log_table(self) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return np.log(self.confusion)

    def simulate_many(self, states: np.ndarray, graph: LocationGraph, rng: np.random.Generator) -> np.ndarray:
        """Observed bits at ``states`` (any shape), each pattern drawn from its map pattern's row."""
        states = np.asarray(states, dtype=np.int64)
        cdf = np.cumsum(self.confusion, axis=1)[bsd_codes(graph.bsd[states], "map bits")]
        u = rng.random(states.shape)[..., None]
        code = np.minimum((u > cdf).sum(axis=-1), 15)
        return PATTERN_BITS[code].copy()

    def __repr__(self) -> str:
        extra = f", {self.label}" if self.label else ""
        return f"JointBSDModel(16x16 confusion{extra})"
