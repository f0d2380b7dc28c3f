"""The distance travelled between two observations (wheel odometry, step counting): a transition model.

A control input, as in the odometry motion model of Thrun et al.,
*Probabilistic Robotics* §5.4: given the measured distance ``d̂``, the move
from a state to each state reachable from it is weighted by

    exp(-(ℓ - d̂)² / 2σ²),   σ = max(σ_rel · d̂, σ_min),

``ℓ`` the move's path length along the roads, and normalised over the moves
of each state (:attr:`~observation_models.base.TransitionModel.conditional`).
Moves longer than ``cutoff_sigmas`` standard deviations beyond the measurement
get weight exactly zero (the filters skip them); shorter ones keep their tiny
Gaussian weight, so a state a few metres before a dead end keeps its mass
(the walker moved: the measured distance was off). The fast path codes a
move by its length in 1/64 m bins.
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import Any

import numpy as np

from maps.errors import DataError
from observation_models.base import Moves, TransitionModel
from observation_models.parameters import FreeParameter
from observation_models.values import real

BINS_PER_M = 64.0  # move codes: path length in 1/64 m (about 2 % error at 4σ, far less near the peak)


class OdometryModel(TransitionModel):
    """Gaussian on the path length of each move, normalised per state (a control input).

    Parameters
    ----------
    sigma_rel
        Relative standard deviation of the measured distance (>= 0).
    sigma_min_m
        Floor of the standard deviation in metres (>= 0; > 0 when the model scores measurements).
    cutoff_sigmas
        Moves longer than the measurement by more than this many σ get weight 0.

    Examples
    --------
    >>> m = OdometryModel(sigma_rel=0.1, sigma_min_m=1.0)
    >>> round(m.sigma(20.0), 2)
    2.0
    """

    consumes = "distance travelled (float, metres >= 0) since the previous observation"
    conditional = True
    FREE_PARAMETERS = (FreeParameter("sigma_rel", 0.0, 10.0, search=(0.01, 1.0)),
                       FreeParameter("sigma_min_m", 0.0, 1000.0, search=(0.1, 20.0)))

    def __init__(self, sigma_rel: float = 0.15, sigma_min_m: float = 2.0, cutoff_sigmas: float = 4.0) -> None:
        sigma_rel, sigma_min_m = (real(v, f"odometry {name}", "a finite value >= 0", lambda x: x >= 0)
                                  for name, v in (("sigma_rel", sigma_rel), ("sigma_min_m", sigma_min_m)))
        cutoff_sigmas = real(cutoff_sigmas, "odometry cutoff_sigmas", "a value > 0", lambda x: x > 0)
        self.sigma_rel, self.sigma_min_m, self.cutoff_sigmas = sigma_rel, sigma_min_m, cutoff_sigmas

    def sigma(self, distance: float) -> float:
        """Standard deviation of the travelled distance for a measured ``distance``."""
        return max(self.sigma_rel * float(distance), self.sigma_min_m)

    def check(self, measurement: Any) -> float:
        """The distance travelled: a finite number of metres >= 0."""
        return real(measurement, "odometry", "a finite distance >= 0 metres", lambda v: v >= 0)

    def check_many(self, measurements: Any) -> np.ndarray:
        arr = np.asarray(measurements)
        if arr.dtype.kind not in "biuf":
            raise DataError(f"odometry: expected distances in metres, got values of type {arr.dtype}")
        arr = arr.astype(np.float64)
        bad = ~(np.isfinite(arr) & (arr >= 0))
        if bad.any():
            raise DataError(f"odometry: expected finite distances >= 0, got {arr[bad][:3].tolist()}")
        return arr

    def _log_weight(self, measured: Any, length: np.ndarray) -> np.ndarray:
        measured = np.asarray(measured, dtype=np.float64)
        sigma = np.maximum(self.sigma_rel * measured, self.sigma_min_m)
        if np.any(sigma <= 0):
            raise DataError("odometry: sigma_min_m = 0 cannot score a zero distance; give sigma_min_m > 0")
        r = (np.asarray(length, dtype=np.float64) - measured) / sigma
        return np.where(r <= self.cutoff_sigmas, -0.5 * r * r, -np.inf)

    def log_likelihood(self, measurement: Any, moves: Moves) -> np.ndarray:
        if np.isnan(moves.length_m).any():
            raise DataError(f"odometry: the map {moves.graph.name} has no metric positions (move lengths unknown)")
        return self._log_weight(self.check(measurement), moves.length_m)

    def move_codes_key(self) -> Hashable | None:
        """One for all: codes are lengths in fixed bins (None for a subclass, which may code otherwise)."""
        return None if type(self) is not OdometryModel else (OdometryModel,)

    def move_codes(self, moves: Moves) -> np.ndarray:
        if np.isnan(moves.length_m).any():
            raise DataError(f"odometry: the map {moves.graph.name} has no metric positions (move lengths unknown)")
        return np.rint(np.asarray(moves.length_m, dtype=np.float64) * BINS_PER_M).astype(np.int64)

    def code_log_likelihood(self, measurement: Any, n_codes: int) -> np.ndarray:
        d = self.check(measurement)
        longest = (n_codes - 1) / BINS_PER_M
        if d > longest:
            raise DataError(f"odometry: {d:.1f} m exceeds the longest move of the motion model ({longest:.1f} m); "
                            "give the motion a larger max_distance_m (the commands' --max-distance)")
        return self._log_weight(d, np.arange(n_codes) / BINS_PER_M)

    def code_log_likelihood_many(self, measurements: np.ndarray, n_codes: int) -> np.ndarray:
        d = np.asarray(measurements, dtype=np.float64)
        longest = (n_codes - 1) / BINS_PER_M
        if d.size and d.max() > longest:
            raise DataError(f"odometry: {d.max():.1f} m exceeds the longest move of the motion model "
                            f"({longest:.1f} m); give the motion a larger max_distance_m (the commands' --max-distance)")
        return self._log_weight(d[:, None], (np.arange(n_codes) / BINS_PER_M)[None, :])

    def simulate(self, moves: Moves, rng: np.random.Generator) -> np.ndarray:
        """Measured distances along the true moves: ``ℓ + σ(ℓ) · N(0, 1)``, at least 0."""
        length = np.asarray(moves.length_m, dtype=np.float64)
        sigma = np.maximum(self.sigma_rel * length, self.sigma_min_m)
        return np.maximum(length + sigma * rng.standard_normal(length.shape), 0.0)

    def __repr__(self) -> str:
        return f"OdometryModel(sigma_rel={self.sigma_rel:g}, sigma_min_m={self.sigma_min_m:g})"
