"""Soft BSD likelihood: map states scored by classifier probabilities instead of hard bits.

The probabilities come from the CNN junction / gap classifiers of
:mod:`observation_models.images.bsd_cnn` (or any calibrated classifier); this
module needs numpy only.
"""

from __future__ import annotations

import numpy as np

from maps.errors import DataError
from maps.location_graph import N_BSD_BITS, LocationGraph
from observation_models.base import ObservationModel


class SoftBSDModel(ObservationModel):
    """Likelihood of map states from classifier probabilities instead of hard bits.

    An observation is the (4,) vector ``p`` of calibrated probabilities that
    each BSD bit is 1 (NaN = view missing, ignored). For a state with map bits
    ``b``: ``log L = Σ_k b_k log q_k + (1 - b_k) log(1 - q_k)``, with ``q`` the
    probabilities clipped to ``[eps, 1 - eps]`` (a floor for classifier
    over-confidence). With a balanced training set a calibrated ``p`` is
    proportional to ``p(image | bit)``, so this is the Bayes likelihood; a hard
    0/1 ``p`` recovers the hard-bit model with error rate ``eps``.

    Parameters
    ----------
    eps
        Probability floor.
    tpr, tnr
        Used by :meth:`simulate`: how often the classifier is right on a 1 / 0 bit.
    confidence
        Beta(confidence, 1) draws how far from 0.5 a simulated probability is.
    """

    consumes = "bsd probabilities (4,) float in [0, 1], NaN = missing view"

    def __init__(self, eps: float = 0.02, tpr: float = 0.9, tnr: float = 0.9, confidence: float = 3.0) -> None:
        if not 0.0 < eps < 0.5:
            raise DataError(f"eps: expected a value in (0, 0.5), got {eps}")
        self.eps, self.tpr, self.tnr, self.confidence = float(eps), float(tpr), float(tnr), float(confidence)

    def log_likelihood(self, observation: np.ndarray, graph: LocationGraph) -> np.ndarray:
        p = np.asarray(observation, dtype=np.float64).reshape(-1)
        if p.shape != (N_BSD_BITS,):
            raise DataError(f"SoftBSDModel: expected {N_BSD_BITS} probabilities, got shape {p.shape}")
        if np.any((p < 0) | (p > 1)):
            raise DataError(f"SoftBSDModel: probabilities must lie in [0, 1], got {p}")
        ok = ~np.isnan(p)
        q = np.clip(p[ok], self.eps, 1.0 - self.eps)
        bits = graph.bsd[:, ok].astype(np.float64)
        return bits @ np.log(q) + (1.0 - bits) @ np.log1p(-q)

    def simulate(self, state: int, graph: LocationGraph, rng: np.random.Generator) -> np.ndarray:
        bits = graph.bsd[state].astype(bool)
        right = rng.random(N_BSD_BITS) < np.where(bits, self.tpr, self.tnr)
        says_one = np.where(right, bits, ~bits)
        margin = 0.5 * rng.beta(self.confidence, 1.0, N_BSD_BITS)  # in [0, 0.5]
        return np.where(says_one, 0.5 + margin, 0.5 - margin)

    def __repr__(self) -> str:
        return f"SoftBSDModel(eps={self.eps:g})"
