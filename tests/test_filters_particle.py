"""ParticleFilter: convergence on the synthetic city, seeding, resampling, collapse, dense odometry, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from _filter_graphs import random_graph, random_walk

from mapfilter import HistogramFilter, OdometryMotion, ParticleFilter
from mapfilter.motion import edge_moves
from mapfilter.resampling import SCHEMES, resample_indices
from maps.errors import DataError
from maps.turns import route_turns
from observation_models import BSDModel, TurnModel
from observation_models.odometry import OdometryModel


@pytest.fixture(scope="module")
def city():
    return pytest.importorskip("maps.synthetic").synthetic_city(seed=0)


def _routes(graph, n, length, seed, q=0.9):
    from evaluation.simulate import random_routes

    rng = np.random.default_rng(seed)
    routes = random_routes(graph, n, length, rng)
    model = BSDModel(q)
    obs = np.stack([[model.simulate(s, graph, rng) for s in r] for r in routes])
    turns = np.stack([route_turns(graph.heading, r, "binary", 30) for r in routes])
    return routes, obs, turns, model


def test_converges_on_synthetic_city(city):
    routes, obs, turns, model = _routes(city, 12, 30, seed=0)
    pf = ParticleFilter(city, model, n_particles=4000, transitions=TurnModel("binary", 0.0, 30), seed=0)
    res = pf.run_batch(obs, turns)
    assert (res.estimates[:, -1] == routes[:, -1]).mean() >= 0.8
    assert (res.estimates[:, 0] == routes[:, 0]).mean() < 0.3  # it really had to converge
    # single-route API (uniforms from the filter's numpy Generator) converges too
    pf.reset()
    beliefs = list(pf.run(obs[0], turns[0]))
    assert beliefs[-1].argmax == routes[0, -1] and pf.n_resampled > 0
    assert all(np.isfinite(b.probabilities).all() and b.probabilities.sum() == pytest.approx(1.0) for b in beliefs)


def test_seeded_and_reproducible(city):
    routes, obs, turns, model = _routes(city, 3, 10, seed=1)
    a = ParticleFilter(city, model, 500, seed=3).run_batch(obs, turns)
    b = ParticleFilter(city, model, 500, seed=3).run_batch(obs, turns)
    np.testing.assert_array_equal(a.estimates, b.estimates)
    p1 = [x.probabilities for x in ParticleFilter(city, model, 300, seed=4).run(obs[0])]
    p2 = [x.probabilities for x in ParticleFilter(city, model, 300, seed=4).run(obs[0])]
    np.testing.assert_array_equal(p1[-1], p2[-1])


@pytest.mark.parametrize("scheme", SCHEMES)
def test_every_scheme_runs_in_step_and_batch(scheme):
    g = random_graph(30, seed=1)
    rng = np.random.default_rng(0)
    model = BSDModel(0.85)
    routes = np.stack([random_walk(g, 15, rng) for _ in range(3)])
    obs = model.simulate_many(routes, g, rng)
    pf = ParticleFilter(g, model, 2000, resampling=scheme, ess_threshold=0.9, seed=1)
    last = list(pf.run(obs[0]))[-1]
    assert pf.n_resampled > 0 and np.isfinite(last.probabilities).all()
    batch = pf.run_batch(obs)
    exact = HistogramFilter(g, model).run_batch(obs)
    assert (batch.estimates[:, -1] == exact.estimates[:, -1]).mean() >= 2 / 3  # agrees with the exact filter


@pytest.mark.parametrize("scheme", ["systematic", "stratified", "multinomial"])
def test_schemes_equal_filterpy_fed_the_same_uniforms(scheme, monkeypatch):
    from filterpy.monte_carlo import resampling as fp

    w = np.random.default_rng(0).random(257)
    w /= w.sum()
    u = np.random.default_rng(1).random(257)
    monkeypatch.setattr(fp, "random", lambda *size: u[0] if not size or size == ((),) else u[: size[0]])
    want = getattr(fp, f"{scheme}_resample")(w)
    got = np.empty(257, dtype=np.int64)
    resample_indices(w, u, SCHEMES.index(scheme), got)
    np.testing.assert_array_equal(got, want)


def test_residual_scheme_keeps_floor_copies_and_the_expected_counts():
    w = np.array([0.5, 0.3, 0.15, 0.05])
    counts = np.zeros(4)
    rng = np.random.default_rng(0)
    out = np.empty(10, dtype=np.int64)
    wt = np.repeat(w, [3, 3, 2, 2]) / np.repeat(w, [3, 3, 2, 2]).sum()
    for _ in range(20000):
        resample_indices(wt, rng.random(10), SCHEMES.index("residual"), out)
        copies = np.bincount(out, minlength=10)
        assert np.all(copies >= np.floor(10 * wt))  # deterministic part: floor(N w) copies each
        counts += np.bincount(out, minlength=10)[[0, 3, 6, 8]]
    np.testing.assert_allclose(counts / 20000, 10 * wt[[0, 3, 6, 8]], atol=0.02)  # unbiased (4σ)


def test_collapse_reinitialises():
    g = random_graph(20, seed=0)
    tm = TurnModel("lr", eps=0.0, threshold=30)
    prior = np.zeros(20)
    prior[0] = 1.0
    pf = ParticleFilter(g, BSDModel(0.8), 100, tm, prior=prior, seed=0)
    pf.step(g.bsd[0])
    codes = set(tm.move_codes(edge_moves(g))[g.succ_indptr[0]:g.succ_indptr[1]].tolist())
    impossible = ({0, 1, 2} - codes).pop()
    b = pf.step(g.bsd[1], between=impossible)
    assert b.reinitialised and np.isfinite(b.probabilities).all()


def test_dense_map_with_odometry_and_turns():
    from evaluation.simulate import random_routes
    from maps.synthetic import synthetic_city

    city = synthetic_city(seed=0, spacing=2.0)
    model, odo_model, tm = BSDModel(0.9), OdometryModel(0.1, 1.0), TurnModel("lr", 0.05, 60)
    motion = OdometryMotion(max_distance_m=20.0)
    chain_moves = motion.chain(city).moves
    close = []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        walk = random_routes(city, 1, 200, rng)[0]
        route = walk[::5]  # an observation every 10 m
        obs = model.simulate_many(route, city, rng)
        true = chain_moves.take(np.array([np.flatnonzero((chain_moves.src == a) & (chain_moves.dst == b))[0]
                                          for a, b in zip(route[:-1], route[1:])]))
        between = list(zip(odo_model.simulate(true, rng), tm.simulate(true, rng)))
        pf = ParticleFilter(city, model, 5000, [odo_model, tm], motion, seed=2)
        beliefs = list(pf.run(obs, between))
        close.append(np.linalg.norm(beliefs[-1].mode_xy(6.0) - city.xy[route[-1]]) < 10.0)
    assert sum(close) >= 4  # most runs end within a few metres of the truth
    with pytest.raises(DataError, match="odometry"):
        pf.step(obs[0], (1e3, 0))  # farther than the motion reaches


@pytest.mark.parametrize("n", [0, -5, 2.5])
def test_bad_particle_count(n):
    with pytest.raises(DataError, match="n_particles"):
        ParticleFilter(random_graph(5), BSDModel(0.8), n)


def test_bad_options():
    g = random_graph(5)
    with pytest.raises(DataError):
        ParticleFilter(g, BSDModel(0.8), 10, resampling="bogus")
    with pytest.raises(DataError, match="ess_threshold"):
        ParticleFilter(g, BSDModel(0.8), 10, ess_threshold=1.5)
