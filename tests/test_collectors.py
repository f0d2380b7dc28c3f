"""The collectors of :mod:`mapfilter.collect`, run through ``collect=`` in both filters, against the beliefs of a
step-by-step run and against the numbers computed by hand."""

from __future__ import annotations

import numpy as np
import pytest
from _filter_graphs import random_graph, random_walk

from mapfilter import HistogramFilter, ParticleFilter
from mapfilter.collect import Entropy, Estimate, LogEvidence, MaxProbability, ModeMean, Reinitialised, TopK
from observation_models import BSDModel

COLLECTORS = [Estimate(), MaxProbability(), Reinitialised(), ModeMean(15.0), TopK(4), Entropy(), LogEvidence()]


@pytest.fixture(scope="module")
def case():
    g = random_graph(60, seed=4)
    rng = np.random.default_rng(2)
    model = BSDModel(0.8)
    routes = np.stack([random_walk(g, 12, rng) for _ in range(5)])
    return g, model, model.simulate_many(routes, g, rng)


@pytest.mark.parametrize("kind", ["histogram", "particle"])
def test_collect_equals_a_step_by_step_run(case, kind):
    g, model, obs = case
    filt = HistogramFilter(g, model) if kind == "histogram" else ParticleFilter(g, model, 3000, seed=7)
    got = filt.run_batch(obs, collect=COLLECTORS)
    assert set(got) == {c.name for c in COLLECTORS}
    assert got.top_k.shape == (5, 12, 4, 2) and got.mode_position.shape == (5, 12, 2)
    for r in range(obs.shape[0]):
        filt.reset()
        for m, o in enumerate(obs[r]):
            b = filt.step(o)
            assert got.estimates[r, m] == b.argmax and got.max_probability[r, m] == pytest.approx(b.max_probability)
            assert got.entropy[r, m] == pytest.approx(b.entropy) and got.log_evidence[r, m] == pytest.approx(
                b.log_evidence)
            np.testing.assert_allclose(got.mode_position[r, m], b.mode_position(15.0))
            idx, p = b.top_k(4)
            np.testing.assert_array_equal(got.top_k[r, m, : idx.size, 0], idx)
    # what each summary means, whatever the filter
    top = got.top_k[..., 1]
    assert np.all(np.diff(np.nan_to_num(top, nan=0.0), axis=-1) <= 1e-12)  # heaviest first
    np.testing.assert_allclose(top[..., 0], got.max_probability)
    assert np.all((got.entropy >= -1e-12) & (got.entropy <= np.log(g.n_states) + 1e-9))
    assert not got.reinitialised.any()


def test_collected_log_evidence_and_entropy_by_hand(case):
    """First step of the exact filter from a uniform prior: evidence = mean likelihood, entropy of the posterior."""
    g, model, obs = case
    got = HistogramFilter(g, model).run_batch(obs, collect=[LogEvidence(), Entropy(), MaxProbability()])
    for r in range(obs.shape[0]):
        lik = np.exp(model.log_likelihood(obs[r, 0], g))
        post = lik / lik.sum()
        assert got.log_evidence[r, 0] == pytest.approx(np.log(lik.mean()))
        assert got.entropy[r, 0] == pytest.approx(-np.sum(post * np.log(post)))
        assert got.max_probability[r, 0] == pytest.approx(post.max())


def test_kernel_collectors_take_the_fast_path_with_the_same_result(case):
    g, model, obs = case
    filt = HistogramFilter(g, model)
    fast = filt.run_batch(obs, collect=[Estimate(), MaxProbability()])
    slow = filt.run_batch(obs, collect=[Estimate(), MaxProbability(), Entropy()])
    np.testing.assert_array_equal(fast.estimates, slow.estimates)
    np.testing.assert_allclose(fast.max_probability, slow.max_probability)
