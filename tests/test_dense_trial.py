"""Dense maps: odometry motion, the dense filters, and the trial pipeline end to end on the synthetic city."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evaluation.simulate import dense_sequences
from evaluation.trial import haversine_m, score
from mapfilter.dense import DenseHistogramFilter, DenseParticleFilter
from mapfilter.odometry import OdometryMotion
from maps.errors import DataError
from maps.location_graph import LocationGraph, csr_from_lists
from maps.synthetic import synthetic_city
from observation_models.bsd import BSDModel


def line_graph(n: int = 30, spacing: float = 2.0) -> LocationGraph:
    """A straight one-way road heading east, a state every ``spacing`` metres."""
    indptr, indices = csr_from_lists([[i + 1] if i + 1 < n else [] for i in range(n)])
    xy = np.column_stack([np.arange(n) * spacing, np.zeros(n)])
    return LocationGraph(xy=xy, heading=np.full(n, 90.0), succ_indptr=indptr, succ_indices=indices,
                         bsd=np.zeros((n, 4), dtype=np.uint8), latlon=np.column_stack([np.zeros(n), xy[:, 0] / 111_320.0]))


@pytest.fixture(scope="module")
def dense_city():
    return synthetic_city(seed=2, spacing=2.0)


def test_motion_moves_mass_by_the_travelled_distance():
    g = line_graph()
    motion = OdometryMotion(g, max_distance_m=30.0, sigma_rel=0.0, sigma_min_m=1.0)
    belief = np.zeros(g.n_states)
    belief[2] = 1.0
    out = motion.predict(belief, 10.0)
    assert out.sum() == pytest.approx(1.0)
    assert int(np.argmax(out)) == 7  # 10 m = 5 states of 2 m ahead
    assert out[6] == pytest.approx(out[8], rel=1e-6)  # symmetric about the travelled distance
    assert out[:2].sum() == 0.0  # never backwards on a one-way road
    # near the end of the road the mass piles onto the states that remain (normalised per source)
    belief = np.zeros(g.n_states)
    belief[-2] = 1.0
    assert motion.predict(belief, 10.0).sum() == pytest.approx(1.0)


def test_reachable_pairs_are_shortest_path_lengths_sorted(dense_city):
    motion = OdometryMotion(dense_city, max_distance_m=25.0)
    for s in (0, 100, 500):
        seg = slice(motion.ptr[s], motion.ptr[s + 1])
        lengths = motion.length[seg]
        assert np.all(np.diff(lengths) >= 0) and lengths[0] == 0.0 and motion.dst[seg][0] == s
        assert lengths.max() <= 25.0
    # a successor is reached at its straight-line distance
    t = dense_city.successors(100)[0]
    seg = slice(motion.ptr[100], motion.ptr[101])
    got = motion.length[seg][motion.dst[seg] == t][0]
    assert got == pytest.approx(np.linalg.norm(dense_city.xy[t] - dense_city.xy[100]), rel=1e-5)


def test_push_and_pull_kernels_agree(dense_city):
    motion = OdometryMotion(dense_city, max_distance_m=30.0)
    rng = np.random.default_rng(0)
    dense_belief = rng.random(dense_city.n_states)
    sparse_belief = np.where(rng.random(dense_city.n_states) < 0.03, dense_belief, 0.0)  # takes the push path
    for belief in (dense_belief, sparse_belief):
        a = motion.predict(belief, 12.0, turn=1, turn_mode="lr", turn_threshold=60.0, prune=0.0)
        # reference: the formula written out over the stored pairs
        ref = np.zeros_like(a)
        turn_codes = motion.pair_turns("lr", 60.0)
        sigma = motion.sigma(12.0)
        for s in np.flatnonzero(belief):
            seg = slice(motion.ptr[s], motion.ptr[s + 1])
            keep = motion.length[seg] <= 12.0 + 4 * sigma
            w = np.exp(-0.5 * ((motion.length[seg][keep] - 12.0) / sigma) ** 2)
            lik = np.where(turn_codes[seg][keep] == 1, 0.95, 0.025)
            np.add.at(ref, motion.dst[seg][keep], belief[s] * w / w.sum() * lik)
        assert np.allclose(a, ref, rtol=0.03, atol=1e-12)  # the Gaussian is tabulated every 1/64 m


def test_turn_mismatch_suppresses_the_pair():
    g = line_graph()
    motion = OdometryMotion(g, max_distance_m=30.0)
    belief = np.zeros(g.n_states)
    belief[2] = 1.0
    straight = motion.predict(belief, 10.0, turn=0, turn_mode="binary", turn_threshold=30.0).sum()
    turned = motion.predict(belief, 10.0, turn=1, turn_mode="binary", turn_threshold=30.0).sum()
    assert turned == pytest.approx(straight * 0.05 / 0.95)


def test_bad_motion_input():
    g = line_graph()
    motion = OdometryMotion(g, max_distance_m=20.0)
    with pytest.raises(DataError, match="exceeds"):
        motion.predict(np.ones(g.n_states), 25.0)
    with pytest.raises(DataError, match="finite distance"):
        motion.predict(np.ones(g.n_states), -1.0)
    no_xy = LocationGraph(xy=np.full((2, 2), np.nan), heading=np.zeros(2), succ_indptr=np.array([0, 1, 1]),
                          succ_indices=np.array([1]), bsd=np.zeros((2, 4)))
    with pytest.raises(DataError, match="metric positions"):
        OdometryMotion(no_xy)


def test_haversine():
    assert haversine_m(np.array([0.0, 0.0]), np.array([0.0, 1.0])) == pytest.approx(111_195, rel=1e-3)
    assert haversine_m(np.array([51.5, 0.0]), np.array([51.5, 0.0])) == 0.0


@pytest.mark.parametrize("method", ["bayes", "particle"])
def test_dense_filters_localise_simulated_panoramas_within_5m(dense_city, method):
    """Issue 7 item 6: the whole pipeline on the synthetic city with positions between map locations."""
    rng = np.random.default_rng(1)
    seqs = dense_sequences(dense_city, 12, 30, rng, accuracy=0.9, turn_mode="lr", turn_threshold=60.0,
                           odometry_noise=0.05)
    # observations fall between map locations
    d_truth = [np.min(haversine_m(s.truth_latlon[5], dense_city.latlon)) for s in seqs]
    assert np.median(d_truth) > 0.05
    motion = OdometryMotion(dense_city, max_distance_m=30.0)
    model = BSDModel(0.9)
    if method == "bayes":
        filt = DenseHistogramFilter(dense_city, motion, model, "lr", 60.0)
        runs = [filt.run(s.bits, s.odometry_m, s.turns) for s in seqs]
    else:
        pf = DenseParticleFilter(dense_city, motion, model, 4000, "lr", 60.0)
        runs = [pf.run(s.bits, s.odometry_m, s.turns, np.random.default_rng(0)) for s in seqs]
    result = score(runs, seqs)
    assert result["within_5m"][-1] >= 0.75
    assert result["within_5m"][0] < 0.3  # one observation cannot localise a user in a city
    assert result["distance_to_localise_m"]["p50"] is not None
    assert not any(np.isnan(r.estimate_latlon).any() for r in runs)


def test_dense_filter_rejects_bad_sequences(dense_city):
    motion = OdometryMotion(dense_city, max_distance_m=20.0)
    filt = DenseHistogramFilter(dense_city, motion, BSDModel(0.8), "binary", 30.0)
    bits = dense_city.bsd[:3]
    with pytest.raises(DataError, match="odometry"):
        filt.run(bits, np.array([10.0]))
    with pytest.raises(DataError, match="turn codes"):
        filt.run(bits, np.array([10.0, 10.0]))
    with pytest.raises(DataError, match="particles"):
        DenseParticleFilter(dense_city, motion, BSDModel(0.8), n_particles=0)


def test_trial_cli_bad_input(tmp_path, capsys):
    from evaluation.cli import main
    from streetlearn_fixture import write_area

    n = 10
    folder = write_area(tmp_path / "nocoords", np.zeros(n), [[(i + 1) % n] for i in range(n)],
                        np.zeros((n, 4)), np.zeros((n, 4)), np.array([[0, 1, 2]]))
    (tmp_path / "x.osm.pbf").write_bytes(b"")
    args = ["trial", "--dataset", str(folder), "--osm", str(tmp_path / "x.osm.pbf"), "--json", str(tmp_path / "o.json")]
    assert main(args) == 2
    assert "no coords.csv" in capsys.readouterr().err
    assert main([*args[:5], "--spacing", "0", *args[5:]]) == 2
    assert not (tmp_path / "o.json").exists()


def test_dense_experiment_end_to_end(tmp_path):
    from evaluation.cli import main

    map_path = tmp_path / "dense.npz"
    synthetic_city(seed=2, spacing=2.0).save(map_path)
    out = tmp_path / "dense"
    assert main(["experiment", "dense", "--map", str(map_path), "--out", str(out), "--routes", "6", "--length", "25",
                 "--alpha", "0.95", "--methods", "bayes", "--particles", "500"]) == 0
    payload = json.loads((out / "dense.json").read_text())
    curve = payload["curves"]["bayes"]
    assert len(curve["within_5m"]) == 25 and curve["within_5m"][-1] >= 0.5
    shares = curve["localised_by_distance"]["share"]
    assert shares == sorted(shares)  # the share localised by distance d never falls with d
    assert (out / "dense.png").stat().st_size > 1000 and (out / "routes.npz").is_file()
    sparse = tmp_path / "sparse.npz"
    synthetic_city(seed=2, spacing=10.0).save(sparse)
    assert main(["experiment", "dense", "--map", str(sparse), "--out", str(tmp_path / "x")]) == 2
