"""The thesis matcher against the exact exhaustive search, its database and bootstrapping."""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.routes.evaluate import simulated_task_on_graph
from mapfilter.route_search import HammingRouteMatcher
from mapfilter.thesis_matcher import ThesisMatcher, build_route_database, first_bootstrapped, route_overlap
from maps.descriptors import pack_route
from maps.errors import DataError
from maps.location_graph import LocationGraph
from maps.synthetic import synthetic_city


@pytest.fixture(scope="module")
def city() -> LocationGraph:
    return synthetic_city(seed=0)


def _brute_routes(graph: LocationGraph, length: int) -> set[tuple[int, ...]]:
    routes = [(s,) for s in range(graph.n_states)]
    for _ in range(length - 1):
        routes = [r + (int(t),) for r in routes for t in graph.successors(r[-1]) if t not in r]
    return set(routes)


def test_database_holds_every_non_revisiting_route(city: LocationGraph) -> None:
    db = build_route_database(city, max_length=5, turn_mode="lr")
    for length in (1, 3, 5):
        got = db.routes(length, np.arange(db.last[length - 1].shape[0]))
        assert {tuple(r) for r in got.tolist()} == _brute_routes(city, length)
        assert len(got) == len({tuple(r) for r in got.tolist()})
        bits = city.bsd[got]
        assert all(pack_route(b) == int(d) for b, d in zip(bits[:50], db.desc[length - 1][:50]))
    assert db.n_routes == sum(a.shape[0] for a in db.last)
    assert db.nbytes < db.raw_nbytes * 2


@pytest.mark.parametrize("turn_mode", ["none", "binary", "lr"])
@pytest.mark.parametrize("index", ["bktree", "scan"])
def test_same_best_distance_as_exhaustive_search(city: LocationGraph, turn_mode: str, index: str) -> None:
    task = simulated_task_on_graph(city, 0.75, turn_mode, 12, 10, seed=3)
    exact = HammingRouteMatcher(city, turn_threshold=task.turn_threshold)
    thesis = ThesisMatcher(city, turn_mode=turn_mode, turn_threshold=task.turn_threshold, db_length=10, index=index)
    for r in range(task.routes.shape[0]):
        obs, turns = task.observed[0][r], task.turns[r]
        want = exact.search(obs, turns, turn_mode).top_cost[:, 0]
        res = thesis.match(obs, turns)
        np.testing.assert_array_equal(res.best_cost, want)
        # the reported best route really has that cost and is a valid non-revisiting walk
        route = res.best_routes[-1]
        assert len(set(route.tolist())) == route.size
        assert int((city.bsd[route] != obs).sum()) == res.best_cost[-1]


def test_dynamic_database_tracks_noise_free_routes(city: LocationGraph) -> None:
    task = simulated_task_on_graph(city, 1.0, "lr", 20, 30, seed=1)
    m = ThesisMatcher(city, turn_mode="lr", turn_threshold=task.turn_threshold, db_length=8)
    hits = [m.match(task.observed[0][r], task.turns[r]) for r in range(20)]
    assert np.mean([h.estimates[-1] == task.routes[r, -1] for r, h in enumerate(hits)]) >= 0.95
    assert np.mean([0 <= h.localised_step < 30 for h in hits]) >= 0.95
    assert m.memory_report()["db_routes"] == m.db.n_routes


def test_overlap_and_bootstrap_helpers() -> None:
    assert route_overlap(np.array([1, 2, 3, 4, 5]), np.array([2, 3, 4, 5, 6])) == pytest.approx(0.8)
    assert route_overlap(np.array([-1, -1]), np.array([1])) == 0.0
    assert first_bootstrapped(np.array([0, 1, 1, 0, 1, 1, 1, 1, 1, 1], bool), hold=5) == 8
    assert first_bootstrapped(np.zeros(4, bool)) == -1


def test_bad_arguments(city: LocationGraph) -> None:
    with pytest.raises(DataError):
        ThesisMatcher(city, db_length=17)
    with pytest.raises(DataError):
        ThesisMatcher(city, index="kd")
    m = ThesisMatcher(city, turn_mode="lr", db_length=3)
    with pytest.raises(DataError):
        m.match(city.bsd[:4], None)
