"""``StateProbability``: the posterior of given states (the true ones: the log score), from the batch kernels.

The kernels' value equals the belief's at that state in the step-by-step run
(histogram filter: exact and active set, tabulated and log-likelihood models,
first-order and lifted chains, with a jump), and at the estimate it is the
estimate's own probability (both filters).
"""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.simulate import random_routes
from mapfilter import HistogramFilter, NoUTurn, ParticleFilter, StateProbability, UniformSuccessors
from mapfilter.collect import Entropy
from maps.errors import DataError
from maps.synthetic import synthetic_city
from maps.turns import route_turns
from observation_models import BSDModel, TurnModel
from tests.test_filters_active import LogBSD


@pytest.fixture(scope="module")
def city():
    return synthetic_city(seed=3)


def _users(graph, n_routes, length, seed):
    rng = np.random.default_rng(seed)
    routes = random_routes(graph, n_routes, length, rng)
    obs = BSDModel(0.8).simulate_many(routes, graph, rng)
    turns = np.stack([route_turns(graph.heading, r, "binary", 30.0) for r in routes]).astype(np.int64)
    return routes, obs, turns


@pytest.mark.parametrize("model", [BSDModel(0.8), LogBSD(0.8)], ids=["tabulated", "log-likelihood"])
@pytest.mark.parametrize("motion", [UniformSuccessors(), NoUTurn(jump_probability=0.01)], ids=["uniform", "no-uturn"])
@pytest.mark.parametrize("threshold", [0.0, 1e-8], ids=["exact", "active"])
def test_kernel_state_probability_equals_the_step_loop(city, model, motion, threshold):
    routes, obs, turns = _users(city, 5, 20, seed=7)
    hf = HistogramFilter(city, model, TurnModel("binary", 0.05, 30.0), motion, active_threshold=threshold)
    batch = hf.run_batch(obs, turns, collect=[StateProbability(routes)])
    loop = hf.run_batch(obs, turns, collect=[StateProbability(routes), Entropy()])  # not in the kernel: step()
    np.testing.assert_allclose(batch.state_probability, loop.state_probability, rtol=1e-9, atol=1e-300)
    assert batch.state_probability.min() >= 0 and batch.state_probability.max() <= 1 + 1e-12
    at_estimate = hf.run_batch(obs, turns, collect=[StateProbability(batch.estimates)])
    np.testing.assert_allclose(at_estimate.state_probability, batch.max_probability, rtol=1e-12)


def test_particle_kernel_state_probability_at_the_estimate(city):
    routes, obs, turns = _users(city, 6, 15, seed=8)
    pf = ParticleFilter(city, BSDModel(0.8), 500, TurnModel("binary", 0.0, 30.0), NoUTurn(), seed=3)
    plain = pf.run_batch(obs, turns)
    at_estimate = pf.run_batch(obs, turns, collect=[StateProbability(plain.estimates)])
    np.testing.assert_array_equal(at_estimate.estimates, plain.estimates)  # asking changes nothing else
    np.testing.assert_allclose(at_estimate.state_probability, plain.max_probability, rtol=1e-12)
    truth = pf.run_batch(obs, turns, collect=[StateProbability(routes)]).state_probability
    assert np.all((truth >= 0) & (truth <= plain.max_probability + 1e-12))


def test_state_probability_is_checked(city):
    routes, obs, turns = _users(city, 2, 5, seed=9)
    hf = HistogramFilter(city, BSDModel(0.8), TurnModel("binary", 0.0, 30.0))
    with pytest.raises(DataError, match="StateProbability"):
        hf.run_batch(obs, turns, collect=[StateProbability(routes[:, :3])])
    with pytest.raises(DataError, match="StateProbability"):
        StateProbability(np.array([1.5, 2.0]))


def test_a_state_the_active_set_dropped_keeps_its_share_of_the_background(city):
    """The log score reads the whole posterior: a true state a coarse active set dropped scores its share of the
    background (the left-out mass, spread like the prior) instead of 0, which is nearer the exact filter's."""
    routes, obs, turns = _users(city, 12, 25, seed=11)
    motion, tm = NoUTurn(jump_probability=0.01), TurnModel("binary", 0.05, 30.0)
    coarse = HistogramFilter(city, BSDModel(0.8), tm, motion, active_threshold=1e-2)
    exact = HistogramFilter(city, BSDModel(0.8), tm, motion, active_threshold=0.0)
    asked = StateProbability(routes)
    p_coarse = coarse.run_batch(obs, turns, collect=[asked]).state_probability
    p_exact = exact.run_batch(obs, turns, collect=[asked]).state_probability
    held, outside = np.zeros_like(p_coarse), np.zeros_like(p_coarse)
    prior = 1.0 / city.n_states  # the default prior: uniform
    for r in range(len(routes)):
        coarse.reset()
        for m, b in enumerate(coarse.run(obs[r], turns[r])):
            held[r, m], outside[r, m] = b.probability_of(int(routes[r, m])), b.outside_mass
            assert b.max_probability == pytest.approx(b.probabilities.max() * (1 - b.outside_mass)
                                                      + b.outside_mass * prior, rel=1e-12)
            states, mass = b.mode(40.0)  # the mode's mass too: every state within the radius holds background
            near = np.sum((city.xy - city.xy[b.argmax]) ** 2, axis=1) <= 40.0**2
            assert mass == pytest.approx(b.probabilities[states].sum() * (1 - b.outside_mass)
                                         + b.outside_mass * near.sum() * prior, rel=1e-12)
    dropped = held == 0.0
    assert dropped.sum() >= 3 and (outside[:, 1:] > 0).all()  # the case asked about happens; the jump puts mass out
    np.testing.assert_allclose(p_coarse, held * (1 - outside) + outside * prior, rtol=1e-9)
    assert (p_coarse[dropped] > 0).all()
    floored = np.log(np.maximum(held, 1e-30))
    assert np.abs(np.log(p_coarse) - np.log(p_exact)).sum() < 0.2 * np.abs(floored - np.log(p_exact)).sum()
