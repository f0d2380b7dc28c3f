"""The histogram filter's active set: the cost follows the belief, the error is measured, re-localisation works.

Each check compares the active-set filter with the exact one (``active_threshold=0``)
on the project's synthetic city: same estimates at the default threshold, a
bounded L1 distance at a coarse one, the same result from ``step()`` and
``run_batch``, for tabulated and untabulated models, uniform, no-U-turn and
odometry motion, with and without a jump probability.
"""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.simulate import dense_walks, random_routes
from mapfilter import HistogramFilter, NoUTurn, OdometryMotion, UniformSuccessors
from mapfilter.belief import Belief
from mapfilter.histogram import ACTIVE_THRESHOLD
from maps.synthetic import synthetic_city
from maps.turns import route_turns
from observation_models import BSDModel, TurnModel
from observation_models.base import ObservationModel
from observation_models.odometry import OdometryModel


@pytest.fixture(scope="module")
def city():
    return synthetic_city(seed=3)


@pytest.fixture(scope="module")
def dense_city():
    from maps.synthetic import CityParams

    return synthetic_city(seed=1, params=CityParams(blocks_x=3, blocks_y=3), spacing=2.0)


class LogBSD(ObservationModel):
    """BSD at accuracy q without a table: the filters get an (N,) log-likelihood vector (the general path)."""

    consumes = "bsd bits (4,)"

    def __init__(self, q: float = 0.8) -> None:
        self.q = q

    def log_likelihood(self, observation, graph):
        h = np.abs(graph.bsd.astype(int) - np.asarray(observation, dtype=int)[None, :]).sum(axis=1)
        return (4 - h) * np.log(self.q) + h * np.log(1 - self.q)

    def simulate(self, state, graph, rng):
        return BSDModel(self.q).simulate(state, graph, rng)


def _users(graph, n_routes, length, seed, q=0.8):
    rng = np.random.default_rng(seed)
    routes = random_routes(graph, n_routes, length, rng)
    obs = BSDModel(q).simulate_many(routes, graph, rng)
    turns = np.stack([route_turns(graph.heading, r, "binary", 30.0) for r in routes]).astype(np.int64)
    return routes, obs, turns


def _posteriors(filt, obs, turns):
    filt.reset()
    return list(filt.run(obs, turns))


@pytest.mark.parametrize("motion", [UniformSuccessors(), NoUTurn()], ids=["uniform", "no-uturn"])
def test_default_threshold_matches_the_exact_filter(city, motion):
    routes, obs, turns = _users(city, 6, 30, seed=1)
    tm = TurnModel("binary", 0.0, 30.0)
    exact = HistogramFilter(city, BSDModel(0.8), tm, motion, active_threshold=0.0)
    active = HistogramFilter(city, BSDModel(0.8), tm, motion)
    assert active.active_threshold == ACTIVE_THRESHOLD > 0
    sparse_steps = 0
    for r in range(len(routes)):
        for be, ba in zip(_posteriors(exact, obs[r], turns[r]), _posteriors(active, obs[r], turns[r])):
            assert be.argmax == ba.argmax
            assert np.abs(be.probabilities - ba.probabilities).sum() < 1e-12  # rounding: the dropped mass is < 1e-30
            sparse_steps += ba.is_sparse
    assert sparse_steps > len(routes) * 10  # the belief concentrates: most later steps run on the active set
    np.testing.assert_array_equal(exact.run_batch(obs, turns).estimates, active.run_batch(obs, turns).estimates)


def test_coarse_threshold_error_is_measured_and_bounded(city):
    routes, obs, turns = _users(city, 4, 30, seed=2)
    tm = TurnModel("binary", 0.05, 30.0)  # soft turns: tails never vanish, the threshold must drop them
    exact = HistogramFilter(city, BSDModel(0.8), tm, active_threshold=0.0)
    coarse = HistogramFilter(city, BSDModel(0.8), tm, active_threshold=1e-4)
    worst = 0.0
    for r in range(len(routes)):
        exact_run, coarse_run = _posteriors(exact, obs[r], turns[r]), _posteriors(coarse, obs[r], turns[r])
        assert coarse_run[-1].is_sparse and coarse_run[-1].support[0].size < 0.2 * city.n_states
        assert coarse_run[-1].outside_mass > 0  # the dropped mass is reported
        for be, bc in zip(exact_run, coarse_run):
            assert bc.probabilities.sum() == pytest.approx(1.0)
            worst = max(worst, np.abs(be.probabilities - bc.probabilities).sum())
    assert 0 < worst < 0.05


@pytest.mark.parametrize("model", [BSDModel(0.8), LogBSD(0.8)], ids=["tabulated", "log-likelihood"])
@pytest.mark.parametrize("motion", [UniformSuccessors(), NoUTurn(jump_probability=0.01)], ids=["uniform", "jump"])
def test_batch_equals_step_loop_on_the_active_set(city, model, motion):
    routes, obs, turns = _users(city, 5, 25, seed=4)
    tm = TurnModel("binary", 0.02, 30.0)
    hf = HistogramFilter(city, model, tm, motion, active_threshold=1e-8)
    batch = hf.run_batch(obs, turns)
    for r in range(len(routes)):
        loop = _posteriors(hf, obs[r], turns[r])
        np.testing.assert_array_equal(batch.estimates[r], [b.argmax for b in loop])
        np.testing.assert_allclose(batch.max_probability[r], [b.max_probability for b in loop], rtol=1e-12)
    exact = HistogramFilter(city, model, tm, motion, active_threshold=0.0).run_batch(obs, turns)
    assert (exact.estimates == batch.estimates).mean() > 0.97


def test_untabulated_model_matches_the_tabulated_one(city):
    _, obs, turns = _users(city, 4, 25, seed=5)
    tm = TurnModel("binary", 0.0, 30.0)
    a = HistogramFilter(city, BSDModel(0.8), tm).run_batch(obs, turns)
    b = HistogramFilter(city, LogBSD(0.8), tm).run_batch(obs, turns)
    np.testing.assert_array_equal(a.estimates, b.estimates)
    np.testing.assert_allclose(a.max_probability, b.max_probability, rtol=1e-9)


def test_odometry_on_the_active_set(dense_city):
    rng = np.random.default_rng(0)
    model = BSDModel(0.8)
    motion = OdometryMotion(max_distance_m=30.0)
    trans = [OdometryModel(0.15, 2.0), TurnModel("lr", 0.05, 60.0)]
    exact = HistogramFilter(dense_city, model, trans, motion, active_threshold=0.0)
    active = HistogramFilter(dense_city, model, trans, motion)
    for walk in dense_walks(dense_city, 3, 25, rng):
        obs = model.simulate_many(walk["states"], dense_city, rng)
        codes = route_turns(dense_city.heading, walk["states"], "lr", 60.0)
        between = list(zip(walk["steps_m"], [int(c) for c in codes]))
        ex, ac = _posteriors(exact, obs, between), _posteriors(active, obs, between)
        for be, ba in zip(ex, ac):
            assert be.argmax == ba.argmax
            assert np.abs(be.probabilities - ba.probabilities).sum() < 1e-12
        assert ac[-1].support[0].size < dense_city.n_states
        batch = active.run_batch(obs[None], [np.asarray(walk["steps_m"])[None], codes[None]])
        np.testing.assert_array_equal(batch.estimates[0], [b.argmax for b in ac])


@pytest.fixture(scope="module")
def town():
    from maps.synthetic import params_for_states

    return synthetic_city(seed=5, params=params_for_states(2e4))


def _kidnapped(graph, rng, length=30, after=50):
    """Observations along one route, then along another one elsewhere (a move no motion model explains)."""
    a, b = random_routes(graph, 1, length, rng)[0], random_routes(graph, 1, after, rng)[0]
    route = np.concatenate([a, b])
    obs = BSDModel(0.9).simulate_many(route, graph, rng)
    turns = np.concatenate([route_turns(graph.heading, a, "binary", 30.0), [0],
                            route_turns(graph.heading, b, "binary", 30.0)]).astype(np.int64)
    return route, obs, turns


def test_relocalises_after_a_kidnap_with_the_jump(town):
    rng = np.random.default_rng(7)
    tm = TurnModel("binary", 0.05, 30.0)
    motion = UniformSuccessors(jump_probability=1e-3)
    exact = HistogramFilter(town, BSDModel(0.9), tm, motion, active_threshold=0.0)
    active = HistogramFilter(town, BSDModel(0.9), tm, motion)
    agree, cycles = [], 0
    for _ in range(3):
        route, obs, turns = _kidnapped(town, rng)
        ex, ac = _posteriors(exact, obs, turns), _posteriors(active, obs, turns)
        assert ex[29].argmax == ac[29].argmax == route[29]
        assert ex[-1].argmax == ac[-1].argmax == route[-1]  # both re-localised through the jump
        agree += [e.argmax == a.argmax for e, a in zip(ex, ac)]
        # localised on the active set, back to the full map when the evidence turned against it, active again
        went_sparse = any(b.is_sparse and b.support[0].size < 0.01 * town.n_states for b in ac[:30])
        cycles += went_sparse and active.n_fallbacks >= 1 and ac[-1].is_sparse
        if ac[-1].is_sparse:
            assert np.abs(ex[-1].probabilities - ac[-1].probabilities).sum() < 0.05
    assert cycles >= 1 and np.mean(agree) > 0.9


def test_collapse_of_the_active_set_falls_back_to_the_full_map(city):
    # a prior on a few states; the evidence then excludes all of them: never NaN, the full map takes over
    rng = np.random.default_rng(3)
    route = random_routes(city, 1, 12, rng)[0]
    prior = np.zeros(city.n_states)
    far = np.argsort(np.linalg.norm(city.xy - city.xy[route[0]], axis=1))[-5:]
    prior[far] = 1.0
    tm = TurnModel("binary", 0.0, 30.0)
    obs = BSDModel(0.9).simulate_many(route, city, rng)
    turns = route_turns(city.heading, route, "binary", 30.0)
    beliefs = list(HistogramFilter(city, BSDModel(0.9), tm, prior=prior).run(obs, turns))
    exact = list(HistogramFilter(city, BSDModel(0.9), tm, prior=prior, active_threshold=0.0).run(obs, turns))
    assert beliefs[0].is_sparse and set(beliefs[0].support[0]) <= set(far)  # a small prior starts on the active set
    assert [b.reinitialised for b in beliefs] == [b.reinitialised for b in exact] and beliefs[0].reinitialised is False
    assert any(b.reinitialised for b in beliefs)
    assert all(np.isfinite(b.probabilities).all() and b.probabilities.sum() == pytest.approx(1.0) for b in beliefs)
    assert [b.argmax for b in beliefs] == [b.argmax for b in exact]


def test_sparse_belief_summaries_equal_the_dense_ones(city):
    rng = np.random.default_rng(0)
    p = np.zeros(city.n_states)
    idx = np.sort(rng.choice(city.n_states, 40, replace=False))
    p[idx] = rng.random(40)
    p[idx[:3]] = p[idx[:3]].max()  # ties: lowest index first
    p /= p.sum()
    dense = Belief(p, step=0, graph=city)
    sparse = Belief(step=0, graph=city, support=(idx, p[idx]))
    assert sparse.argmax == dense.argmax and sparse.max_probability == dense.max_probability
    for k in (1, 5, 40, 60):
        np.testing.assert_array_equal(sparse.top_k(k)[0], dense.top_k(k)[0])
    assert sparse.entropy == pytest.approx(dense.entropy)
    # a filter's own buffer, unnormalised (read through its scale): the same summaries, the support never built
    scaled = Belief(p * 8.0, step=0, graph=city, scale=0.125)
    assert scaled.entropy == pytest.approx(dense.entropy, rel=1e-12) and not scaled.is_sparse
    np.testing.assert_allclose(sparse.mode_xy(25.0), dense.mode_xy(25.0))
    assert sparse.mode(25.0)[1] == pytest.approx(dense.mode(25.0)[1])
    np.testing.assert_array_equal(sparse.probabilities, p)


def test_no_uturn_chain_equals_the_reference_loop(city):
    """The vectorised chain is the one the original Python loop built, array for array."""
    g = city
    n, e_count = g.n_states, g.n_edges
    ip, ix = g.succ_indptr.astype(np.int64), g.succ_indices.astype(np.int64)
    src = g.edge_sources().astype(np.int64)
    rows = [np.arange(ip[s], ip[s + 1]) for s in range(n)]
    for e in range(e_count):
        out = np.arange(ip[ix[e]], ip[ix[e] + 1])
        rows.append(out[ix[out] != src[e]])
    counts = np.array([r.size for r in rows], dtype=np.int64)
    edge = np.concatenate(rows).astype(np.int64)
    chain = NoUTurn().build_chain(g)
    np.testing.assert_array_equal(chain.indptr, np.concatenate([[0], np.cumsum(counts)]))
    np.testing.assert_array_equal(chain.indices, n + edge)
    np.testing.assert_array_equal(chain.loc, np.concatenate([np.arange(n), ix]))
    owner = np.repeat(np.arange(n + e_count), counts)
    tot = np.bincount(owner, minlength=n + e_count).astype(float)
    np.testing.assert_array_equal(chain.weight, 1.0 / tot[owner])
    assert NoUTurn().size_estimate(g)[0] == chain.n_states and NoUTurn().size_estimate(g)[1] >= chain.n_transitions


def test_no_uturn_chain_drops_the_way_back():
    from maps.location_graph import LocationGraph, csr_from_lists

    ip, ix = csr_from_lists([[1], [0, 2], [1]])  # 0 ⇄ 1 ⇄ 2
    g = LocationGraph(np.zeros((3, 2)), np.zeros(3), ip, ix, np.zeros((3, 4)))
    chain = NoUTurn().build_chain(g)
    # arrival via 0→1 may go on to 2 only; via 1→0 and 1→2 nowhere (dead ends); via 2→1 on to 0 only
    arrivals = {int(e): chain.indices[chain.indptr[3 + e]:chain.indptr[4 + e]].tolist() for e in range(g.n_edges)}
    assert arrivals == {0: [3 + 2], 1: [], 2: [], 3: [3 + 1]}


class BuiltOrder(NoUTurn):
    """No-U-turn motion whose chain keeps the numbering :meth:`build_chain` gives it (start states, then edges)."""

    def chain(self, graph):
        return self.build_chain(graph)


def test_chain_by_location_renumbers_the_same_chain(city):
    built = NoUTurn().build_chain(city)
    chain = NoUTurn().chain(city)
    assert not np.all(np.diff(built.loc) >= 0)  # the built numbering scatters the locations
    assert np.all(np.diff(chain.loc) >= 0)
    # the states of one location keep their order: the new id of built state k
    order = np.argsort(built.loc, kind="stable")
    new_id = np.empty_like(order)
    new_id[order] = np.arange(order.size)
    np.testing.assert_array_equal(chain.loc[new_id], built.loc)
    np.testing.assert_array_equal(chain.start[new_id], built.start)
    for k in range(built.n_states):  # every row, with its weights and moves, in its own order
        a, b = slice(built.indptr[k], built.indptr[k + 1]), slice(chain.indptr[new_id[k]], chain.indptr[new_id[k] + 1])
        np.testing.assert_array_equal(chain.indices[b], new_id[built.indices[a]])
        np.testing.assert_array_equal(chain.weight[b], built.weight[a])
        np.testing.assert_array_equal(chain.moves.dst[b], built.moves.dst[a])
    assert chain.by_location() is chain  # already in order


@pytest.mark.parametrize("threaded", [False, True])
def test_the_posterior_does_not_depend_on_the_state_numbering(city, threaded, monkeypatch):
    """The filter on the chain numbered by location (its default) and as built: the same posterior at every step,
    the same estimates; with every step threaded (the chunked marginal), the serial numbers exactly."""
    from mapfilter import histogram

    routes = random_routes(city, 3, 12, np.random.default_rng(5))
    obs = np.stack([city.bsd[r] for r in routes])
    serial = HistogramFilter(city, BSDModel(0.8), motion=NoUTurn(), active_threshold=0.0)
    expected = []
    for r in range(obs.shape[0]):  # on this small map every step runs serially
        serial.reset()
        expected.append([serial.step(obs[r, t]).probabilities.copy() for t in range(obs.shape[1])])
    if threaded:
        monkeypatch.setattr(histogram, "THREADED_STATES", 0)
    by_loc = HistogramFilter(city, BSDModel(0.8), motion=NoUTurn(), active_threshold=0.0)
    built = HistogramFilter(city, BSDModel(0.8), motion=BuiltOrder(), active_threshold=0.0)
    for r in range(obs.shape[0]):
        by_loc.reset(), built.reset()
        for t in range(obs.shape[1]):
            a, b = by_loc.step(obs[r, t]), built.step(obs[r, t])
            np.testing.assert_allclose(a.probabilities, b.probabilities, rtol=0, atol=1e-12)
            assert a.argmax == b.argmax
            # serially the same numbers; threaded, the chunked marginal and pull (its normaliser summed in chunks)
            np.testing.assert_allclose(a.probabilities, expected[r][t], rtol=1e-12 if threaded else 0, atol=0)


def test_filters_refuse_a_chain_larger_than_the_memory(city, monkeypatch):
    from maps import memory
    from maps.errors import DataError

    monkeypatch.setattr(memory, "available_bytes", lambda: (4096, "a test's 4 KiB"))
    with pytest.raises(DataError, match=r"^HistogramFilter with NoUTurn\(\) on 1,792 states and 1,992 transitions: "
                                        r"needs about 0\.00 GiB, only 0\.00 GiB available \(a test's 4 KiB\)"):
        HistogramFilter(city, BSDModel(0.8), motion=NoUTurn())


@pytest.mark.parametrize("motion", ["uniform", "no-uturn", "odometry"])
def test_memory_estimate_covers_what_the_filter_allocates(city, dense_city, motion):
    """The estimate the filters check before allocating is at least what they then allocate (tracemalloc)."""
    import tracemalloc

    from mapfilter._setup import SETUP_FIXED_BYTES, ObservationSetup, check_setup_memory
    from mapfilter.histogram import BYTES_PER_STATE
    from mapfilter.motion import motion_by_name

    graph = dense_city if motion == "odometry" else city
    make = (lambda: OdometryMotion(max_distance_m=30.0)) if motion == "odometry" else (lambda: motion_by_name(motion))
    trans = [OdometryModel(0.15, 2.0), TurnModel("binary", 0.0, 30.0)] if motion == "odometry" else \
        TurnModel("binary", 0.0, 30.0)
    between = (8.0, 0) if motion == "odometry" else 0
    warm = HistogramFilter(graph, BSDModel(0.8), trans, make())  # numba's loading of the kernels allocates too
    warm.step(graph.bsd[0]), warm.step(graph.bsd[1], between)
    del warm  # and its along-road tables, which the filter measured would otherwise share (SHARED_SETUPS)
    estimate = check_setup_memory(graph, make(), BYTES_PER_STATE, "test", ObservationSetup(graph, BSDModel(0.8)))
    tracemalloc.start()
    try:
        hf = HistogramFilter(graph, BSDModel(0.8), trans, make())
        hf.step(graph.bsd[0]), hf.step(graph.bsd[1], between)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= estimate < 2.5 * peak + SETUP_FIXED_BYTES
