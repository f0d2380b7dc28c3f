"""The evaluate methods bayes / particle / viterbi on virtual users, and the mixture model."""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.routes.evaluate import evaluate_task, simulated_task_on_graph
from evaluation.routes.methods import available_methods, get_method
from maps.errors import DataError
from observation_models import BSDModel, MixtureModel


@pytest.fixture(scope="module")
def city():
    return pytest.importorskip("maps.synthetic").synthetic_city(seed=0)


def test_methods_are_registered():
    assert {"bayes", "particle", "viterbi", "hamming"} <= set(available_methods())


@pytest.mark.parametrize("turns", ["none", "binary", "lr"])
def test_methods_on_virtual_users(city, turns):
    task = simulated_task_on_graph(city, 0.85, turns, 20, 25, seed=1, options={"particles": 2000, "seed": 0})
    scores = {}
    for name in ("bayes", "particle", "viterbi"):
        out = get_method(name)(task)
        assert out.estimates.shape == (20, 25)
        assert np.all((out.estimates >= 0) & (out.estimates < city.n_states))
        scores[name] = (out.estimates[:, -1] == task.routes[:, -1]).mean()
        if name == "viterbi":
            assert out.best_routes is not None and out.best_routes.shape == (20, 25, 25)
    assert scores["bayes"] >= 0.7 and scores["particle"] >= 0.6 and scores["viterbi"] >= 0.6
    payload = evaluate_task(task, "viterbi", city.name, "simulated").payload
    assert "top1_last5" in payload and len(payload["top1"]) == 25


def test_mixture_model_averages_likelihoods(city):
    a, b = BSDModel(0.9), BSDModel(0.6)
    m = MixtureModel([a, b], [0.25, 0.75])
    o = np.array([1, 0, 1, 0])
    want = np.log(0.25 * np.exp(a.log_likelihood(o, city)) + 0.75 * np.exp(b.log_likelihood(o, city)))
    np.testing.assert_allclose(m.log_likelihood(o, city), want)
    np.testing.assert_allclose(m.table(city)[:, m.encode(o)], want)
    with pytest.raises(DataError):
        MixtureModel([a, b], [1.0, -1.0])


def test_bad_method_options(city):
    task = simulated_task_on_graph(city, 0.8, "binary", 2, 5, seed=0, options={"particles": -3})
    with pytest.raises(DataError, match="n_particles"):
        get_method("particle")(task)
    task.options = {"motion": "teleport"}
    with pytest.raises(DataError, match="motion"):
        get_method("bayes")(task)
