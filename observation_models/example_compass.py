"""Worked example of a user's sensor: a compass (absolute heading with noise) as an observation model.

Every state of a location graph has a heading of travel, so a compass reading
scores every state at once: a von Mises density around the state's heading, mixed with a
uniform one for the readings no road explains.
"""

from __future__ import annotations

import numpy as np
from scipy.special import i0e

from maps.errors import DataError
from maps.location_graph import LocationGraph
from observation_models.base import ObservationModel
from observation_models.parameters import FreeParameter
from observation_models.values import real


class Compass(ObservationModel):
    """Absolute heading (compass degrees, 0 = north, 90 = east) with von Mises noise of ``sigma_deg``;
    ``outlier_weight`` of the readings are uniform (a magnetic disturbance, a heading no road explains)."""

    consumes = "heading (float): compass degrees, 0 = north, 90 = east"

    def __init__(self, sigma_deg: float = 15.0, outlier_weight: float = 0.0) -> None:
        sigma_deg = real(sigma_deg, "compass sigma_deg", "degrees > 0", lambda v: v > 0)
        self.outlier_weight = real(outlier_weight, "compass outlier_weight", "a weight in [0, 1)",
                                   lambda v: 0.0 <= v < 1.0)
        self.sigma_deg, self.kappa = sigma_deg, 1.0 / np.radians(sigma_deg) ** 2

    def free_parameters(self) -> tuple[FreeParameter, ...]:
        # alone, σ only rescales the log-likelihood as κ = 1/σ² does (power -2: a calibration caches it)
        power = -2.0 if self.outlier_weight == 0 else None
        return (FreeParameter("sigma_deg", 1e-3, 360.0, search=(0.5, 120.0), rescale_power=power),
                FreeParameter("outlier_weight", 0.0, 0.999, search=(1e-5, 0.5)))

    def check_observation(self, observation: float) -> float:
        return real(observation, "compass", "compass degrees in [0, 360)", lambda v: 0.0 <= v < 360.0)

    def log_likelihood(self, observation: float, graph: LocationGraph) -> np.ndarray:
        if not np.isfinite(observation):
            raise DataError(f"compass: expected a finite heading in degrees, got {observation}")
        log_norm = np.log(2 * np.pi * i0e(self.kappa)) + self.kappa  # log(2π I0(κ)) without overflow
        ll = self.kappa * np.cos(np.radians(observation - graph.heading)) - log_norm
        w = self.outlier_weight
        return ll if w == 0 else np.logaddexp(np.log1p(-w) + ll, np.log(w / (2 * np.pi)))

    def simulate(self, state: int, graph: LocationGraph, rng: np.random.Generator) -> float:
        if self.outlier_weight and rng.random() < self.outlier_weight:
            return float(rng.uniform(0.0, 360.0))
        return float((graph.heading[state] + np.degrees(rng.vonmises(0.0, self.kappa))) % 360.0)

    def __repr__(self) -> str:
        extra = f", outlier_weight={self.outlier_weight:g}" if self.outlier_weight else ""
        return f"Compass(sigma_deg={self.sigma_deg:g}{extra})"
