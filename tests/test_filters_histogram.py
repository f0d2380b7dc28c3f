"""HistogramFilter: hand-computed posteriors, turns, motion models, collapse, bad input, batch == loop == numpy."""

from __future__ import annotations

import numpy as np
import pytest
from _filter_graphs import Flat, random_graph, random_walk

from mapfilter import HistogramFilter, NoUTurn, NumpyHistogramFilter
from maps.errors import DataError
from maps.location_graph import LocationGraph, csr_from_lists
from maps.turns import route_turns
from observation_models import BSDModel, EmbeddingModel, FusedModel, TurnModel


def fork() -> LocationGraph:
    """0 -> {1, 2}; 1 -> 0; 2 -> 0. 0→1 straight, 0→2 a right turn, 2→0 a left turn."""
    ip, ix = csr_from_lists([[1, 2], [0], [0]])
    bits = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 1, 0, 0]])
    return LocationGraph(np.zeros((3, 2)), np.array([0.0, 0.0, 90.0]), ip, ix, bits)


Q = 0.8
HIT4, HIT2 = Q**4, Q**2 * (1 - Q) ** 2  # likelihood at Hamming distance 0 and 2


def test_first_step_is_prior_times_likelihood():
    b = HistogramFilter(fork(), BSDModel(Q)).step(np.array([1, 0, 0, 0]))
    np.testing.assert_allclose(b.probabilities, np.array([HIT4, HIT2, HIT2]) / (HIT4 + 2 * HIT2))
    assert b.argmax == 0 and not b.reinitialised


def test_second_step_by_hand_without_and_with_turns():
    p0 = np.array([HIT4, HIT2, HIT2]) / (HIT4 + 2 * HIT2)
    obs = np.array([[1, 0, 0, 0], [0, 1, 0, 0]])
    # no turn model: predict = [p1 + p2, p0/2, p0/2], then × likelihood of 0100 = [HIT2, HIT4, HIT4]
    pred = np.array([p0[1] + p0[2], p0[0] / 2, p0[0] / 2])
    want = pred * np.array([HIT2, HIT4, HIT4])
    got = list(HistogramFilter(fork(), BSDModel(Q)).run(obs))[-1]
    np.testing.assert_allclose(got.probabilities, want / want.sum())
    # hard binary turn "turn": only 0→2 and 2→0 survive
    tm = TurnModel("binary", eps=0.0, threshold=30)
    pred = np.array([p0[2], 0.0, p0[0] / 2])
    want = pred * np.array([HIT2, HIT4, HIT4])
    got = list(HistogramFilter(fork(), BSDModel(Q), tm).run(obs, between=[1]))[-1]
    np.testing.assert_allclose(got.probabilities, want / want.sum())
    # soft turns (eps = 0.1) and three-class turns: right = code 2 on 0→2
    tm = TurnModel("lr", eps=0.1, threshold=30)
    pred = np.array([p0[1] * 0.05 + p0[2] * 0.05, p0[0] / 2 * 0.05, p0[0] / 2 * 0.9])  # observed: right
    want = pred * np.array([HIT2, HIT4, HIT4])
    got = list(HistogramFilter(fork(), BSDModel(Q), tm).run(obs, between=[2]))[-1]
    np.testing.assert_allclose(got.probabilities, want / want.sum())


def test_no_uturn_motion_by_hand():
    ip, ix = csr_from_lists([[1], [0, 2], [1]])
    g = LocationGraph(np.zeros((3, 2)), np.zeros(3), ip, ix, np.zeros((3, 4)))
    prior = np.array([1.0, 0.0, 0.0])
    uniform = [b.probabilities for b in HistogramFilter(g, Flat(), prior=prior).run([0, 0, 0])]
    np.testing.assert_allclose(uniform[2], [0.5, 0.0, 0.5])
    second = [b.probabilities for b in HistogramFilter(g, Flat(), motion=NoUTurn(), prior=prior).run([0, 0, 0])]
    np.testing.assert_allclose(second[2], [0.0, 0.0, 1.0])


def test_collapse_reinitialises_and_never_nan():
    g = fork()
    hf = HistogramFilter(g, BSDModel(Q), TurnModel("lr", eps=0.0, threshold=30), prior=np.array([0.0, 1.0, 0.0]))
    hf.step(np.array([0, 1, 0, 0]))
    b = hf.step(np.array([1, 0, 0, 0]), between=2)  # from state 1 only a straight move exists: impossible
    assert b.reinitialised and np.all(np.isfinite(b.probabilities))
    np.testing.assert_allclose(b.probabilities, [0.0, 1.0, 0.0])  # the prior (× likelihood)
    assert np.isfinite(b.entropy) and b.log_evidence == -np.inf


def test_belief_summaries():
    b = HistogramFilter(fork(), BSDModel(Q)).step(np.array([0, 1, 0, 0]))
    idx, p = b.top_k(2)
    assert set(idx.tolist()) == {1, 2} and p[0] == pytest.approx(p[1])
    assert b.entropy == pytest.approx(-(b.probabilities * np.log(b.probabilities)).sum())


@pytest.mark.parametrize("prior", [np.zeros(3), np.array([1.0, -1.0, 1.0]), np.ones(4), np.array([np.nan, 1, 1])])
def test_bad_prior(prior):
    with pytest.raises(DataError, match="prior"):
        HistogramFilter(fork(), BSDModel(Q), prior=prior)


def test_bad_observations_and_turns():
    hf = HistogramFilter(fork(), BSDModel(Q), TurnModel("binary"))
    with pytest.raises(DataError):
        hf.step(np.array([1.0, np.nan, 0, 0]))
    with pytest.raises(DataError):
        hf.step(np.array([1, 0, 0]))
    hf.step(np.array([1, 0, 0, 0]))
    with pytest.raises(DataError, match="turn"):
        hf.step(np.array([1, 0, 0, 0]), between=3)
    with pytest.raises(DataError):
        hf.run_batch(np.zeros((2, 3, 4)), between=np.zeros((2, 5)))
    with pytest.raises(DataError):
        HistogramFilter(fork(), "not a model")  # type: ignore[arg-type]


@pytest.mark.parametrize("motion", [None, NoUTurn()])
def test_batch_equals_step_loop_and_numpy_reference(motion):
    g = random_graph(60, seed=3)
    rng = np.random.default_rng(0)
    model = BSDModel(0.75)
    tm = TurnModel("binary", eps=0.05, threshold=30)
    routes = np.stack([random_walk(g, 12, rng) for _ in range(6)])
    obs = np.stack([[model.simulate(s, g, rng) for s in r] for r in routes])
    turns = np.stack([route_turns(g.heading, r, "binary", 30) for r in routes])
    hf = HistogramFilter(g, model, tm, motion)
    batch = hf.run_batch(obs, turns)
    ref = NumpyHistogramFilter(g, model, tm, motion)
    for r in range(len(routes)):
        hf.reset()
        loop = list(hf.run(obs[r], turns[r]))
        post = ref.run_route(obs[r], turns[r])
        for m in range(12):
            np.testing.assert_allclose(loop[m].probabilities, post[m], atol=1e-12)
        np.testing.assert_array_equal(batch.estimates[r], [b.argmax for b in loop])
        np.testing.assert_allclose(batch.max_probability[r], [b.max_probability for b in loop])
    # the generic (non-table) path gives the same as the table path
    fused = FusedModel([model])
    np.testing.assert_array_equal(HistogramFilter(g, fused, tm, motion).run_batch([obs], turns).estimates,
                                  batch.estimates)


def test_embedding_model_in_filter_localises():
    g = random_graph(50, seed=1)
    rng = np.random.default_rng(2)
    x = rng.standard_normal((50, 6))
    m = EmbeddingModel(x, scale=0.5)
    route = random_walk(g, 8, rng)
    obs = np.stack([m.simulate(s, g, rng) for s in route])
    assert list(HistogramFilter(g, m).run(obs))[-1].argmax == route[-1]


def test_batch_collapse_matches_step_loop():
    g = fork()
    tm = TurnModel("lr", eps=0.0, threshold=30)
    obs = np.array([[[0, 1, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0]]])
    turns = np.array([[2, 0]])  # no right turn leaves state 1 or 2: the second step collapses
    hf = HistogramFilter(g, BSDModel(Q), tm, prior=np.array([0.0, 0.5, 0.5]))
    batch = hf.run_batch(obs, turns)
    hf.reset(np.array([0.0, 0.5, 0.5]))
    loop = list(hf.run(obs[0], turns[0]))
    np.testing.assert_array_equal(batch.reinitialised[0], [b.reinitialised for b in loop])
    assert batch.reinitialised[0, 1]
    np.testing.assert_array_equal(batch.estimates[0], [b.argmax for b in loop])
    np.testing.assert_allclose(batch.max_probability[0], [b.max_probability for b in loop])


@pytest.mark.parametrize("motion", [None, NoUTurn()])
@pytest.mark.parametrize("fused", [False, True])
def test_the_threaded_pull_gives_the_serial_step(motion, fused, monkeypatch):
    """A large map's step pulls on every thread, its mass summed in chunks: the same estimate at every step, the
    posterior within a few ulps of the serial step's and equal to the numpy reference's (linear tables, and the
    log-likelihood of a fused model; turn codes weighed in the kernel until their table recurs, then folded)."""
    from mapfilter import histogram

    g = random_graph(300, seed=5)
    rng = np.random.default_rng(1)
    model = FusedModel([BSDModel(0.75)]) if fused else BSDModel(0.75)
    tm = TurnModel("binary", eps=0.05, threshold=30)
    routes = [random_walk(g, 15, rng) for _ in range(3)]
    runs = {}
    for name, threshold in (("threaded", 0), ("serial", 1 << 62)):
        monkeypatch.setattr(histogram, "THREADED_STATES", threshold)
        hf = HistogramFilter(g, model, tm, motion, active_threshold=0.0)
        out = []
        for r in routes:
            hf.reset()
            obs = np.stack([BSDModel(0.75).simulate(s, g, np.random.default_rng(int(s))) for s in r])
            seq = [[o] for o in obs] if fused else obs  # a fused model takes one observation per component
            out += [(b.argmax, b.probabilities.copy()) for b in hf.run(seq, route_turns(g.heading, r, "binary", 30))]
        runs[name] = out
    ref = NumpyHistogramFilter(g, BSDModel(0.75), tm, motion)
    posts = [p for r in routes for p in ref.run_route(
        np.stack([BSDModel(0.75).simulate(s, g, np.random.default_rng(int(s))) for s in r]),
        route_turns(g.heading, r, "binary", 30))]
    for (ta, tp), (sa, sp), want in zip(runs["threaded"], runs["serial"], posts):
        assert ta == sa
        np.testing.assert_allclose(tp, sp, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(tp, want, atol=1e-12)


def test_the_threaded_pull_returns_to_the_active_set(monkeypatch):
    """After a dense step the filter lists the states above its threshold and goes on on the active set; the
    threaded pull's count of such states (an upper bound from its chunks) must let it, as the serial step does,
    with the same estimates."""
    from mapfilter import histogram

    g = random_graph(600, seed=8)
    rng = np.random.default_rng(3)
    route = random_walk(g, 20, rng)
    obs = np.stack([BSDModel(0.95).simulate(s, g, rng) for s in route])
    turns = route_turns(g.heading, route, "binary", 30)
    runs = {}
    for name, threshold in (("threaded", 0), ("serial", 1 << 62)):
        monkeypatch.setattr(histogram, "THREADED_STATES", threshold)
        hf = HistogramFilter(g, BSDModel(0.95), TurnModel("binary", 0.05, 30), active_threshold=1e-9)
        runs[name] = [(b.is_sparse, b.argmax) for b in hf.run(obs, turns)]
    for name in runs:
        assert all(sparse for sparse, _ in runs[name][-8:]), name
    assert [e for _, e in runs["threaded"]] == [e for _, e in runs["serial"]]
