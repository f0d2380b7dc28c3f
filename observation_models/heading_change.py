"""The continuous change of heading between two observations (visual odometry, IMU yaw): a transition model.

``p(Δ̂ | move) = VonMises(Δ̂; μ = Δ_move, κ = 1/σ²)``: the measured change of
heading against the map's change of heading along each possible move. The
von Mises density is the wrapped-angle analogue of the Gaussian; for σ of a
few degrees it is the Gaussian ``N(Δ_move, σ²)`` on the circle. It carries
far more than the coarse turn code: a 20° bend and a straight road differ.

A map is not the world: a road drawn straight that bends, a lane change, a
turn taken across a wide junction. With ``outlier_weight`` w the density is
``(1 - w) VonMises + w / 2π``, so one such step costs at most ``-log w``
instead of killing the true track.
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import Any

import numpy as np
from scipy.special import i0e

from maps.errors import DataError
from observation_models.base import Moves, TransitionModel
from observation_models.parameters import FreeParameter
from observation_models.values import real

BIN_DEG = 0.25  # move codes: the map's heading change in quarter degrees (error <= 0.125°)
N_BINS = int(round(360.0 / BIN_DEG)) + 1


def _wrap_deg(d: np.ndarray) -> np.ndarray:
    return (np.asarray(d, dtype=np.float64) + 180.0) % 360.0 - 180.0


class HeadingChangeModel(TransitionModel):
    """Von Mises likelihood of a measured heading change (degrees, positive = clockwise = right).

    Parameters
    ----------
    sigma_deg
        Standard deviation of the measurement error in degrees (> 0).
    outlier_weight
        Weight of a uniform component (a change the map does not explain), in [0, 1).

    Examples
    --------
    >>> import numpy as np
    >>> m = HeadingChangeModel(10.0)
    >>> ll = m.code_log_likelihood(30.0, 1441)
    >>> int(np.argmax(ll)) * 0.25 - 180.0
    30.0
    """

    consumes = "heading change (float, degrees, positive = right) since the previous observation"
    FREE_PARAMETERS = (FreeParameter("sigma_deg", 1e-3, 360.0, search=(0.5, 90.0)),
                       FreeParameter("outlier_weight", 0.0, 0.999, search=(1e-5, 0.5)))

    def __init__(self, sigma_deg: float = 10.0, outlier_weight: float = 0.0) -> None:
        self.sigma_deg = real(sigma_deg, "heading-change sigma", "degrees > 0", lambda v: v > 0)
        self.outlier_weight = real(outlier_weight, "heading-change outlier_weight", "a weight in [0, 1)",
                                   lambda v: 0.0 <= v < 1.0)
        self.kappa = 1.0 / np.radians(self.sigma_deg) ** 2
        # log of the normaliser 2π I0(κ), with I0(κ) = i0e(κ) e^κ (no overflow for small σ)
        self._log_norm = float(np.log(2 * np.pi * i0e(self.kappa)) + self.kappa)

    def check(self, measurement: Any) -> float:
        """A signed change of heading in degrees, in [-180, 180]."""
        return real(measurement, "heading change", "degrees in [-180, 180]", lambda v: -180.0 <= v <= 180.0)

    def check_many(self, measurements: Any) -> np.ndarray:
        arr = np.asarray(measurements, dtype=np.float64) if np.asarray(measurements).dtype.kind in "biuf" else None
        if arr is None or not np.all(np.isfinite(arr)):
            bad = measurements if arr is None else arr[~np.isfinite(arr)][:3].tolist()
            raise DataError(f"heading change: expected finite degrees, got {bad}")
        return arr

    def _log_density(self, measured: Any, change_deg: np.ndarray) -> np.ndarray:
        vm = self.kappa * np.cos(np.radians(measured - np.asarray(change_deg, dtype=np.float64))) - self._log_norm
        w = self.outlier_weight
        if w == 0.0:
            return vm
        return np.logaddexp(np.log1p(-w) + vm, np.log(w / (2 * np.pi)))

    def log_likelihood(self, measurement: Any, moves: Moves) -> np.ndarray:
        return self._log_density(self.check(measurement), moves.heading_change_deg)

    def move_codes_key(self) -> Hashable | None:
        """One for all: codes are heading changes in fixed bins (None for a subclass, which may code otherwise)."""
        return None if type(self) is not HeadingChangeModel else (HeadingChangeModel,)

    def move_codes(self, moves: Moves) -> np.ndarray:
        return np.rint((_wrap_deg(moves.heading_change_deg) + 180.0) / BIN_DEG).astype(np.int64)

    def code_log_likelihood(self, measurement: Any, n_codes: int) -> np.ndarray:
        return self._log_density(self.check(measurement), np.arange(n_codes) * BIN_DEG - 180.0)

    def code_log_likelihood_many(self, measurements: np.ndarray, n_codes: int) -> np.ndarray:
        grid = np.arange(n_codes) * BIN_DEG - 180.0
        return self._log_density(np.asarray(measurements, dtype=np.float64)[:, None], grid[None, :])

    def simulate(self, moves: Moves, rng: np.random.Generator) -> np.ndarray:
        """Measured changes along the true moves: von Mises noise, an outlier (uniform) with ``outlier_weight``."""
        noise = np.degrees(rng.vonmises(0.0, self.kappa, len(moves)))
        out = _wrap_deg(moves.heading_change_deg + noise)
        if self.outlier_weight > 0:
            wild = rng.random(len(moves)) < self.outlier_weight
            out = np.where(wild, rng.uniform(-180.0, 180.0, len(moves)), out)
        return out

    def __repr__(self) -> str:
        extra = f", outlier_weight={self.outlier_weight:g}" if self.outlier_weight else ""
        return f"HeadingChangeModel(sigma_deg={self.sigma_deg:g}{extra})"
