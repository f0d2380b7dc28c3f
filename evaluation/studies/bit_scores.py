"""How well observed bits fit map bits: agreement, held-out log-likelihood, a confusion conditioned on raw measurements.

All functions take labelled tables: ``map_bits`` (n, 4) of the map state each
observation was matched to, ``observed`` (n, 4) bits, and, for the raw
conditioned model, the map's raw measurement behind each bit (distance to the
junction ahead / behind, longest run of free rays right / left).

Log-likelihoods are natural logs per bit (nats), averaged over observations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maps.errors import DataError
from observation_models.bsd import GAP_BINS, JUNCTION_BINS, ConfusionBSDModel, RawConfusionBSDModel, table_categories
from observation_models.bsd import RAW_KEYS as BSD_RAW_KEYS
from observation_models.bsd import accuracy_scale as bsd_accuracy_scale
from observation_models.bsd import raw_bin as bsd_raw_bin

N_BITS = 4
EPS = 1e-6  # probabilities are clipped to [EPS, 1 - EPS] before the log

# raw measurement behind each bit, in bit order [front junction, right gap, back junction, left gap]
RAW_KEYS: tuple[str, ...] = BSD_RAW_KEYS


def _check(map_bits: np.ndarray, observed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    m, o = np.asarray(map_bits), np.asarray(observed)
    if m.ndim != 2 or m.shape[1] != N_BITS or m.shape != o.shape:
        raise DataError(f"expected map and observed bits of one shape (n, {N_BITS}), got {m.shape} and {o.shape}")
    return m.astype(np.int64), o.astype(np.int64)


def agreement(map_bits: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """(4,) share of observations whose bit equals the map bit (NaN with no observation)."""
    m, o = _check(map_bits, observed)
    return (m == o).mean(axis=0) if len(m) else np.full(N_BITS, np.nan)


def bernoulli_log_likelihood(p_one: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """(n, 4) ``log P(observed)`` for bits with ``P(1) = p_one`` (clipped to [EPS, 1 - EPS])."""
    p = np.clip(np.asarray(p_one, dtype=np.float64), EPS, 1.0 - EPS)
    o = np.asarray(observed)
    return np.where(o == 1, np.log(p), np.log1p(-p))


def fixed_q_p_one(map_bits: np.ndarray, q: float) -> np.ndarray:
    """(n, 4) ``P(obs 1)`` when every bit is right with probability ``q``."""
    return np.where(np.asarray(map_bits) == 1, q, 1.0 - q)


def fit_confusion(map_bits: np.ndarray, observed: np.ndarray, smoothing: float = 1.0) -> np.ndarray:
    """(2, 4) ``P(obs 1 | map bit b)`` per bit: :meth:`observation_models.bsd.ConfusionBSDModel.fit` as a table.

    Row 0 is ``1 - TNR``, row 1 the TPR.
    """
    m, o = _check(map_bits, observed)
    model = ConfusionBSDModel.fit(m, o, smoothing=smoothing)
    return np.stack([1.0 - model.tnr, model.tpr])


def accuracy_scale(p_one: np.ndarray, map_bits: np.ndarray, q: float) -> np.ndarray:
    """(4,) factor ``s`` such that ``0.5 + s (p_one - 0.5)`` has mean accuracy ``q`` per bit on these map bits:
    :func:`observation_models.bsd.accuracy_scale`, the factor the trial's scaled models use (capped where it
    would push a probability past 0 or 1).

    Scaling keeps a fitted model's *shape* (which states are more or less
    reliable) and sets its overall *level* to a given accuracy, e.g. the
    thesis' q = 0.75, for an area whose CNN may be less accurate than the
    calibration area's.
    """
    return bsd_accuracy_scale(p_one, map_bits, q)


def scale_p_one(p_one: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``0.5 + scale (p_one - 0.5)``, clipped to [EPS, 1 - EPS]."""
    return np.clip(0.5 + np.asarray(scale) * (np.asarray(p_one, dtype=np.float64) - 0.5), EPS, 1.0 - EPS)


def confusion_p_one(table: np.ndarray, map_bits: np.ndarray) -> np.ndarray:
    """(n, 4) ``P(obs 1)`` under a fitted (2, 4) confusion."""
    m = np.asarray(map_bits, dtype=np.int64)
    return table[m, np.arange(N_BITS)[None, :]]


def spatial_folds(xy: np.ndarray, n_folds: int = 5, block_m: float = 200.0, seed: int = 0) -> np.ndarray:
    """(n,) fold of each point: square blocks of ``block_m`` metres dealt at random to ``n_folds`` folds.

    Neighbouring panoramas see the same street, so they are held out together.
    """
    xy = np.asarray(xy, dtype=np.float64)
    if n_folds < 2:
        raise DataError(f"n_folds {n_folds}: expected at least 2")
    if not np.isfinite(block_m) or block_m <= 0:
        raise DataError(f"block_m {block_m}: expected a positive size in metres")
    cell = np.floor((xy - xy.min(axis=0, initial=0.0)) / block_m).astype(np.int64)
    _, block = np.unique(cell, axis=0, return_inverse=True)
    block = block.ravel()
    n_blocks = int(block.max(initial=-1)) + 1
    deal = np.random.default_rng(seed).permutation(n_blocks) % n_folds
    return deal[block]


def cv_log_likelihood(map_bits: np.ndarray, observed: np.ndarray, matched: np.ndarray, folds: np.ndarray,
                      smoothing: float = 1.0) -> np.ndarray:
    """(n, 4) held-out ``log P(observed bit)``: per-bit confusion fitted on the other folds.

    An observation with no matched map state (``matched`` False; its map bits
    are ignored) is scored by the bit's marginal rate on the other folds: a
    map that has no state there tells nothing about it. So candidates that
    match different panoramas are compared on the same set.
    """
    m, o = _check(map_bits, observed)
    matched = np.asarray(matched, dtype=bool)
    folds = np.asarray(folds)
    if matched.shape != (len(m),) or folds.shape != (len(m),):
        raise DataError(f"matched and folds: expected shape ({len(m)},), got {matched.shape} and {folds.shape}")
    out = np.empty((len(m), N_BITS))
    for f in np.unique(folds):
        test, train = folds == f, folds != f
        fit = train & matched
        table = fit_confusion(m[fit], o[fit], smoothing)
        marginal = (o[train].sum(axis=0) + smoothing) / (train.sum() + 2.0 * smoothing)
        p = np.where(matched[test, None], confusion_p_one(table, m[test]), marginal[None, :])
        out[test] = bernoulli_log_likelihood(p, o[test])
    return out


def marginal_cv_log_likelihood(observed: np.ndarray, folds: np.ndarray, smoothing: float = 1.0) -> np.ndarray:
    """(n, 4) held-out log-likelihood under each bit's marginal rate alone (no map)."""
    o = np.asarray(observed, dtype=np.int64)
    return cv_log_likelihood(np.zeros_like(o), o, np.zeros(len(o), dtype=bool), folds, smoothing)


def block_standard_error(values: np.ndarray, folds: np.ndarray) -> float:
    """Standard error of the mean of ``values`` (n,) treating each fold as one sample (jackknife over folds)."""
    values, folds = np.asarray(values, dtype=np.float64), np.asarray(folds)
    ids = np.unique(folds)
    if len(ids) < 2:
        return float("nan")
    loo = np.array([values[folds != f].mean() for f in ids])
    k = len(ids)
    return float(np.sqrt((k - 1) / k * np.sum((loo - loo.mean()) ** 2)))


# ------------------------------------------------------------- raw-conditioned confusion
@dataclass(frozen=True)
class RawBins:
    """Bin edges of the raw measurement behind the junction bits (metres) and the gap bits (free-ray runs).

    A value ``v`` falls in bin ``searchsorted(edges, v)`` (so bin ``i`` is
    ``(edges[i-1], edges[i]]``); values beyond the last edge and missing values
    (NaN: no junction within the search range) share the last bin,
    ``len(edges)`` -- the semantics of :func:`observation_models.bsd.raw_categories`.
    """

    name: str
    junction_edges: tuple[float, ...]
    gap_edges: tuple[float, ...]

    def edges(self, bit: int) -> np.ndarray:
        """Edges of bit ``bit`` (junction bits 0 and 2, gap bits 1 and 3)."""
        return np.asarray(self.junction_edges if bit % 2 == 0 else self.gap_edges, dtype=np.float64)

    @property
    def n_bins(self) -> int:
        """Bins per map bit value (the larger of the two edge lists plus the missing bin)."""
        return max(len(self.junction_edges), len(self.gap_edges)) + 1


# the bins of observation_models.bsd (JUNCTION_BINS, GAP_BINS) at the time of the study
LEAD_BINS = RawBins("observation_models.bsd bins", tuple(JUNCTION_BINS.tolist()), tuple(GAP_BINS.tolist()))


def raw_bin(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(n,) bin of each raw value (see :class:`RawBins`; :func:`observation_models.bsd.raw_bin`)."""
    return bsd_raw_bin(values, edges)


def raw_categories(map_bits: np.ndarray, raw: np.ndarray, bins: RawBins) -> np.ndarray:
    """(n, 4) category ``map bit * n_bins + bin`` of each bit (``raw`` is (n, 4) in :data:`RAW_KEYS` order)."""
    return table_categories(map_bits, raw, bins.junction_edges, bins.gap_edges)[0]


def fit_raw_confusion(map_bits: np.ndarray, raw: np.ndarray, observed: np.ndarray, bins: RawBins,
                      prior_strength: float = 10.0, smoothing: float = 1.0) -> np.ndarray:
    """(4, 2 * n_bins) ``P(obs 1 | map bit, bin of the raw measurement)``, shrunk towards the plain confusion:
    :meth:`observation_models.bsd.RawConfusionBSDModel.fit_table` with the study's bins."""
    m, o = _check(map_bits, observed)
    return RawConfusionBSDModel.fit_table(m, raw, o, prior_strength, smoothing, bins.junction_edges,
                                          bins.gap_edges).p1


def raw_p_one(p1: np.ndarray, map_bits: np.ndarray, raw: np.ndarray, bins: RawBins) -> np.ndarray:
    """(n, 4) ``P(obs 1)`` under a fitted raw-conditioned table (the library model's own lookup)."""
    return RawConfusionBSDModel(p1, bins.junction_edges, bins.gap_edges).p_one_table(map_bits, raw)


def cv_raw_log_likelihood(map_bits: np.ndarray, raw: np.ndarray, observed: np.ndarray, folds: np.ndarray,
                          bins: RawBins, prior_strength: float = 10.0) -> np.ndarray:
    """(n, 4) held-out log-likelihood under the raw-conditioned confusion fitted on the other folds."""
    m, o = _check(map_bits, observed)
    raw = np.asarray(raw, dtype=np.float64)
    out = np.empty((len(m), N_BITS))
    for f in np.unique(folds):
        test, train = folds == f, folds != f
        p1 = fit_raw_confusion(m[train], raw[train], o[train], bins, prior_strength)
        out[test] = bernoulli_log_likelihood(raw_p_one(p1, m[test], raw[test], bins), o[test])
    return out


def bin_rates(map_bits: np.ndarray, raw: np.ndarray, observed: np.ndarray, bins: RawBins) -> list[dict]:
    """Per bit and category: the bin's range, the map bit, the count and the observed rate of 1s."""
    m, o = _check(map_bits, observed)
    cats = raw_categories(m, raw, bins)
    out = []
    for k in range(N_BITS):
        edges = bins.edges(k)
        rows = []
        for c in range(2 * bins.n_bins):
            b = c % bins.n_bins
            if b > len(edges):
                continue  # the junction and gap lists differ in length: unused slots
            sel = cats[:, k] == c
            lo = None if b == 0 else float(edges[b - 1])
            hi = None if b >= len(edges) else float(edges[b])
            rows.append({"map_bit": c // bins.n_bins, "bin": b, "low": lo, "high": hi, "n": int(sel.sum()),
                         "p_obs_1": float(o[sel, k].mean()) if sel.any() else None})
        out.append({"bit": k, "raw": RAW_KEYS[k], "categories": rows})
    return out
