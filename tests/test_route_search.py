"""The exact Hamming route matcher on hand-built graphs with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.benchmarks.bench_route_search import naive_search
from mapfilter.route_search import HammingRouteMatcher, RouteSearchMatcher
from maps.errors import DataError
from maps.location_graph import LocationGraph, csr_from_lists


def make_graph(succ: list[list[int]], bsd: np.ndarray, heading: np.ndarray | None = None) -> LocationGraph:
    n = len(succ)
    indptr, indices = csr_from_lists(succ)
    return LocationGraph(xy=np.zeros((n, 2)), heading=np.zeros(n) if heading is None else heading,
                         succ_indptr=indptr, succ_indices=indices, bsd=bsd)


def random_graph(rng: np.random.Generator, n: int = 150) -> LocationGraph:
    succ = [sorted(set(rng.choice(n, size=rng.integers(1, 4), replace=False).tolist()) - {i}) for i in range(n)]
    return make_graph(succ, rng.integers(0, 2, (n, 4)), heading=rng.uniform(0, 360, n))


def test_known_best_route_has_zero_distance():
    bsd = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1],
                    [1, 1, 0, 0], [0, 1, 1, 0], [0, 0, 1, 1], [1, 0, 0, 1]])
    g = make_graph([[1], [2], [3], [], [5], [6], [7], []], bsd)
    res = HammingRouteMatcher(g).search(bsd[[4, 5, 6, 7]])
    assert res.best_route(3).tolist() == [4, 5, 6, 7]
    assert res.top_cost[3, 0] == 0
    assert res.n_candidates.tolist() == [8, 6, 4, 2]  # chains shrink as routes run off their ends
    assert res.estimates.tolist() == [4, 5, 6, 7]


def test_ties_keep_extension_order():
    # 0 -> (2, 1) in this successor order; 1 and 2 carry the same bits: the tie goes to [0, 2]
    bsd = np.array([[1, 1, 1, 1], [0, 0, 0, 0], [0, 0, 0, 0], [1, 1, 1, 1]])
    g = make_graph([[2, 1], [], [], [1]], bsd)
    res = HammingRouteMatcher(g, top_k=3).search(bsd[[0, 1]])
    assert res.top_routes[1, 0, :2].tolist() == [0, 2]
    assert res.top_routes[1, 1, :2].tolist() == [0, 1]
    assert res.top_routes[1, 2, :2].tolist() == [3, 1]  # distance 0 too, but extended after state 0's
    # at step one, all-ones states tie (0 before 3) ahead of the all-zeros ones
    assert res.top_routes[0, :, 0].tolist() == [0, 3, 1]


def test_no_location_twice_in_a_route():
    bsd = np.array([[1, 0, 0, 0], [0, 1, 0, 0]])
    g = make_graph([[1], [0]], bsd)
    res = HammingRouteMatcher(g).search(bsd[[0, 1, 0]])
    assert res.n_candidates.tolist() == [2, 2, 0]
    assert res.best_route(2).size == 0


def test_turn_filter_keeps_only_matching_turns():
    # 0 heads north, goes to 1 (north, straight) or 2 (east, a right turn)
    bsd = np.zeros((3, 4), dtype=np.uint8)
    g = make_graph([[1, 2], [], []], bsd, heading=np.array([0.0, 5.0, 90.0]))
    m = HammingRouteMatcher(g)
    assert m.search(bsd[[0, 0]], turns=np.array([1]), turn_mode="binary").best_route(1).tolist() == [0, 2]
    assert m.search(bsd[[0, 0]], turns=np.array([0]), turn_mode="binary").best_route(1).tolist() == [0, 1]
    assert m.search(bsd[[0, 0]], turns=np.array([2]), turn_mode="lr").best_route(1).tolist() == [0, 2]
    assert m.search(bsd[[0, 0]], turns=np.array([1]), turn_mode="lr").n_candidates[1] == 0


def test_culling_floor_matches_published_arithmetic():
    # floor(29 / 100 * 100) is 28 in IEEE doubles, as in MATLAB: the published code drops one candidate
    g = make_graph([[] for _ in range(29)], np.zeros((29, 4), dtype=np.uint8))
    res = RouteSearchMatcher(g, cull_percent=100, min_candidates=0).search_costs(np.zeros((1, 29)))
    assert res.n_candidates[0] == 28
    res = RouteSearchMatcher(g, cull_percent=50, min_candidates=10).search_costs(np.zeros((1, 29)))
    assert res.n_candidates[0] == 14


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kernel_equals_direct_port_of_published_search(seed):
    rng = np.random.default_rng(seed)
    g = random_graph(rng)
    from evaluation.simulate import random_routes
    from maps.turns import route_turns

    route = random_routes(g, 1, 10, rng)[0]
    obs = rng.integers(0, 2, (10, 4))
    turns = route_turns(g.heading, route, "binary", 30.0)  # the true route always survives the filter
    for use_turns in (False, True):
        naive = naive_search(g, obs, turns if use_turns else None)
        res = HammingRouteMatcher(g).search(obs, turns if use_turns else None, "binary" if use_turns else "none")
        for m, expected in enumerate(naive):
            assert res.best_route(m).tolist() == expected.tolist(), (use_turns, m)
        assert res.n_candidates[-1] > 0  # the comparison reached the last step with live candidates


def test_batch_search_equals_single_search():
    rng = np.random.default_rng(5)
    g = random_graph(rng)
    obs = rng.integers(0, 2, (6, 10, 4))
    turns = rng.integers(0, 2, (6, 9))
    m = HammingRouteMatcher(g)
    best, n_cand = m.search_many(obs, turns, "binary", progress=False)
    for r in range(6):
        single = m.search(obs[r], turns[r], "binary")
        assert np.array_equal(best[r], single.top_routes[:, 0, :])
        assert np.array_equal(n_cand[r], single.n_candidates)


def test_bad_input_is_rejected_with_a_clear_message():
    g = make_graph([[1], []], np.zeros((2, 4), dtype=np.uint8))
    m = HammingRouteMatcher(g)
    with pytest.raises(DataError, match="bits 0/1"):
        m.search(np.array([[0, 2, 0, 0]]))
    with pytest.raises(DataError, match="4 bits"):
        m.search(np.array([[0, 1, 0]]))
    with pytest.raises(DataError, match="needs the observed turn"):
        m.search(np.zeros((2, 4)), turn_mode="binary")
    with pytest.raises(DataError, match="turns"):
        m.search(np.zeros((2, 4)), turn_mode="sideways")
    with pytest.raises(DataError, match="cull_percent"):
        HammingRouteMatcher(g, cull_percent=0)
