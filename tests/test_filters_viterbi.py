"""ViterbiMatcher: cross-check with the published route search, batch == single, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from _filter_graphs import random_graph, random_walk

from mapfilter import HammingRouteMatcher, NoUTurn, ViterbiMatcher
from maps.errors import DataError
from maps.turns import route_turns
from observation_models import BSDModel, TurnModel


def _cross_check(graph, n_routes, length, turn_mode, seed):
    rng = np.random.default_rng(seed)
    model = BSDModel(0.75)
    routes = np.stack([random_walk(graph, length, rng) for _ in range(n_routes)])
    obs = np.stack([[model.simulate(s, graph, rng) for s in r] for r in routes])
    if turn_mode == "none":
        turns, tm = np.zeros((n_routes, length - 1), dtype=np.int64), None
    else:
        turns = np.stack([route_turns(graph.heading, r, turn_mode, 30) for r in routes])
        tm = TurnModel(turn_mode, eps=0.0, threshold=30)
    hrm = HammingRouteMatcher(graph, turn_threshold=30)
    vm = ViterbiMatcher(graph, None, tm)
    compared = 0
    for r in range(n_routes):
        res = vm.match(obs[r], turns[r] if tm else None)
        pub = hrm.search(obs[r], turns[r], turn_mode)
        for m in range(length):
            v = res.routes[m, : m + 1]
            if res.tie[m] or v[0] < 0 or len(set(v.tolist())) < m + 1:
                continue
            np.testing.assert_array_equal(v, pub.best_route(m))
            compared += 1
    return compared


@pytest.mark.parametrize("turn_mode", ["none", "binary", "lr"])
def test_hamming_viterbi_equals_published_search_without_revisit_or_tie(turn_mode):
    g = random_graph(80, seed=7, max_out=2)
    compared = _cross_check(g, 12, 14, turn_mode, seed=1)
    assert compared >= 20  # the check is not vacuous


def test_hamming_viterbi_on_synthetic_city():
    synthetic = pytest.importorskip("maps.synthetic")
    g = synthetic.synthetic_city(seed=0)
    assert _cross_check(g, 6, 20, "binary", seed=2) >= 20


def test_batch_equals_single_and_costs():
    g = random_graph(50, seed=2)
    rng = np.random.default_rng(3)
    model, tm = BSDModel(0.8), TurnModel("binary", eps=0.1)
    routes = np.stack([random_walk(g, 10, rng) for _ in range(4)])
    obs = np.stack([[model.simulate(s, g, rng) for s in r] for r in routes])
    turns = np.stack([route_turns(g.heading, r, "binary", 30) for r in routes])
    vm = ViterbiMatcher(g, model, tm, NoUTurn())
    batch = vm.match_batch(obs, turns)
    for r in range(4):
        res = vm.match(obs[r], turns[r])
        np.testing.assert_array_equal(batch[r], res.routes)
        assert np.all(np.diff(res.cost) >= 0)  # costs only accumulate
        route = res.route
        assert all(route[m + 1] in g.successors(route[m]) for m in range(9))
        assert all(route[m + 2] != route[m] for m in range(8))  # no U-turn with NoUTurn


def test_bad_input():
    g = random_graph(10, seed=0)
    with pytest.raises(DataError):
        ViterbiMatcher(g).match(np.array([[1, 0, 2, 0]]))
    with pytest.raises(DataError):
        ViterbiMatcher(g, BSDModel(0.8)).match(np.zeros((3, 5)))
