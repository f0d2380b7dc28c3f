"""A consistency test that can fail: where the models are exact, the reported posterior is calibrated.

Users are drawn from each filter's own generative model
(:func:`evaluation.simulate.chain_users`: its prior, the motion's chain, the
same sensor models), so the probability a filter reports for its estimate
must be the share of such estimates that are right: ECE <= 0.02 over enough
steps, for the histogram filter (exact and on the active set), the particle
filter and a dense map moved by odometry. A normalisation or double-counting
bug in any of them makes its ECE grow well past that (docs/calibration.md
records a break made on purpose and the ECE it gave).
"""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.calibration.reliability import posterior_calibration
from evaluation.simulate import chain_users
from mapfilter import HistogramFilter, OdometryMotion, ParticleFilter, UniformSuccessors
from maps.synthetic import CityParams, synthetic_city
from observation_models import BSDModel, TurnModel
from observation_models.heading_change import HeadingChangeModel
from observation_models.odometry import OdometryModel

ECE_LIMIT = 0.02


@pytest.fixture(scope="module")
def city():
    return synthetic_city(seed=3)


@pytest.fixture(scope="module")
def dense_city():
    return synthetic_city(seed=1, params=CityParams(blocks_x=3, blocks_y=3), spacing=2.0)


def _calibration(filt, users):
    between = users.between[0] if len(users.between) == 1 else users.between
    res = filt.run_batch(users.observations[0], between)
    return posterior_calibration(res.max_probability, res.estimates == users.routes)


def _sparse_users(city, n_routes=1000, length=25, seed=0):
    sensors = [BSDModel(0.75)], [TurnModel("binary", 0.1, 30.0)]
    return sensors, chain_users(city, UniformSuccessors(), *sensors, n_routes, length, np.random.default_rng(seed))


@pytest.mark.parametrize("threshold", [0.0, 1e-30], ids=["exact", "active-set"])
def test_histogram_filter_posterior_is_calibrated(city, threshold):
    (obs, trans), users = _sparse_users(city)
    cal = _calibration(HistogramFilter(city, obs, trans, UniformSuccessors(), active_threshold=threshold), users)
    assert cal["ece"] <= ECE_LIMIT, cal
    assert 0.1 < cal["accuracy"] < 0.95  # neither trivial nor hopeless: the check has something to check


def test_particle_filter_posterior_is_calibrated(city):
    (obs, trans), users = _sparse_users(city, n_routes=600, seed=1)
    cal = _calibration(ParticleFilter(city, obs, 5000, trans, UniformSuccessors(), seed=2), users)
    assert cal["ece"] <= ECE_LIMIT, cal


def test_dense_filter_with_odometry_posterior_is_calibrated(dense_city):
    motion = OdometryMotion(max_distance_m=24.0)
    obs = [BSDModel(0.75)]
    trans = [OdometryModel(sigma_rel=0.1, sigma_min_m=1.5), HeadingChangeModel(20.0)]
    users = chain_users(dense_city, motion, obs, trans, 400, 20, np.random.default_rng(3))
    cal = _calibration(HistogramFilter(dense_city, obs, trans, motion), users)
    assert cal["ece"] <= ECE_LIMIT, cal
    assert 0.05 < cal["accuracy"] < 0.95


def test_a_double_counted_likelihood_fails_the_check(city):
    """The check can fail: the same users filtered with the bits counted twice (a likelihood squared)."""
    from observation_models.base import ObservationModel

    class Twice(ObservationModel):
        consumes = "bsd bits"

        def __init__(self, model):
            self.model = model

        def log_likelihood(self, observation, graph):
            return 2.0 * self.model.log_likelihood(observation, graph)

        def log_likelihood_many(self, observations, graph):
            return 2.0 * self.model.log_likelihood_many(observations, graph)

        def simulate(self, state, graph, rng):
            return self.model.simulate(state, graph, rng)

    (obs, trans), users = _sparse_users(city, n_routes=400)
    cal = _calibration(HistogramFilter(city, [Twice(obs[0])], trans, UniformSuccessors()), users)
    assert cal["ece"] > 3 * ECE_LIMIT, cal
