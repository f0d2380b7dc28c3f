"""Dense maps: odometry motion, the dense filters, and the trial pipeline end to end on the synthetic city."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _trial_sequences import virtual_sequences

from evaluation.dense.run import localise_sequence
from evaluation.dense.scores import score
from evaluation.simulate import dense_walks
from mapfilter import HistogramFilter, NumpyHistogramFilter, ParticleFilter
from mapfilter.odometry import OdometryMotion
from maps.errors import DataError
from maps.geodesy import METRES_PER_DEGREE, haversine_m
from maps.location_graph import LocationGraph, csr_from_lists
from maps.synthetic import synthetic_city
from observation_models.bsd import BSDModel
from observation_models.odometry import OdometryModel
from observation_models.turns import TurnModel


def line_graph(n: int = 30, spacing: float = 2.0) -> LocationGraph:
    """A straight one-way road heading east, a state every ``spacing`` metres."""
    indptr, indices = csr_from_lists([[i + 1] if i + 1 < n else [] for i in range(n)])
    xy = np.column_stack([np.arange(n) * spacing, np.zeros(n)])
    return LocationGraph(xy=xy, heading=np.full(n, 90.0), succ_indptr=indptr, succ_indices=indices,
                         bsd=np.zeros((n, 4), dtype=np.uint8), latlon=np.column_stack([np.zeros(n), xy[:, 0] / METRES_PER_DEGREE]))


@pytest.fixture(scope="module")
def dense_city():
    return synthetic_city(seed=2, spacing=2.0)


def _flat(graph: LocationGraph) -> HistogramFilter:
    """A filter with uninformative observations, moved by odometry alone."""
    from _filter_graphs import Flat

    return HistogramFilter(graph, Flat(), OdometryModel(sigma_rel=0.0, sigma_min_m=1.0),
                           OdometryMotion(max_distance_m=30.0))


def test_odometry_moves_mass_by_the_travelled_distance():
    g = line_graph()
    prior = np.zeros(g.n_states)
    prior[2] = 1.0
    hf = _flat(g)
    hf.reset(prior)
    hf.step(0)
    out = hf.step(0, 10.0).probabilities
    assert out.sum() == pytest.approx(1.0)
    assert int(np.argmax(out)) == 7  # 10 m = 5 states of 2 m ahead
    assert out[6] == pytest.approx(out[8], rel=1e-6)  # symmetric about the travelled distance
    assert out[:2].sum() == 0.0  # never backwards on a one-way road
    # near the end of the road the mass piles onto the states that remain (normalised per source)
    prior = np.zeros(g.n_states)
    prior[-2] = 1.0
    hf.reset(prior)
    hf.step(0)
    assert hf.step(0, 10.0).argmax == g.n_states - 1


def test_reachable_moves_are_shortest_path_lengths_sorted(dense_city):
    chain = OdometryMotion(max_distance_m=25.0).chain(dense_city)
    for s in (0, 100, 500):
        seg = slice(chain.indptr[s], chain.indptr[s + 1])
        lengths = chain.moves.length_m[seg]
        assert np.all(np.diff(lengths) >= 0) and lengths[0] == 0.0 and chain.indices[seg][0] == s
        assert lengths.max() <= 25.0 and np.all(chain.moves.src[seg] == s)
    # a successor is reached at its straight-line distance
    t = dense_city.successors(100)[0]
    seg = slice(chain.indptr[100], chain.indptr[101])
    got = chain.moves.length_m[seg][chain.indices[seg] == t][0]
    assert got == pytest.approx(np.linalg.norm(dense_city.xy[t] - dense_city.xy[100]), rel=1e-5)


def test_numba_step_equals_the_numpy_formula_on_a_dense_map(dense_city):
    rng = np.random.default_rng(0)
    model = BSDModel(0.8)
    models = ([model, OdometryModel(0.15, 2.0), TurnModel("lr", 0.05, 60.0)], OdometryMotion(max_distance_m=30.0))
    hf = HistogramFilter(dense_city, models[0][0], models[0][1:], models[1], active_threshold=0.0)  # exact
    ref = NumpyHistogramFilter(dense_city, models[0][0], models[0][1:], models[1])
    walk = dense_walks(dense_city, 1, 6, rng)[0]
    obs = model.simulate_many(walk["states"], dense_city, rng)
    between = list(zip(walk["steps_m"], [int(t) for t in rng.integers(0, 3, 5)]))
    loop = [b.probabilities for b in hf.run(obs, between)]
    want = ref.run_route(obs, between)
    for m in range(6):
        np.testing.assert_allclose(loop[m], want[m], rtol=1e-9, atol=1e-14)


def test_turn_mismatch_suppresses_the_move():
    from _filter_graphs import Flat

    g = line_graph()
    prior = np.zeros(g.n_states)
    prior[2] = 1.0
    hf = HistogramFilter(g, Flat(), [OdometryModel(0.15, 2.0), TurnModel("binary", 0.05, 30.0)],
                         OdometryMotion(max_distance_m=30.0), prior=prior)
    hf.step(0)
    straight = hf.step(0, (10.0, 0)).log_evidence
    hf.reset()
    hf.step(0)
    turned = hf.step(0, (10.0, 1)).log_evidence
    assert np.exp(turned - straight) == pytest.approx(0.05 / 0.95)  # the road never turns: evidence against


def test_bad_motion_input():
    g = line_graph()
    hf = HistogramFilter(g, BSDModel(0.8), OdometryModel(), OdometryMotion(max_distance_m=20.0))
    hf.step(g.bsd[0])
    with pytest.raises(DataError, match="exceeds"):
        hf.step(g.bsd[0], 25.0)
    with pytest.raises(DataError, match="finite distance"):
        hf.step(g.bsd[0], -1.0)
    no_xy = LocationGraph(xy=np.full((2, 2), np.nan), heading=np.zeros(2), succ_indptr=np.array([0, 1, 1]),
                          succ_indices=np.array([1]), bsd=np.zeros((2, 4)))
    with pytest.raises(DataError, match="metric positions"):
        OdometryMotion().chain(no_xy)


def test_reachability_keeps_every_push_on_a_branchy_graph():
    """A dense grid makes the depth-first search push far more states than a small stack holds."""
    n = 40
    idx = np.arange(n * n).reshape(n, n)
    succ = [[int(idx[i + di, j + dj]) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
             if 0 <= i + di < n and 0 <= j + dj < n] for i in range(n) for j in range(n)]
    ip, ix = csr_from_lists(succ)
    xy = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), axis=-1).reshape(-1, 2).astype(float)
    g = LocationGraph(xy=xy, heading=np.zeros(n * n), succ_indptr=ip, succ_indices=ix, bsd=np.zeros((n * n, 4)))
    chain = OdometryMotion(max_distance_m=10.0).chain(g)
    centre = int(idx[20, 20])
    seg = slice(chain.indptr[centre], chain.indptr[centre + 1])
    want = {int(idx[i, j]) for i in range(n) for j in range(n) if abs(i - 20) + abs(j - 20) <= 10}
    assert set(chain.indices[seg].tolist()) == want  # every state within 10 m (Manhattan distance) is reached
    np.testing.assert_allclose(np.sort(chain.moves.length_m[seg]),
                               np.sort([abs(s // n - 20) + abs(s % n - 20) for s in want]))


def test_haversine():
    assert haversine_m(np.array([0.0, 0.0]), np.array([0.0, 1.0])) == pytest.approx(111_195, rel=1e-3)
    assert haversine_m(np.array([51.5, 0.0]), np.array([51.5, 0.0])) == 0.0


@pytest.mark.parametrize("method", ["bayes", "particle"])
def test_dense_filters_localise_simulated_panoramas_within_5m(dense_city, method):
    """The whole pipeline on the synthetic city with positions between map locations."""
    rng = np.random.default_rng(1)
    seqs = virtual_sequences(dense_city, 12, 30, rng)
    # observations fall between map locations
    d_truth = [np.min(haversine_m(s.truth_latlon[5], dense_city.latlon)) for s in seqs]
    assert np.median(d_truth) > 0.05
    motion = OdometryMotion(max_distance_m=30.0, jump_probability=1e-3)
    trans = [OdometryModel(0.15, 2.0), TurnModel("lr", 0.05, 60.0)]
    if method == "bayes":
        filt = HistogramFilter(dense_city, BSDModel(0.9), trans, motion)
    else:
        filt = ParticleFilter(dense_city, BSDModel(0.9), 4000, trans, motion, seed=0)
    runs = [localise_sequence(filt, s) for s in seqs]
    result = score(runs, seqs)
    assert result["within_5m"][-1] >= 0.75
    assert result["within_5m"][0] < 0.3  # one observation cannot localise a user in a city
    assert result["distance_to_localise_m"]["p50"] is not None
    assert not any(np.isnan(r.estimate_latlon).any() for r in runs)


def test_dense_filter_rejects_bad_measurements(dense_city):
    hf = HistogramFilter(dense_city, BSDModel(0.8), [OdometryModel(), TurnModel("binary", 0.05, 30.0)],
                         OdometryMotion(max_distance_m=20.0))
    hf.step(dense_city.bsd[0])
    with pytest.raises(DataError, match="one per model"):
        hf.step(dense_city.bsd[1], 10.0)  # two transition models: two measurements
    with pytest.raises(DataError, match="turn"):
        hf.step(dense_city.bsd[1], (10.0, 7))
    with pytest.raises(DataError, match="n_particles"):
        ParticleFilter(dense_city, BSDModel(0.8), n_particles=0)


def test_trial_cli_bad_input(tmp_path, capsys):
    from streetlearn_fixture import write_area

    from evaluation.cli import main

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


@pytest.mark.slow
def test_recorded_sequences_score_as_the_dataset(streetlearn_dir, osm_dir, tmp_path):
    """Issue 12: the StreetLearn routes converted to sequence files give identical scores through trial --sequence."""
    from evaluation.cli import main
    from evaluation.dense.sequence_files import streetlearn_to_sequences
    from maps.streetlearn import StreetLearnArea

    area = StreetLearnArea(streetlearn_dir / "wallstreet5k")
    files = streetlearn_to_sequences(area, "bsd:resnet18", tmp_path / "seq", routes=range(4))
    ll = area.latlon[area.test_routes[:4]].reshape(-1, 2)
    bbox = f"{ll[:, 1].min() - 0.002},{ll[:, 0].min() - 0.002},{ll[:, 1].max() + 0.002},{ll[:, 0].max() + 0.002}"
    osm = str(osm_dir / "manhattan_lower_financial_district.osm.pbf")
    common = ["--osm", osm, f"--bbox={bbox}", "--q", "0.75", "--cache-dir", str(tmp_path / "cache"), "--quiet"]
    assert main(["trial", "--dataset", str(area.folder), "--routes", "4", "--odometry-noise", "0", *common,
                 "--json", str(tmp_path / "a.json")]) == 0
    seq_args = [a for f in files for a in ("--sequence", str(f))]
    assert main(["trial", *seq_args, *common, "--json", str(tmp_path / "b.json"), "--html", str(tmp_path / "v.html"),
                 "--geojson", str(tmp_path / "t.geojson")]) == 0
    a, b = (json.loads((tmp_path / n).read_text()) for n in ("a.json", "b.json"))
    assert a["n_routes"] == b["n_routes"] == 4
    for key in ("within_5m", "within_25m", "median_error_m", "distance_to_localise_m"):
        assert a[key] == b[key], key
    assert (tmp_path / "v.html").stat().st_size > 10_000
    feats = json.loads((tmp_path / "t.geojson").read_text())["features"]
    assert {f["properties"]["kind"] for f in feats} >= {"truth", "estimate", "posterior"}
