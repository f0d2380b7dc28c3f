"""The bit-agreement study: its scores, its raw-conditioned confusion, and the choice on a hand-made city."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _osm_city import write_city
from conftest import shared_path
from streetlearn_fixture import write_area

from evaluation.studies import bit_scores as bs
from evaluation.studies.bit_agreement import OLD, MapCandidate, candidate_grid, choose, load_area, main, run_study
from evaluation.studies.junction_gaps import main as gaps_main
from maps.bsd import compute_bsd
from maps.errors import DataError
from maps.location_graph import LocationGraph, csr_from_lists
from maps.osm import read_osm
from maps.sampling import sample_locations
from observation_models.bsd import RawConfusionBSDModel


# ------------------------------------------------------------------------- scores
def test_agreement_and_confusion() -> None:
    m = np.array([[1, 0, 1, 0], [0, 1, 0, 1], [1, 1, 0, 0]])
    o = np.array([[1, 0, 0, 0], [0, 1, 0, 1], [0, 1, 0, 0]])
    assert bs.agreement(m, o).tolist() == pytest.approx([2 / 3, 1, 2 / 3, 1])
    table = bs.fit_confusion(m, o, smoothing=0.0)
    assert table[1].tolist() == pytest.approx([0.5, 1.0, 0.0, 1.0])  # TPR
    assert table[0].tolist() == pytest.approx([0.0, 0.0, 0.0, 0.0])  # 1 - TNR
    with pytest.raises(DataError):
        bs.agreement(m, o[:, :3])


def test_cv_log_likelihood_prefers_the_informative_map() -> None:
    rng = np.random.default_rng(0)
    truth = rng.integers(0, 2, (2000, 4))
    obs = np.where(rng.random(truth.shape) < 0.9, truth, 1 - truth)
    folds = rng.integers(0, 5, 2000)
    matched = np.ones(2000, bool)
    good = bs.cv_log_likelihood(truth, obs, matched, folds).mean()
    noise = bs.cv_log_likelihood(rng.integers(0, 2, truth.shape), obs, matched, folds).mean()
    marginal = bs.marginal_cv_log_likelihood(obs, folds).mean()
    assert good > marginal + 0.3 and abs(noise - marginal) < 0.01
    # 90 % right bits: the held-out likelihood is close to the Bernoulli entropy of 0.9
    assert good == pytest.approx(0.9 * np.log(0.9) + 0.1 * np.log(0.1), abs=0.02)
    # unmatched panoramas are scored at the marginal, whatever their (ignored) map bits
    none = bs.cv_log_likelihood(truth, obs, np.zeros(2000, bool), folds)
    assert np.allclose(none, bs.marginal_cv_log_likelihood(obs, folds))


def test_spatial_folds_hold_out_whole_blocks() -> None:
    xy = np.array([[0, 0], [10, 10], [250, 0], [260, 5], [0, 450], [900, 900]], dtype=float)
    f = bs.spatial_folds(xy, n_folds=3, block_m=200.0)
    assert f[0] == f[1] and f[2] == f[3]
    assert np.array_equal(f, bs.spatial_folds(xy, n_folds=3, block_m=200.0))
    with pytest.raises(DataError):
        bs.spatial_folds(xy, n_folds=1)


def test_raw_bins_and_fit_match_the_observation_model() -> None:
    edges = np.array([5.0, 10.0, 30.0])
    assert bs.raw_bin(np.array([0.0, 5.0, 5.1, 30.0, 31.0, np.nan]), edges).tolist() == [0, 0, 1, 2, 3, 3]
    rng = np.random.default_rng(1)
    n = 400
    dist_f = np.where(rng.random(n) < 0.2, np.nan, rng.uniform(0, 40, n))
    dist_b = rng.uniform(0, 40, n)
    run_r, run_l = rng.integers(0, 47, n).astype(float), rng.integers(0, 47, n).astype(float)
    bits = np.column_stack([np.nan_to_num(dist_f, nan=99) <= 30, (run_r >= 3) & (run_r < 44), dist_b <= 30,
                            (run_l >= 3) & (run_l < 44)]).astype(np.uint8)
    obs = np.where(rng.random((n, 4)) < 0.8, bits, 1 - bits).astype(np.uint8)
    indptr, indices = csr_from_lists([[(i + 1) % n] for i in range(n)])
    raw = {"dist_front_junction_m": dist_f, "dist_back_junction_m": dist_b, "gap_run_max_right": run_r,
           "gap_run_max_left": run_l}
    graph = LocationGraph(xy=np.zeros((n, 2)), heading=np.zeros(n), succ_indptr=indptr, succ_indices=indices,
                          bsd=bits, raw=raw)
    lead = RawConfusionBSDModel.fit(graph, obs)
    raw_table = np.column_stack([raw[k] for k in bs.RAW_KEYS])
    ours = bs.fit_raw_confusion(bits, raw_table, obs, bs.LEAD_BINS)
    assert np.allclose(ours, lead.p1)
    assert np.allclose(bs.raw_p_one(ours, bits, raw_table, bs.LEAD_BINS), lead.p_one(graph))


def test_accuracy_scale_keeps_the_shape_and_sets_the_level() -> None:
    m = np.array([[1, 0, 1, 0], [0, 1, 0, 1], [1, 1, 0, 0], [0, 0, 1, 1]])
    p = np.where(m == 1, 0.95, 0.05)
    p[0] = np.where(m[0] == 1, 0.7, 0.3)  # a less reliable state
    s = bs.accuracy_scale(p, m, 0.75)
    scaled = bs.scale_p_one(p, s)
    assert np.allclose(np.where(m == 1, scaled, 1 - scaled).mean(axis=0), 0.75)
    assert np.all(np.where(m[0] == 1, scaled[0], 1 - scaled[0]) < np.where(m[1] == 1, scaled[1], 1 - scaled[1]))
    with pytest.raises(DataError):
        bs.accuracy_scale(1 - p, m, 0.75)  # worse than chance


def test_bin_rates_count_every_observation() -> None:
    bits = np.array([[1, 0, 0, 1]] * 3 + [[0, 1, 1, 0]] * 2)
    raw = np.array([[3.0, 0, 50, 10]] * 3 + [[np.nan, 10, 20, 0]] * 2)
    obs = np.array([[1, 0, 0, 1], [0, 0, 0, 1], [1, 1, 0, 0], [0, 1, 1, 0], [0, 1, 1, 0]])
    rates = bs.bin_rates(bits, raw, obs, bs.LEAD_BINS)
    assert sum(c["n"] for c in rates[0]["categories"]) == 5
    front_near = next(c for c in rates[0]["categories"] if c["map_bit"] == 1 and c["bin"] == 0)
    assert front_near["n"] == 3 and front_near["p_obs_1"] == pytest.approx(2 / 3)


# ----------------------------------------------------------------------- candidates
def test_candidates_and_the_tie_rule() -> None:
    grid = candidate_grid()
    assert OLD in grid and len(set(grid)) == len(grid) == 120
    assert MapCandidate(junctions="degree+turn", ray_length_m=35.0).label == "drive j=degree+turn ray=35"
    assert MapCandidate(network="walk", sidewalks=False).n_changes == 2
    cands = [OLD, MapCandidate(junctions="name"), MapCandidate(junctions="name", ray_length_m=35.0)]

    def score(ll: float) -> dict:
        return {"nets": {"resnet18": {"cv_log_likelihood_mean": ll}}}

    # within the tie margin the fewest changes win; beyond it the best
    assert choose([score(-0.41), score(-0.3995), score(-0.3992)], cands) == 1
    assert choose([score(-0.41), score(-0.3995), score(-0.30)], cands) == 2
    assert choose([score(-0.40), score(-0.4005), score(-0.41)], cands) == 0


# -------------------------------------------------------------- the study end to end
TRUTH = MapCandidate(junctions="degree+turn")


def _area(folder: Path, osm: Path, lat0: float, seed: int, oidx_offset: int = 0) -> Path:
    """A StreetLearn-format area on the hand-made city whose "CNN" bits are TRUTH's map bits, 5 % flipped."""
    write_city(osm, lat0=lat0)
    m = read_osm(osm)
    st = sample_locations(m.roads, 10.0)
    bits, _ = compute_bsd(st.xy, st.heading, m.roads.junction_xy(definition=TRUTH.junctions), m.buildings)
    rng = np.random.default_rng(seed)
    cnn = np.where(rng.random(bits.shape) < 0.05, 1 - bits, bits)
    nbrs = [list(st.succ_indices[st.succ_indptr[i]:st.succ_indptr[i + 1]]) for i in range(st.n_states)]
    assert st.latlon is not None
    return write_area(folder, st.heading, nbrs, bits, cnn, np.array([[0, 1, 2]]), latlon=st.latlon,
                      oidx_offset=oidx_offset)  # other panoramas than the other area's: no leakage


@pytest.fixture(scope="module")
def two_cities(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("study")
    return {"calib": _area(d / "calib", d / "calib.osm", 40.70, 0), "calib_osm": d / "calib.osm",
            "test": _area(d / "test", d / "test.osm", 40.75, 1, oidx_offset=100_000), "test_osm": d / "test.osm", "dir": d}


def test_the_study_recovers_the_definition_the_bits_came_from(two_cities: dict[str, Path], tmp_path: Path) -> None:
    calib = load_area(two_cities["calib"], two_cities["calib_osm"], edge_margin_m=0.0, block_m=60.0)
    test = load_area(two_cities["test"], two_cities["test_osm"], edge_margin_m=0.0, block_m=60.0)
    r = run_study(calib, test, candidate_grid("small"), spacing=4.0, cache=tmp_path, progress=False)
    assert r["chosen"]["label"] == TRUTH.label
    assert r["chosen_minus_old_calibration"]["cv_log_likelihood_mean"] > 0.005
    test_chosen, test_old = r["areas"]["test"]["chosen"], r["areas"]["test"]["old"]
    # the test area's bits came from the same definition: the choice carries over
    assert test_chosen["nets"]["resnet18"]["agreement"][0] > test_old["nets"]["resnet18"]["agreement"][0]
    assert min(test_chosen["nets"]["resnet18"]["agreement"]) > 0.85
    assert test_chosen["validate_bsd"]["agreement"][0] > 0.97  # published = TRUTH's bits at the panoramas
    lk = r["likelihood"]["chosen"]["test_log_likelihood"]
    fixed, plain = lk["fixed q=0.75"]["mean"], lk["per-bit confusion (calibration area)"]["mean"]
    assert plain > fixed  # 95 % right bits: a fitted confusion beats q = 0.75
    assert r["likelihood"]["chosen"]["n_test"] == test_chosen["n_matched"]


def test_study_command_writes_json_and_plot_and_refuses_leakage(two_cities: dict[str, Path], tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    c, co = str(two_cities["calib"]), str(two_cities["calib_osm"])
    t, to = str(two_cities["test"]), str(two_cities["test_osm"])
    out, png = tmp_path / "r.json", tmp_path / "r.png"
    rc = main(["--calibrate-on", c, co, "--test", t, to, "--grid", "small", "--spacing", "4", "--edge-margin", "0",
               "--cache-dir", str(tmp_path), "--json", str(out), "--plot", str(png), "--quiet"])
    assert rc == 0 and png.stat().st_size > 10_000
    r = json.loads(out.read_text())
    assert r["grid"] == "small" and len(r["candidates"]) == 4 and "criterion" in r
    assert "chosen:" in capsys.readouterr().out
    assert main(["--calibrate-on", c, co, "--test", c, co, "--json", str(tmp_path / "x.json")]) == 2
    assert "leaks" in capsys.readouterr().err
    assert main(["--calibrate-on", c, co, "--test", t, to, "--nets", "vgg", "--json", str(tmp_path / "x.json")]) == 2
    assert not (tmp_path / "x.json").exists()


def test_junction_gaps_finds_the_way_joins_the_labels_counted(two_cities: dict[str, Path], tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    # the published bits came from degree+turn junctions: with degree >= 3 the missed ones are the zig-zag joins
    out = tmp_path / "gaps.json"
    assert gaps_main(["--dataset", str(two_cities["calib"]), "--osm", str(two_cities["calib_osm"]),
                      "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    front = r["bits"]["front_junction"]
    assert front["missed"]["n"] >= 3  # the zig-zag lies near the extract edge: few panoramas are 30 m inside
    top = front["missed"]["classes"][0]
    assert top["class"] == "a node where two ways meet end to end" and top["n"] >= 0.8 * front["missed"]["n"]
    assert top["cnn_says_1"] > 0.8  # the "CNN" bits came from the same definition
    assert "front_junction" in capsys.readouterr().out
    assert gaps_main(["--dataset", str(two_cities["calib"]), "--osm", str(two_cities["calib_osm"]),
                      "--json", str(out), "--junctions", "degree+turn"]) == 0
    assert json.loads(out.read_text())["bits"]["front_junction"]["missed"]["n"] < front["missed"]["n"] / 3
    assert gaps_main(["--dataset", str(tmp_path / "none"), "--osm", str(two_cities["calib_osm"]),
                      "--json", str(tmp_path / "x.json")]) == 2


@pytest.mark.slow
def test_study_on_the_streetlearn_areas(tmp_path: Path) -> None:
    us = shared_path("streetlearn", "unionsquare5k")
    ws = shared_path("streetlearn", "wallstreet5k")
    us_osm = shared_path("osm", "manhattan_midtown_chelsea.osm.pbf")
    ws_osm = shared_path("osm", "manhattan_lower_financial_district.osm.pbf")
    out = tmp_path / "r.json"
    rc = main(["--calibrate-on", str(us), str(us_osm), "--test", str(ws), str(ws_osm), "--grid", "small",
               "--nets", "resnet18", "--cache-dir", str(tmp_path), "--json", str(out), "--quiet"])
    assert rc == 0
    r = json.loads(out.read_text())
    assert r["areas"]["calibration"]["old"]["n_matched"] > 1500 and r["areas"]["test"]["old"]["n_matched"] > 3000
    for role in ("calibration", "test"):
        for tag in ("old", "chosen"):
            assert all(0.6 < a < 1.0 for a in r["areas"][role][tag]["nets"]["resnet18"]["agreement"])
    lk = r["likelihood"]["chosen"]["test_log_likelihood"]
    assert all(-0.7 < v["mean"] < -0.2 for v in lk.values())
