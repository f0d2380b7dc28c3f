"""Fitting models' free parameters by the log score of the truth, through the filter.

On users drawn from known models (``chain_users``) a fit recovers the
parameters they were drawn with, whatever the model: a declared rescaling
parameter (compass σ, cached), a parameter that rebuilds its model (BSD q, the
heading-change σ, the turn error rate), a user's model with only a
``temperature``; two copies of one sensor get joint exponents summing to about
one (the information counted twice, discounted once). The cached path scores
what the rebuilt models score, a fit stopped early says so, and bad requests
are one-line errors.
"""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.calibration.cached import CachedLikelihood, distinct_observations
from evaluation.calibration.through_filter import Episodes, fit_through_filter, log_score
from evaluation.simulate import chain_users
from mapfilter import HistogramFilter, ParticleFilter, UniformSuccessors
from maps.errors import DataError
from maps.synthetic import synthetic_city
from observation_models import BSDModel, Tempered, TurnModel
from observation_models.base import ObservationModel
from observation_models.example_compass import Compass
from observation_models.heading_change import HeadingChangeModel
from observation_models.parameters import rebuilt


@pytest.fixture(scope="module")
def city():
    return synthetic_city(seed=3)


def _factory(city):
    motion = UniformSuccessors()
    return lambda obs, trans: HistogramFilter(city, obs, trans, motion)


def _users(city, obs, trans, n_routes=300, length=20, seed=0):
    users = chain_users(city, UniformSuccessors(), obs, trans, n_routes, length, np.random.default_rng(seed))
    return Episodes(users.observations, users.between, users.routes)


def test_fit_recovers_the_bit_accuracy(city):
    episodes = _users(city, [BSDModel(0.75)], [TurnModel("binary", 0.0, 30.0)])
    fit = fit_through_filter(_factory(city), city, [BSDModel(0.95)], [TurnModel("binary", 0.0, 30.0)], episodes,
                             only=["observations[0].q"], progress=False)
    assert fit.converged and fit.score > fit.start_score
    assert abs(fit.values["observations[0].q"] - 0.75) < 0.03
    assert fit.observation_models[0].q == pytest.approx(fit.values["observations[0].q"])
    record = fit.record()
    assert record["fitted"] == ["observations[0].q"] and record["converged"] is True and "log posterior" in record["score"]


def test_cached_rescaling_parameter_recovers_the_compass_sigma(city):
    truth = [BSDModel(0.7), Compass(20.0)]
    episodes = _users(city, truth, [])
    fit = fit_through_filter(_factory(city), city, [BSDModel(0.7), Compass(60.0)], [], episodes,
                             only=["observations[1].sigma_deg"], progress=False)
    assert abs(fit.values["observations[1].sigma_deg"] - 20.0) < 3.0
    # the cached log-likelihoods score what the rebuilt models score
    assert log_score(_factory(city)(fit.observation_models, []), episodes) == pytest.approx(fit.score, abs=1e-9)


def test_transition_parameters_are_fitted_too(city):
    truth_trans = [TurnModel("binary", 0.1, 30.0), HeadingChangeModel(10.0)]
    episodes = _users(city, [BSDModel(0.7)], truth_trans, n_routes=200)
    start = [TurnModel("binary", 0.01, 30.0), HeadingChangeModel(30.0)]
    fit = fit_through_filter(_factory(city), city, [BSDModel(0.7)], start, episodes,
                             only=["turns.eps", "heading.sigma_deg"], progress=False,
                             labels={"transitions": ["turns", "heading"], "observations": ["bits"]})
    assert set(fit.values) == {"turns.eps", "heading.sigma_deg"}
    assert abs(fit.values["turns.eps"] - 0.1) < 0.04
    assert abs(fit.values["heading.sigma_deg"] - 10.0) < 3.0
    assert fit.transition_models[1].sigma_deg == pytest.approx(fit.values["heading.sigma_deg"])


def test_a_turn_code_that_says_nothing_is_fitted_as_such(city):
    """The error rate is searched up to the uninformative one, (C - 1) / C: an lr code (three codes) read at
    random fits near 2/3, beyond the binary code's 1/2 where the search used to stop."""
    from observation_models.parameters import free_parameters

    assert free_parameters(TurnModel("binary"))[0].search_range[1] == 0.5
    assert free_parameters(TurnModel("lr"))[0].search_range[1] == pytest.approx(2 / 3)
    episodes = _users(city, [BSDModel(0.8)], [TurnModel("lr", 2 / 3, 30.0)], n_routes=200)
    fit = fit_through_filter(_factory(city), city, [BSDModel(0.8)], [TurnModel("lr", 0.1, 30.0)], episodes,
                             only=["transitions[0].eps"], progress=False)
    assert fit.values["transitions[0].eps"] > 0.6


class UserBits(ObservationModel):
    """A user's sensor that says nothing of calibration: only a ``temperature`` constructor argument."""

    consumes = "bsd bits"

    def __init__(self, q: float = 0.9, temperature: float = 1.0) -> None:
        self.q, self.temperature = q, temperature

    def log_likelihood(self, observation, graph):
        h = np.abs(graph.bsd.astype(int) - np.asarray(observation, dtype=int)).sum(axis=1)
        return self.temperature * ((4 - h) * np.log(self.q) + h * np.log(1 - self.q))

    def simulate(self, state, graph, rng):
        return BSDModel(self.q).simulate(state, graph, rng)


def test_a_user_model_gets_the_same_fit(city):
    episodes = _users(city, [BSDModel(0.75)], [])
    user = UserBits(q=0.95)
    assert [p.name for p in user.free_parameters()] == ["temperature"]  # discovered, nothing declared
    fit = fit_through_filter(_factory(city), city, [user], [], episodes, progress=False)
    t = fit.values["observations[0].temperature"]
    assert 0.2 < t < 0.8  # an over-confident q discounted: log(0.75/0.25) / log(0.95/0.05) = 0.37
    assert isinstance(fit.observation_models[0], UserBits) and fit.observation_models[0].temperature == t


def test_one_sensor_counted_twice_gets_exponents_summing_to_one(city):
    users = chain_users(city, UniformSuccessors(), [BSDModel(0.75)], [], 300, 20, np.random.default_rng(4))
    bits = users.observations[0]
    episodes = Episodes([bits, bits], [], users.routes)  # the same observation twice: shared information
    fit = fit_through_filter(_factory(city), city, [BSDModel(0.75), BSDModel(0.75)], [], episodes,
                             only=["observations[0].exponent", "observations[1].exponent"], joint_exponents=True,
                             progress=False)
    assert fit.exponents is not None and abs(sum(fit.exponents) - 1.0) < 0.15
    assert all(isinstance(m, Tempered) for m in fit.observation_models)


def test_one_exponent_shared_by_exchangeable_sensors(city):
    users = chain_users(city, UniformSuccessors(), [BSDModel(0.75)], [], 300, 20, np.random.default_rng(4))
    bits = users.observations[0]
    episodes = Episodes([bits, bits, bits], [], users.routes)  # one sensor counted three times
    fit = fit_through_filter(_factory(city), city, [BSDModel(0.75)] * 3, [], episodes, only=["exponent"],
                             joint_exponents="shared", progress=False)
    assert list(fit.values) == ["exponent"] and abs(fit.values["exponent"] - 1 / 3) < 0.06
    assert fit.exponents == [fit.values["exponent"]] * 3


def test_a_particle_filter_is_fitted_the_same_way(city):
    episodes = _users(city, [BSDModel(0.75)], [], n_routes=100, length=15)
    fit = fit_through_filter(lambda obs, trans: ParticleFilter(city, obs, 2000, trans, UniformSuccessors(), seed=1),
                             city, [BSDModel(0.95)], [], episodes, progress=False)
    # sampled posteriors (particles miss the truth more often at a sharp q): near, and below, the exact fit's
    assert 0.6 < fit.values["observations[0].q"] < 0.8 and fit.score > fit.start_score


def test_a_fit_stopped_early_says_so(city):
    episodes = _users(city, [BSDModel(0.75)], [TurnModel("binary", 0.05, 30.0)], n_routes=50)
    fit = fit_through_filter(_factory(city), city, [BSDModel(0.95)], [TurnModel("binary", 0.2, 30.0)], episodes,
                             max_evaluations=3, progress=False)
    assert fit.converged is False and fit.message and fit.record()["converged"] is False


def test_a_hard_limit_below_the_log_search_is_tried(city):
    episodes = _users(city, [BSDModel(0.75)], [TurnModel("binary", 0.0, 30.0)], n_routes=100)
    fit = fit_through_filter(_factory(city), city, [BSDModel(0.75)], [TurnModel("binary", 0.05, 30.0)], episodes,
                             progress=False)
    assert fit.values["transitions[0].eps"] == 0.0  # exact turns: the hard constraint scores best


def test_bad_fit_requests_are_one_line_errors(city):
    episodes = _users(city, [BSDModel(0.75)], [], n_routes=5, length=4)
    from observation_models import ConfusionBSDModel

    with pytest.raises(DataError, match="no free parameter"):
        fit_through_filter(_factory(city), city, [ConfusionBSDModel(0.8, 0.8)], [], episodes, progress=False)
    with pytest.raises(DataError, match="no free parameter observations\\[0\\].sigma"):
        fit_through_filter(_factory(city), city, [BSDModel(0.8)], [], episodes, only=["observations[0].sigma"],
                           progress=False)
    with pytest.raises(DataError, match="batches"):
        fit_through_filter(_factory(city), city, [BSDModel(0.8), BSDModel(0.8)], [], episodes, progress=False)
    with pytest.raises(DataError, match="q = 1.5"):
        rebuilt(BSDModel(0.8), {"q": 1.5})


def test_the_filter_never_writes_into_a_models_table(city):
    users = chain_users(city, UniformSuccessors(), [BSDModel(0.75)], [], 5, 6, np.random.default_rng(5))
    cached = distinct_observations(BSDModel(0.75), users.observations[0], city)
    before = cached.log_table.copy()
    model = CachedLikelihood(cached.log_table, 1.0)  # its table's transpose is C-contiguous
    HistogramFilter(city, model).run_batch(cached.ids)
    np.testing.assert_array_equal(cached.log_table, before)
    direct = HistogramFilter(city, BSDModel(0.75)).run_batch(users.observations[0])
    np.testing.assert_array_equal(HistogramFilter(city, model).run_batch(cached.ids).estimates, direct.estimates)


def test_a_step_whose_truth_is_unknown_is_filtered_and_not_scored(city):
    episodes = _users(city, [BSDModel(0.75)], [TurnModel("binary", 0.0, 30.0)], n_routes=20, length=8, seed=7)
    filt = HistogramFilter(city, BSDModel(0.75), TurnModel("binary", 0.0, 30.0), UniformSuccessors())
    full = log_score(filt, episodes)
    unknown = episodes.truth.copy()
    unknown[:, 2:5] = -1  # e.g. a real route's panoramas off every road of the map
    partial = Episodes(episodes.observations, episodes.between, unknown)
    # the same run: the known steps score what they scored with every truth known ...
    from mapfilter.collect import StateProbability
    asked = StateProbability(episodes.truth)
    p = filt.run_batch(episodes.observations[0], episodes.between[0], collect=[asked])[asked.name]
    keep = unknown >= 0
    assert log_score(filt, partial) == pytest.approx(float(np.mean(np.log(np.maximum(p[keep], 1e-30)))), rel=1e-12)
    assert log_score(filt, partial) != pytest.approx(full, rel=1e-6)
    # ... and the unknown steps' observations still moved the filter: with them dropped it scores otherwise
    cut = Episodes([episodes.observations[0][:, 5:]], [episodes.between[0][:, 5:]], episodes.truth[:, 5:])
    assert log_score(filt, cut) != pytest.approx(float(np.mean(np.log(np.maximum(p[:, 5:], 1e-30)))), rel=1e-6)
    for bad in (np.full_like(unknown, -1), np.where(keep, unknown, -2)):
        with pytest.raises(DataError, match="true states >= 0"):
            Episodes(episodes.observations, episodes.between, bad)


def test_the_steps_whose_truth_the_filter_dropped_are_counted(city):
    """A hard turn constraint (eps = 0) against turn codes that are wrong a fifth of the time excludes the true
    state at some steps: those score the floor, and the fit's record counts them; exact models drop none."""
    from evaluation.calibration.through_filter import FLOOR, floored_steps, truth_probabilities

    episodes = _users(city, [BSDModel(0.75)], [TurnModel("binary", 0.2, 30.0)], n_routes=30, length=10, seed=3)
    hard = HistogramFilter(city, BSDModel(0.75), TurnModel("binary", 0.0, 30.0), UniformSuccessors())
    p = truth_probabilities(hard, episodes)
    dropped = floored_steps(hard, episodes)
    assert dropped == int((p <= FLOOR).sum()) > 0
    assert log_score(hard, episodes) == pytest.approx(float(np.mean(np.log(np.maximum(p, FLOOR)))), rel=1e-12)
    exact = HistogramFilter(city, BSDModel(0.75), TurnModel("binary", 0.2, 30.0), UniformSuccessors())
    assert floored_steps(exact, episodes) == 0
    fit = fit_through_filter(_factory(city), city, [BSDModel(0.75)], [TurnModel("binary", 0.0, 30.0)], episodes,
                             only=["observations[0].q"], progress=False)
    assert fit.record()["floored_steps"] == fit.floored_steps > 0  # the turn error was not fitted: still dropped
