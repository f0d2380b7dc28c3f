"""Soft BSD likelihood: map states scored by classifier probabilities instead of hard bits.

The probabilities come from the CNN junction / gap classifiers of
:mod:`observation_models.images.bsd_cnn` (or any calibrated classifier); this
module needs numpy only.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from maps.errors import DataError
from maps.location_graph import N_BSD_BITS, LocationGraph
from observation_models.base import ObservationModel
from observation_models.values import is_real, probability, real, shown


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
        self.eps = real(eps, "eps", "a value in (0, 0.5)", lambda v: 0.0 < v < 0.5)
        self.tpr, self.tnr = probability(tpr, "tpr"), probability(tnr, "tnr")
        self.confidence = real(confidence, "confidence", "a value > 0", lambda v: v > 0)

    def check_observation(self, observation: Any) -> np.ndarray:
        """Four probabilities in [0, 1]; ``null`` / NaN for a missing view."""
        values = observation.tolist() if isinstance(observation, np.ndarray) else observation
        if not isinstance(values, (list, tuple)) or len(values) != N_BSD_BITS or \
                not all(v is None or (is_real(v) and (np.isnan(v) or 0.0 <= v <= 1.0)) for v in values):
            raise DataError(f"soft bsd: expected {N_BSD_BITS} probabilities in [0, 1] (null: view missing), "
                            f"got {shown(observation)}")
        return np.array([np.nan if v is None else float(v) for v in values])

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
