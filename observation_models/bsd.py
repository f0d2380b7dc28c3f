"""Likelihoods of observed BSD bits (4 bits per location, order [front junction, right gap, back junction, left gap]).

* :class:`BSDModel` — Appendix A of the seed: ``P(d̂ | d) ∝ q^(4-h) (1-q)^h``.
* :class:`ConfusionBSDModel` — a 2×2 confusion per bit (TPR / TNR).
* :class:`RawConfusionBSDModel` — the confusion conditioned also on the *raw*
  map measurement behind each bit (distance to the junction, ray-cast gap run):
  a CNN rarely misses a junction 5 m ahead but often one 28 m ahead.

The last two are fitted from a labelled table (observed CNN bits against the
map bits of the same locations). **Fit them on another area than the one you
test on**: fitting on the test area itself uses the test ground truth
(leakage) and inflates accuracy.
"""

from __future__ import annotations

import numpy as np

from maps.errors import DataError
from maps.descriptors import N_BSD_BITS, PATTERN_BITS, bsd_codes, check_bsd
from maps.location_graph import LocationGraph
from observation_models.base import ObservationModel



class _BitTableModel(ObservationModel):
    """Shared machinery: a per-state, per-bit probability ``p1[s, k] = P(observed bit k = 1 | state s)``."""

    consumes = "bsd bits (4,) 0/1, order [front junction, right gap, back junction, left gap]"

    def p_one(self, graph: LocationGraph) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def table(self, graph: LocationGraph) -> np.ndarray:
        """(N, 16) log-likelihood of each of the 16 outcomes (code = Σ bit_k 2^k) at each state."""
        cached = getattr(self, "_cache", None)
        if cached is not None and cached[0] is graph:  # graphs are immutable: one table per graph
            return cached[1]
        p1 = np.clip(self.p_one(graph), 1e-12, 1 - 1e-12)
        lp1, lp0 = np.log(p1), np.log1p(-p1)
        table = lp0 @ (1 - PATTERN_BITS.T) + lp1 @ PATTERN_BITS.T
        table.flags.writeable = False
        self._cache = (graph, table)
        return table

    def encode(self, observations: np.ndarray) -> np.ndarray:
        return bsd_codes(observations)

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

    def __init__(self, q: float = 0.8) -> None:
        if not (0.5 <= float(q) <= 1.0):
            raise DataError(f"q: expected a classifier accuracy in [0.5, 1], got {q}")
        self.q = float(q)

    def p_one(self, graph: LocationGraph) -> np.ndarray:
        return np.where(graph.bsd == 1, self.q, 1.0 - self.q)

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

    def __repr__(self) -> str:
        return f"ConfusionBSDModel(tpr={np.round(self.tpr, 3).tolist()}, tnr={np.round(self.tnr, 3).tolist()})"


# raw map measurement behind each bit, and bin edges (metres for junctions, ray-cast run for gaps)
RAW_KEYS: tuple[str, ...] = ("dist_front_junction_m", "gap_run_max_right", "dist_back_junction_m", "gap_run_max_left")
JUNCTION_BINS = np.array([5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0001])
GAP_BINS = np.array([1.5, 5.0, 10.0, 20.0, 30.0, 40.0, 44.5])


def raw_categories(graph: LocationGraph) -> tuple[np.ndarray, int]:
    """(N, 4) category of each state's bits: map bit × bin of its raw measurement (last bin: missing).

    Returns the categories and the number of categories per bit.
    """
    n_bins = len(JUNCTION_BINS) + 1
    cats = np.empty((graph.n_states, N_BSD_BITS), dtype=np.int64)
    for k, key in enumerate(RAW_KEYS):
        edges = JUNCTION_BINS if k % 2 == 0 else GAP_BINS
        v = graph.raw.get(key)
        if v is None:
            b = np.full(graph.n_states, len(edges))
        else:
            b = np.where(np.isnan(v), len(edges), np.searchsorted(edges, np.nan_to_num(v, nan=0.0)))
        cats[:, k] = graph.bsd[:, k].astype(np.int64) * n_bins + np.minimum(b, len(edges))
    return cats, 2 * n_bins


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

    def __init__(self, p1: np.ndarray) -> None:
        p1 = np.asarray(p1, dtype=np.float64)
        if p1.ndim != 2 or p1.shape[0] != N_BSD_BITS or not np.all((p1 >= 0) & (p1 <= 1)):
            raise DataError(f"p1: expected (4, C) probabilities, got shape {p1.shape}")
        self.p1 = p1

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
        cats_all, obs_all, bits_all = [], [], []
        n_cat = 0
        for graph, observed_bits in pairs:
            obs = check_bsd(observed_bits, "observed bits")
            if obs.shape != (graph.n_states, N_BSD_BITS):
                raise DataError(f"fit: expected observed bits of shape {(graph.n_states, N_BSD_BITS)}, "
                                f"got {obs.shape}")
            cats, n_cat = raw_categories(graph)
            cats_all.append(cats)
            obs_all.append(obs)
            bits_all.append(graph.bsd)
        if not cats_all:
            raise DataError("fit: expected at least one training area")
        cats, obs = np.concatenate(cats_all), np.concatenate(obs_all)
        n_bins = n_cat // 2
        plain = ConfusionBSDModel.fit(np.concatenate(bits_all), obs, smoothing=smoothing)
        p1 = np.empty((N_BSD_BITS, n_cat))
        for k in range(N_BSD_BITS):
            base = np.where(np.arange(n_cat) // n_bins == 1, plain.tpr[k], 1.0 - plain.tnr[k])
            ones = np.bincount(cats[:, k], weights=obs[:, k], minlength=n_cat)
            count = np.bincount(cats[:, k], minlength=n_cat)
            denom = count + prior_strength
            p1[k] = np.where(denom > 0, (ones + prior_strength * base) / np.maximum(denom, 1e-300), base)
        return cls(p1)

    def p_one(self, graph: LocationGraph) -> np.ndarray:
        cats, n_cat = raw_categories(graph)
        if n_cat != self.p1.shape[1]:
            raise DataError(f"RawConfusionBSDModel: fitted with {self.p1.shape[1]} categories, graph gives {n_cat}")
        return self.p1[np.arange(N_BSD_BITS), cats]  # p1[k, cats[s, k]] for every state s, bit k

    def __repr__(self) -> str:
        return f"RawConfusionBSDModel({self.p1.shape[1]} categories per bit)"
