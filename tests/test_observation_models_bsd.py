"""BSD, turn, embedding, fused and tempered observation models: hand-computed values and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from mapfilter.motion import edge_moves
from maps.errors import DataError
from maps.location_graph import LocationGraph, csr_from_lists
from observation_models import (
    BSDModel,
    ConfusionBSDModel,
    EmbeddingModel,
    FusedModel,
    ObservationModel,
    RawConfusionBSDModel,
    Tempered,
    TurnModel,
)


def tiny_graph() -> LocationGraph:
    ip, ix = csr_from_lists([[1], [2, 3], [0], [0]])
    bits = np.array([[1, 0, 0, 0], [0, 1, 1, 0], [1, 1, 1, 1], [0, 0, 0, 0]])
    heading = np.array([0.0, 0.0, 90.0, -10.0])
    raw = {"dist_front_junction_m": np.array([5.0, np.nan, 28.0, np.nan]),
           "gap_run_max_right": np.array([1.0, 12.0, 25.0, 1.0]),
           "dist_back_junction_m": np.array([np.nan, 3.0, 12.0, np.nan]),
           "gap_run_max_left": np.array([1.0, 1.0, 30.0, 1.0])}
    return LocationGraph(xy=np.array([[0.0, 0], [0, 10], [10, 10], [0, 20]]), heading=heading, succ_indptr=ip,
                         succ_indices=ix, bsd=bits, raw=raw)


def test_bsd_model_appendix_a_by_hand():
    g = tiny_graph()
    ll = BSDModel(0.8).log_likelihood(np.array([1, 0, 0, 0]), g)
    h = np.array([0, 3, 3, 1])  # Hamming distances to the four map BSDs
    np.testing.assert_allclose(ll, (4 - h) * np.log(0.8) + h * np.log(0.2))
    assert ll.shape == (4,) and ll.dtype == np.float64


def test_bsd_table_matches_log_likelihood_and_batch():
    g = tiny_graph()
    m = BSDModel(0.7)
    obs = np.array([[0, 1, 1, 0], [1, 1, 1, 1], [0, 0, 0, 0]])
    many = m.log_likelihood_many(obs, g)
    for i, o in enumerate(obs):
        np.testing.assert_allclose(many[i], m.log_likelihood(o, g))
        np.testing.assert_allclose(m.table(g)[:, m.encode(o)], m.log_likelihood(o, g))
    # probabilities over the 16 outcomes sum to one at every state
    np.testing.assert_allclose(np.exp(m.table(g)).sum(axis=1), 1.0)


def test_q_one_allows_only_exact_matches():
    ll = BSDModel(1.0).log_likelihood(np.array([1, 0, 0, 0]), tiny_graph())
    assert ll[0] == pytest.approx(0.0, abs=1e-9) and np.all(ll[1:] < -20)


@pytest.mark.parametrize("q", [0.49, 0.3, 1.01, -1.0, float("nan")])
def test_q_outside_range_is_rejected(q):
    with pytest.raises(DataError, match="q"):
        BSDModel(q)


@pytest.mark.parametrize("bad", [np.array([1, 0, 0]), np.array([1, 0, 0, np.nan]), np.array([2, 0, 0, 0])])
def test_bad_bsd_observation(bad):
    with pytest.raises(DataError, match="BSD observation"):
        BSDModel(0.8).log_likelihood(bad, tiny_graph())


def test_confusion_fit_by_hand_and_likelihood():
    map_bits = np.array([[1, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0], [0, 1, 1, 1]])
    obs = np.array([[1, 0, 0, 0], [0, 0, 0, 0], [0, 1, 0, 0], [0, 1, 1, 1]])
    m = ConfusionBSDModel.fit(map_bits, obs, smoothing=0)
    np.testing.assert_allclose(m.tpr, [0.5, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(m.tnr, [1.0, 2 / 3, 1.0, 1.0])
    g = tiny_graph()
    ll = m.log_likelihood(np.array([0, 0, 0, 0]), g)
    # state 3 (map 0000): P = tnr0 tnr1 tnr2 tnr3 = 1 * 2/3 * 1 * 1
    assert ll[3] == pytest.approx(np.log(2 / 3))
    # state 0 (map 1000): (1 - tpr0) * tnr1 * tnr2 * tnr3
    assert ll[0] == pytest.approx(np.log(0.5 * 2 / 3))


def test_raw_confusion_depends_on_raw_measurement():
    g = tiny_graph()
    rng = np.random.default_rng(0)
    # training "area": the tiny graph replicated; near junctions (5 m) always seen, far ones (28 m) missed
    obs = g.bsd.copy()
    obs[2, 0] = 0
    m = RawConfusionBSDModel.fit(g, obs, prior_strength=0.0)
    p1 = m.p_one(g)
    assert p1[0, 0] == 1.0 and p1[2, 0] == 0.0  # same map bit 1, different distance bins
    sim = m.simulate(0, g, rng)
    assert sim.shape == (4,) and set(np.unique(sim)) <= {0, 1}
    np.testing.assert_allclose(np.exp(np.clip(m.table(g), -700, 0)).sum(axis=1), 1.0)


def test_raw_confusion_without_raw_equals_plain_confusion():
    g = tiny_graph()
    plain_g = LocationGraph(g.xy, g.heading, g.succ_indptr, g.succ_indices, g.bsd)
    obs = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [1, 1, 0, 1], [0, 0, 0, 1]])
    raw = RawConfusionBSDModel.fit(plain_g, obs, prior_strength=0.0, smoothing=0.0)
    plain = ConfusionBSDModel.fit(plain_g.bsd, obs, smoothing=0.0)
    np.testing.assert_allclose(raw.p_one(plain_g), plain.p_one(plain_g))


def test_turn_model_tables_and_edges():
    g = tiny_graph()
    hard = TurnModel("binary", eps=0.0, threshold=30)
    # edges: 0->1 (0°), 1->2 (90°, turn), 1->3 (-10°), 2->0 (-90°, turn), 3->0 (10°)
    np.testing.assert_array_equal(hard.move_codes(edge_moves(g)), [0, 1, 0, 1, 0])
    ll = hard.log_likelihood(1, edge_moves(g))
    assert np.all(np.isneginf(ll[[0, 2, 4]])) and np.all(ll[[1, 3]] == 0.0)
    lr = TurnModel("lr", eps=0.2, threshold=30)
    np.testing.assert_array_equal(lr.move_codes(edge_moves(g)), [0, 2, 0, 1, 0])
    np.testing.assert_allclose(np.exp(lr.log_table()).sum(axis=0), 1.0)
    assert np.exp(lr.log_table())[1, 1] == pytest.approx(0.8)
    with pytest.raises(DataError):
        TurnModel("binary", eps=1.0)
    with pytest.raises(DataError):
        hard.check(2)
    with pytest.raises(DataError):
        TurnModel("sideways")


def test_embedding_model_scale_and_argmax():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((50, 8))
    y = x + 0.05 * rng.standard_normal(x.shape)
    scale = EmbeddingModel.fit_scale(y, x)
    assert 0.05 < scale < 0.3
    m = EmbeddingModel(x, scale)
    ll = m.log_likelihood_many(y, None)
    assert ll.shape == (50, 50) and np.all(ll.argmax(axis=1) == np.arange(50))
    d = np.linalg.norm(y[3] - x, axis=1)
    np.testing.assert_allclose(m.log_likelihood(y[3], None), -d / scale - 8 * np.log(scale), atol=1e-9)
    with pytest.raises(DataError, match="NaN"):
        m.log_likelihood(np.full(8, np.nan), None)
    with pytest.raises(DataError):
        m.log_likelihood(np.zeros(3), None)
    assert m.simulate(2, None, rng).shape == (8,)


def test_relative_embedding_distances_do_not_depend_on_the_areas_spread():
    """Relative to the query's nearest tile, the kernel reads the same on an area whose embeddings are spread
    c times wider; the absolute kernel does not. One query's ranking of the states is the absolute kernel's."""
    rng = np.random.default_rng(1)
    x = rng.standard_normal((40, 6))
    y = x[:10] + 0.2 * rng.standard_normal((10, 6))
    rel, wide = EmbeddingModel(x, 0.8, relative=True), EmbeddingModel(3.0 * x, 0.8, relative=True)
    a, a_wide = EmbeddingModel(x, 0.8), EmbeddingModel(3.0 * x, 0.8)
    ll, ll_wide = rel.log_likelihood_many(y, None), wide.log_likelihood_many(3.0 * y, None)
    np.testing.assert_allclose(ll, ll_wide, atol=1e-9)
    assert not np.allclose(a.log_likelihood_many(y, None), a_wide.log_likelihood_many(3.0 * y, None))
    d = np.linalg.norm(y[4] - x, axis=1)
    np.testing.assert_allclose(ll[4], -d / d.min() / 0.8 - 6 * np.log(0.8), atol=1e-9)
    assert np.array_equal(np.argsort(ll, axis=1), np.argsort(a.log_likelihood_many(y, None), axis=1))
    # the relative moment scale: own distance over nearest distance, >= 1, the same on the wide area
    s = EmbeddingModel.fit_scale(y, x[:10], relative=True)
    assert s >= 1.0 and s == pytest.approx(EmbeddingModel.fit_scale(3 * y, 3 * x[:10], relative=True))
    assert rel.with_parameters(scale=2.0).relative and "relative" in repr(rel)
    # simulated at scale x the map's spacing: c times wider on the wide area
    assert wide.map_spacing() == pytest.approx(3.0 * rel.map_spacing())
    off = np.linalg.norm(wide.simulate(2, None, np.random.default_rng(5)) - wide.x[2])
    assert off == pytest.approx(3.0 * np.linalg.norm(rel.simulate(2, None, np.random.default_rng(5)) - x[2]))
    with pytest.raises(DataError, match="relative"):
        EmbeddingModel(x, 0.8, relative="yes")


def test_fused_is_sum_and_tempered_scales():
    g = tiny_graph()
    a, b = BSDModel(0.8), BSDModel(0.6)
    o1, o2 = np.array([1, 0, 0, 0]), np.array([0, 1, 1, 0])
    f = FusedModel([a, b])
    np.testing.assert_allclose(f.log_likelihood((o1, o2), g), a.log_likelihood(o1, g) + b.log_likelihood(o2, g))
    many = f.log_likelihood_many([np.stack([o1, o2]), np.stack([o2, o1])], g)
    np.testing.assert_allclose(many[1], a.log_likelihood(o2, g) + b.log_likelihood(o1, g))
    with pytest.raises(DataError):
        f.log_likelihood((o1,), g)
    t = Tempered(a, 0.5)
    np.testing.assert_allclose(t.log_likelihood(o1, g), 0.5 * a.log_likelihood(o1, g))
    np.testing.assert_allclose(t.table(g), 0.5 * a.table(g))
    with pytest.raises(DataError):
        Tempered(a, 0.0)
    assert len(f.simulate(0, g, np.random.default_rng(0))) == 2


def test_simulate_is_seeded_and_matches_q():
    g = tiny_graph()
    m = BSDModel(0.75)
    s1 = [m.simulate(1, g, np.random.default_rng(5)) for _ in range(3)]
    s2 = [m.simulate(1, g, np.random.default_rng(5)) for _ in range(3)]
    np.testing.assert_array_equal(s1, s2)
    rng = np.random.default_rng(1)
    draws = np.array([m.simulate(1, g, rng) for _ in range(4000)])
    assert abs((draws == g.bsd[1]).mean() - 0.75) < 0.02


def test_protocol_is_abstract():
    with pytest.raises(TypeError):
        ObservationModel()  # type: ignore[abstract]
