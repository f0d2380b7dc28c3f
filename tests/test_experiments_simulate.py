"""Virtual users simulated through the models: the BSD models' simulation, routes saved with the results."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evaluation.experiments.runner import Condition, masked_task
from evaluation.simulate import random_routes, save_routes, virtual_users
from maps.synthetic import synthetic_city
from observation_models import BSDModel, ConfusionBSDModel, TurnModel
from observation_models.example_compass import Compass


def test_confusion_model_simulates_its_rates() -> None:
    g = synthetic_city(seed=0)
    rng = np.random.default_rng(0)
    states = rng.integers(g.n_states, size=20000)
    tpr, tnr = np.array([0.9, 0.8, 0.7, 1.0]), np.array([0.6, 0.95, 0.75, 0.5])
    obs = ConfusionBSDModel(tpr, tnr).simulate_many(states, g, rng)
    bits = g.bsd[states]
    for k in range(4):
        ones, zeros = bits[:, k] == 1, bits[:, k] == 0
        assert obs[ones, k].mean() == pytest.approx(tpr[k], abs=0.02)
        assert (1 - obs[zeros, k]).mean() == pytest.approx(tnr[k], abs=0.02)


def test_bsd_model_simulation_is_the_thesis_bit_flipping() -> None:
    """BSDModel(α) flips each bit with probability 1 - α: one uniform per bit, flipped where u >= α."""
    g = synthetic_city(seed=0)
    routes = random_routes(g, 7, 9, np.random.default_rng(3))
    got = BSDModel(0.7).simulate_many(routes, g, np.random.default_rng(5))
    u = np.random.default_rng(5).random(routes.shape + (4,))
    bits = g.bsd[routes]
    np.testing.assert_array_equal(got, np.where(u >= 0.7, 1 - bits, bits))


def test_virtual_users_go_through_every_model() -> None:
    g = synthetic_city(seed=0)
    users = virtual_users(g, 4, 10, [BSDModel(0.9), Compass(5.0)], [TurnModel("lr", 0.0, 60)],
                          np.random.default_rng(0))
    assert users.observations[0].shape == (4, 10, 4) and users.observations[1].shape == (4, 10)
    err = (users.observations[1] - g.heading[users.routes] + 180) % 360 - 180
    assert np.abs(err).max() < 30  # the compass reads the heading of the true state
    assert users.between[0].shape == (4, 9)


def test_routes_round_trip_and_shared_across_conditions(tmp_path: Path) -> None:
    g = synthetic_city(seed=0)
    a = masked_task(g, Condition("a", alpha=0.7, n_routes=5, length=12, seed=4))
    b = masked_task(g, Condition("b", alpha=1.0, bits=(True, False, True, False), n_routes=5, length=12, seed=4))
    np.testing.assert_array_equal(a.routes, b.routes)  # same virtual users whatever α or mask
    assert not b.observed[0][..., [1, 3]].any() and not b.graph.bsd[:, [1, 3]].any()
    save_routes(tmp_path / "r.npz", a.routes, a.observed, [a.turns], alpha=0.7)
    with np.load(tmp_path / "r.npz", allow_pickle=False) as data:  # plain arrays: numpy reads them back
        back = {k: data[k] for k in data.files}
    np.testing.assert_array_equal(back["routes"], a.routes)
    np.testing.assert_array_equal(back["observed_0"], a.observed[0])
    assert float(back["alpha"]) == 0.7
