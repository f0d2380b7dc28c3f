"""Dense virtual users as trial sequences, shared by the trial and fan-out tests."""

from __future__ import annotations

import numpy as np

from evaluation.dense.sequence import TrialSequence
from evaluation.simulate import dense_walks
from maps.location_graph import LocationGraph
from observation_models.base import Moves
from observation_models.bsd import BSDModel
from observation_models.odometry import OdometryModel
from observation_models.turns import TurnModel


def virtual_sequences(graph: LocationGraph, n: int, length: int, rng: np.random.Generator) -> list[TrialSequence]:
    """Dense virtual users observed through the models (bits at 0.9, 5 % odometry, exact lr turns)."""
    bits, odo, turns = BSDModel(0.9), OdometryModel(0.05, 0.0), TurnModel("lr", 0.0, 60.0)
    out = []
    for walk in dense_walks(graph, n, length, rng):
        moves = Moves(graph, walk["states"][:-1], walk["states"][1:], walk["steps_m"])
        out.append(TrialSequence(truth_latlon=walk["latlon"],
                                 observations=[bits.simulate_many(walk["states"], graph, rng)],
                                 between=[odo.simulate(moves, rng), turns.simulate(moves, rng)],
                                 travelled_m=np.concatenate([[0.0], np.cumsum(walk["steps_m"])])))
    return out
