"""Worked example of a user's sensor: a compass (absolute heading with noise) as an observation model.

Every state of a location graph has a heading of travel, so a compass reading
scores every state at once: a von Mises density around the state's heading.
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
    """Absolute heading (compass degrees, 0 = north, 90 = east) with von Mises noise of ``sigma_deg``."""

    consumes = "heading (float): compass degrees, 0 = north, 90 = east"
    #: σ rescales the log-likelihood as κ = 1/σ² does: power -2 (a calibration caches it)
    FREE_PARAMETERS = (FreeParameter("sigma_deg", 1e-3, 360.0, search=(0.5, 120.0), rescale_power=-2.0),)

    def __init__(self, sigma_deg: float = 15.0) -> None:
        sigma_deg = real(sigma_deg, "compass sigma_deg", "degrees > 0", lambda v: v > 0)
        self.sigma_deg, self.kappa = sigma_deg, 1.0 / np.radians(sigma_deg) ** 2

    def check_observation(self, observation: float) -> float:
        return real(observation, "compass", "compass degrees in [0, 360)", lambda v: 0.0 <= v < 360.0)

    def log_likelihood(self, observation: float, graph: LocationGraph) -> np.ndarray:
        if not np.isfinite(observation):
            raise DataError(f"compass: expected a finite heading in degrees, got {observation}")
        log_norm = np.log(2 * np.pi * i0e(self.kappa)) + self.kappa  # log(2π I0(κ)) without overflow
        return self.kappa * np.cos(np.radians(observation - graph.heading)) - log_norm

    def simulate(self, state: int, graph: LocationGraph, rng: np.random.Generator) -> float:
        return float((graph.heading[state] + np.degrees(rng.vonmises(0.0, self.kappa))) % 360.0)
