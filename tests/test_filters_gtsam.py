"""gtsam as the oracle: histogram-filter marginals == sum-product, Viterbi route == max-product (≤ 100 states)."""

from __future__ import annotations

import numpy as np
import pytest
from _filter_graphs import random_graph, random_walk

from mapfilter import HistogramFilter, ViterbiMatcher
from mapfilter.motion import edge_moves
from maps.turns import route_turns
from observation_models import BSDModel, TurnModel

gtsam = pytest.importorskip("gtsam")


def factor_graph(graph, model, turn_model, obs, turns):
    """The HMM of the filter as a gtsam DiscreteFactorGraph over x_0..x_T (uniform prior, uniform successors)."""
    n, n_steps = graph.n_states, len(obs)
    keys = [(t, n) for t in range(n_steps)]
    fg = gtsam.DiscreteFactorGraph()
    trans = np.zeros((n, n))
    deg = graph.out_degree()
    src = graph.edge_sources()
    codes = turn_model.move_codes(edge_moves(graph))
    tw = np.exp(turn_model.log_table())
    for t in range(n_steps):
        lik = np.exp(model.log_likelihood(obs[t], graph))
        fg.add([keys[t]], (lik / n if t == 0 else lik).tolist())
        if t > 0:
            trans[:] = 0.0
            np.add.at(trans, (src, graph.succ_indices), tw[turns[t - 1], codes] / deg[src])
            fg.add([keys[t - 1], keys[t]], trans.ravel().tolist())  # first key most significant
    return fg, keys


def last_marginal(fg, keys):
    ordering = gtsam.Ordering()
    for k, _ in keys:
        ordering.push_back(k)  # x_T eliminated last: the root conditional is its marginal
    bn = fg.sumProduct(ordering)
    root = bn.at(bn.size() - 1)
    out = np.empty(keys[-1][1])
    for i in range(out.size):
        v = gtsam.DiscreteValues()
        v[keys[-1][0]] = i
        out[i] = root(v)
    return out / out.sum()


@pytest.mark.parametrize("seed,n,steps,eps", [(0, 30, 10, 0.1), (1, 60, 20, 0.05), (2, 100, 30, 0.2), (3, 40, 15, 0.0)])
def test_histogram_marginals_equal_sum_product(seed, n, steps, eps):
    g = random_graph(n, seed=seed)
    rng = np.random.default_rng(seed)
    model, tm = BSDModel(0.7), TurnModel("binary", eps=eps, threshold=30)
    route = random_walk(g, steps, rng)
    obs = np.stack([model.simulate(s, g, rng) for s in route])
    turns = route_turns(g.heading, route, "binary", 30)
    fg, keys = factor_graph(g, model, tm, obs, turns)
    want = last_marginal(fg, keys)
    got = list(HistogramFilter(g, model, tm).run(obs, turns))[-1].probabilities
    np.testing.assert_allclose(got, want, atol=1e-9)
    # and the DiscreteMarginals view agrees
    np.testing.assert_allclose(gtsam.DiscreteMarginals(fg).marginalProbabilities(keys[-1]), want, atol=1e-9)


@pytest.mark.parametrize("seed,n,steps", [(4, 30, 10), (5, 80, 20), (6, 100, 30)])
def test_viterbi_route_equals_max_product(seed, n, steps):
    g = random_graph(n, seed=seed)
    rng = np.random.default_rng(seed)
    model, tm = BSDModel(0.7), TurnModel("binary", eps=0.1, threshold=30)
    for _ in range(20):  # the oracle needs a unique best route: draw until the instance has one
        route = random_walk(g, steps, rng)
        obs = np.stack([model.simulate(s, g, rng) for s in route])
        turns = route_turns(g.heading, route, "binary", 30)
        res = ViterbiMatcher(g, model, tm).match(obs, turns)
        if not res.tie[-1]:
            break
    assert not res.tie[-1]
    fg, keys = factor_graph(g, model, tm, obs, turns)
    for assignment in (fg.optimize(), fg.maxProduct().argmax()):
        want = [assignment[k] for k, _ in keys]
        assert res.route.tolist() == want
