"""The dense trial reports its posterior and checks it (issue 17): per_step, posterior_calibration, localised flag."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from test_recorded_trial_checks import city, trial, walk  # noqa: F401  (the fixture is used by name)

from evaluation.cli import main
from evaluation.dense.posterior import LOCALISED_HOLD, localised_flags, posterior_record
from evaluation.dense.sequence import TrialSequence
from maps.location_graph import LocationGraph


def test_the_flag_needs_the_mass_held_for_hold_observations_in_a_row():
    mass = np.array([0.9, 0.9, 0.9, 0.9, 0.9, 0.1, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9])
    flags = localised_flags(mass, 0.5, 5)
    assert flags.tolist() == [False] * 4 + [True] + [False] * 5 + [True, True]
    assert not localised_flags(np.full(LOCALISED_HOLD - 1, 1.0)).any()


def test_localise_raises_the_flag_by_the_same_rule_as_the_trial():
    """A live run's ``localised`` at each observation is :func:`localised_flags` of its mode probabilities."""
    from evaluation.dense.live import LiveLocaliser
    from mapfilter import HistogramFilter, OdometryMotion
    from maps.location_graph import csr_from_lists
    from observation_models.bsd import BSDModel
    from observation_models.odometry import OdometryModel

    n, rng = 30, np.random.default_rng(4)
    ip, ix = csr_from_lists([[(i + 1) % n] for i in range(n)])
    graph = LocationGraph(xy=np.column_stack([np.arange(n) * 3.0, np.zeros(n)]), heading=np.full(n, 90.0),
                          succ_indptr=ip, succ_indices=ix, bsd=rng.integers(0, 2, (n, 4)),
                          latlon=np.column_stack([np.full(n, 51.5), -0.1 + np.arange(n) * 4e-5]))
    filt = HistogramFilter(graph, BSDModel(0.9), OdometryModel(0.2, 1.0), OdometryMotion(max_distance_m=9.0))
    live = LiveLocaliser(filt, graph, odometry_index=0, mode_radius_m=2.0)
    outs = [live.feed(float(k), graph.bsd[(7 + k) % n], None if k == 0 else 3.0) for k in range(20)]
    mass = np.array([o["mode_probability"] for o in outs])
    flags = [o["localised"] for o in outs]
    assert flags == localised_flags(mass, live.localised_mass, live.hold).tolist()
    assert any(flags) and not all(flags)


def _line_graph(n: int = 50, spacing_m: float = 2.0) -> LocationGraph:
    lat0, lon0 = 40.0, -74.0
    x = np.arange(n) * spacing_m
    latlon = np.column_stack([np.full(n, lat0), lon0 + x / (111_195.0 * np.cos(np.radians(lat0)))])
    return LocationGraph(bsd=np.zeros((n, 4), dtype=np.uint8), heading=np.full(n, 90.0), xy=np.column_stack([x, 0 * x]),
                         succ_indptr=np.concatenate([np.arange(n), [n - 1]]).astype(np.int64),
                         succ_indices=np.arange(1, n, dtype=np.int64), latlon=latlon, name="line")


def test_the_record_checks_the_mode_probability_against_the_truth():
    """Steps claimed at 0.95 within 10 m: those 20 m off count as wrong; the flag's precision counts 5 m."""
    g = _line_graph()
    truth_state = np.array([10, 10, 10, 10, 10, 10, 10, 10])
    reported = np.array([10, 10, 10, 20, 10, 10, 10, 10])  # one estimate 20 m from the truth
    mass = np.array([0.2, 0.95, 0.95, 0.95, 0.95, 0.95, 0.95, 0.95])
    run = SimpleNamespace(estimate_state=reported, mode_mass=mass, estimate_latlon=g.latlon[reported])
    seq = TrialSequence(truth_latlon=g.latlon[truth_state], observations=[np.zeros((8, 4))], between=[],
                        travelled_m=np.zeros(8))
    rec = posterior_record([run], [seq], g, mode_radius_m=10.0)
    assert rec["per_step"]["estimate"] == [reported.tolist()]
    assert rec["per_step"]["probability"] == [mass.tolist()]
    cal = rec["posterior_calibration"]
    assert cal["n"] == 8 and cal["at_0.9"]["count"] == 7
    assert cal["at_0.9"]["accuracy"] == pytest.approx(6 / 7)
    assert cal["accuracy"] == pytest.approx(7 / 8)
    flag = rec["localised_flag"]
    # mass >= 0.5 from step 1: flagged from step 5 on (steps 5, 6, 7), all right within 5 m
    assert flag["flagged"] == 3 and flag["precision_within_5m"] == 1.0
    assert flag["recall_within_5m"] == pytest.approx(3 / 7)


def test_the_on_map_block_checks_the_truths_map_state_and_leaves_out_a_truth_off_the_map():
    """A truth 9 m beside the road and 6 m along from the estimate is 10.8 m away in the world (wrong within
    10 m) but its map state is 6 m away (right); a truth 30 m off the road has no map state and is left out."""
    g = _line_graph()
    m_per_deg_lat = 111_195.0
    reported = np.array([10, 10, 10, 10])
    truth = g.latlon[[10, 13, 13, 10]].copy()
    truth[1, 0] += 9.0 / m_per_deg_lat  # 9 m north of state 13 (6 m along from state 10)
    truth[2, 0] += 30.0 / m_per_deg_lat  # 30 m off the road: no state within 15 m
    mass = np.full(4, 0.95)
    run = SimpleNamespace(estimate_state=reported, mode_mass=mass, estimate_latlon=g.latlon[reported])
    seq = TrialSequence(truth_latlon=truth, observations=[np.zeros((4, 4))], between=[], travelled_m=np.zeros(4),
                        truth_heading_deg=np.full(4, 90.0))
    rec = posterior_record([run], [seq], g, mode_radius_m=10.0)
    assert rec["posterior_calibration"]["n"] == 4
    assert rec["posterior_calibration"]["accuracy"] == pytest.approx(2 / 4)  # the 10.8 m and the 30 m truths
    on_map = rec["posterior_calibration_on_map"]
    assert on_map["n"] == 3 and on_map["left_out"] == 1
    assert on_map["accuracy"] == pytest.approx(1.0)
    # a truth heading against every state has no map state either
    seq_back = TrialSequence(truth_latlon=g.latlon[[10, 13, 13, 10]], observations=[np.zeros((4, 4))], between=[],
                             travelled_m=np.zeros(4), truth_heading_deg=np.full(4, 270.0))
    back = posterior_record([run], [seq_back], g, mode_radius_m=10.0)["posterior_calibration_on_map"]
    assert back["n"] == 0 and back["left_out"] == 4


def test_a_trial_json_carries_the_posterior_and_its_reliability_diagram(city, tmp_path):  # noqa: F811
    out, plot = tmp_path / "t.json", tmp_path / "t.png"
    assert main(trial(city, "--sequence", str(walk(tmp_path / "a.csv")), str(walk(tmp_path / "b.csv", y=200.0)),
                      "--json", str(out), "--plot", str(plot))) == 0
    p = json.loads(out.read_text())
    est, prob = p["per_step"]["estimate"], p["per_step"]["probability"]
    assert [len(r) for r in est] == [29, 29] and [len(r) for r in prob] == [29, 29]
    assert all(0.0 <= v <= 1.0 for row in prob for v in row)
    assert all(0 <= s < p["map"]["n_states"] for row in est for s in row)
    cal = p["posterior_calibration"]
    assert cal["n"] == 58 and 0.0 <= cal["ece"] <= 1.0 and "within 10 m" in cal["what"]
    assert p["localised_flag"]["observations"] == 58
    on_map = p["posterior_calibration_on_map"]
    assert on_map["n"] + on_map["left_out"] == 58 and "map state" in on_map["what"]
    assert Path(str(plot).replace(".png", "_reliability.png")).stat().st_size > 0
