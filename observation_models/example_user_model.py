"""Example of a user-written observation model: a noisy "am I at a junction?" detector.

Everything a filter needs is one class: ``consumes``, ``log_likelihood`` over
all states (vectorised) and ``simulate``; ``check_observation`` says what one
observation may be, and the constructor checks its parameters, so a bad value
is one line naming it. Every filter and matcher accepts it unchanged.

Examples
--------
>>> from observation_models.example_user_model import JunctionDetector
>>> m = JunctionDetector(hit_rate=0.9, false_alarm=0.2)
"""

from __future__ import annotations

import numpy as np

from maps.location_graph import FRONT_JUNCTION, LocationGraph
from observation_models.base import ObservationModel
from observation_models.values import bit, probability


class JunctionDetector(ObservationModel):
    """Observes 1 when a junction is ahead (map bit ``FRONT_JUNCTION``), with given hit / false-alarm rates."""

    consumes = "one bit (int 0/1): junction ahead?"

    def __init__(self, hit_rate: float = 0.9, false_alarm: float = 0.1) -> None:
        self.hit_rate = probability(hit_rate, "junction-detector hit_rate")
        self.false_alarm = probability(false_alarm, "junction-detector false_alarm")

    def check_observation(self, observation: int) -> int:
        return bit(observation, "junction-detector")

    def log_likelihood(self, observation: int, graph: LocationGraph) -> np.ndarray:
        p1 = np.where(graph.bsd[:, FRONT_JUNCTION] == 1, self.hit_rate, self.false_alarm)
        with np.errstate(divide="ignore"):  # a rate of 0 or 1 makes some states impossible: log 0 = -inf
            return np.log(p1 if observation else 1.0 - p1)

    def simulate(self, state: int, graph: LocationGraph, rng: np.random.Generator) -> int:
        p1 = self.hit_rate if graph.bsd[state, FRONT_JUNCTION] else self.false_alarm
        return int(rng.random() < p1)
