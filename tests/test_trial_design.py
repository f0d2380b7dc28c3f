"""The trial's design pieces: the joint and scaled bit models, junction areas in the odometry motion,
the trial pipeline (ORACLE bits, calibration records, leakage and fallback) end to end on a hand-made city."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _filter_graphs import Flat

from mapfilter import HistogramFilter
from mapfilter.odometry import OdometryMotion, _reachable, junction_area_successors, junction_centres
from maps.descriptors import PATTERN_BITS, bsd_codes
from maps.errors import DataError
from maps.location_graph import LocationGraph, csr_from_lists
from maps.synthetic import synthetic_city
from observation_models.bsd import BSDModel, ConfusionBSDModel, JointBSDModel, RawConfusionBSDModel, accuracy_scale
from observation_models.odometry import OdometryModel
from observation_models.turns import TurnModel


def pattern_graph() -> LocationGraph:
    """16 states, one per BSD pattern (code order), on a line."""
    ip, ix = csr_from_lists([[i + 1] if i < 15 else [] for i in range(16)])
    return LocationGraph(xy=np.column_stack([np.arange(16.0), np.zeros(16)]), heading=np.zeros(16), succ_indptr=ip,
                         succ_indices=ix, bsd=PATTERN_BITS.copy())


def correlated_confusion(p_pair: float = 0.25, p_other: float = 0.05) -> np.ndarray:
    """A CNN that flips both junction bits together with ``p_pair`` and each gap bit alone with ``p_other``."""
    conf = np.zeros((16, 16))
    for m in range(16):
        bits = PATTERN_BITS[m].astype(int)
        for pair in (0, 1):
            for right in (0, 1):
                for left in (0, 1):
                    o = bits.copy()
                    if pair:
                        o[[0, 2]] = 1 - o[[0, 2]]
                    o[1] ^= right
                    o[3] ^= left
                    p = (p_pair if pair else 1 - p_pair) * (p_other if right else 1 - p_other) * \
                        (p_other if left else 1 - p_other)
                    conf[m, bsd_codes(o)] += p
    return conf


# ------------------------------------------------------------------ bit models
def test_joint_model_recovers_a_correlated_confusion_and_beats_independent_bits():
    g = pattern_graph()
    truth = JointBSDModel(correlated_confusion())
    rng = np.random.default_rng(0)
    states = rng.integers(0, 16, 40_000)
    observed = truth.simulate_many(states, g, rng)
    fitted = JointBSDModel.fit(g.bsd[states], observed)
    assert np.abs(fitted.confusion - truth.confusion).max() < 0.04  # ~2500 draws a row: sd <= 0.01
    assert np.allclose(np.exp(fitted.table(g)).sum(axis=1), 1.0)
    # both junction bits flipped together: likely under the joint model, rare under independent bits
    per_bit = ConfusionBSDModel.fit(g.bsd[states], observed)
    both_flipped = np.array([1, 0, 1, 0], dtype=np.uint8)  # seen at the all-zero pattern (state 0)
    assert fitted.log_likelihood(both_flipped, g)[0] > per_bit.log_likelihood(both_flipped, g)[0] + 1.0
    # held-out likelihood: the joint model explains new observations better
    new_states = rng.integers(0, 16, 5_000)
    new_obs = truth.simulate_many(new_states, g, rng)
    codes = bsd_codes(new_obs)
    assert fitted.table(g)[new_states, codes].mean() > per_bit.table(g)[new_states, codes].mean() + 0.05


def test_scaled_models_have_the_asked_mean_accuracy():
    g = pattern_graph()
    rng = np.random.default_rng(1)
    states = rng.integers(0, 16, 20_000)
    observed = JointBSDModel(correlated_confusion(0.05, 0.05)).simulate_many(states, g, rng)  # ~ 0.95 accurate
    joint = JointBSDModel.fit(g.bsd[states], observed)
    assert joint.bit_accuracy(g.bsd[states]).mean() > 0.9
    shrunk = joint.scaled_to_accuracy(0.75, g.bsd[states])
    assert shrunk.bit_accuracy(g.bsd[states]).mean() == pytest.approx(0.75, abs=1e-9)
    assert "shrunk" in repr(shrunk)
    # a model already below q is kept as fitted, never sharpened
    weak = JointBSDModel.fit(g.bsd[states], JointBSDModel(correlated_confusion(0.4, 0.3)).simulate_many(states, g, rng))
    assert np.allclose(weak.scaled_to_accuracy(0.9, g.bsd[states]).confusion, weak.confusion)
    conf = ConfusionBSDModel.fit(g.bsd[states], observed).scaled_to_accuracy(0.8, g.bsd[states])
    p = conf.p_one(g)[states]
    assert np.allclose(np.where(g.bsd[states] == 1, p, 1 - p).mean(axis=0), 0.8)
    raw = RawConfusionBSDModel.fit_states(g, states, observed).scaled_to_accuracy(0.7, g, states)
    p = raw.p_one(g)[states]
    assert np.allclose(np.where(g.bsd[states] == 1, p, 1 - p).mean(axis=0), 0.7)


def test_raw_fit_at_states_equals_the_fit_at_every_state():
    g = synthetic_city(seed=0, spacing=10.0)
    rng = np.random.default_rng(2)
    observed = BSDModel(0.8).simulate_many(np.arange(g.n_states), g, rng)
    a = RawConfusionBSDModel.fit(g, observed)
    b = RawConfusionBSDModel.fit_states(g, np.arange(g.n_states), observed)
    assert np.allclose(a.p1, b.p1)


def test_bit_models_refuse_bad_input():
    with pytest.raises(DataError, match="rows sum to 1"):
        JointBSDModel(np.full((16, 16), 0.1))
    with pytest.raises(DataError, match="smoothing"):
        JointBSDModel.fit(np.zeros((3, 4)), np.zeros((3, 4)), smoothing=0.0)
    with pytest.raises(DataError, match="differ"):
        JointBSDModel.fit(np.zeros((3, 4)), np.zeros((2, 4)))
    with pytest.raises(DataError, match="better than chance"):
        accuracy_scale(np.full((4, 4), 0.5), np.ones((4, 4)), 0.75)
    with pytest.raises(DataError, match="0.5 < q < 1"):
        JointBSDModel(correlated_confusion()).scaled_to_accuracy(1.0, np.zeros((2, 4)))


# ------------------------------------------------------------------ junction areas
def crossing() -> tuple[LocationGraph, dict[str, np.ndarray]]:
    """Two one-way roads crossing at the origin, a state every 2 m: A heads north along x = 0, B east along y = 0.

    At the crossing each road's state connects to the other road's next state (a right and a left turn).
    """
    coords = np.arange(-20.0, 21.0, 2.0)
    n = len(coords)
    a = np.column_stack([np.zeros(n), coords])
    b = np.column_stack([coords, np.zeros(n)])
    succ: list[list[int]] = [[i + 1] if i + 1 < n else [] for i in range(n)]
    succ += [[n + i + 1] if i + 1 < n else [] for i in range(n)]
    mid = n // 2  # the state at the origin on each road
    succ[mid].append(n + mid + 1)  # A at the node -> B just after it (right turn)
    succ[n + mid].append(mid + 1)  # B at the node -> A just after it (left turn)
    ip, ix = csr_from_lists(succ)
    g = LocationGraph(xy=np.vstack([a, b]), heading=np.r_[np.zeros(n), np.full(n, 90.0)], succ_indptr=ip,
                      succ_indices=ix, bsd=np.zeros((2 * n, 4), dtype=np.uint8))
    return g, {"a": np.arange(n), "b": n + np.arange(n), "coords": coords}


def test_junction_centres_and_area_edges_on_the_crossing():
    g, ids = crossing()
    centres = junction_centres(g)
    assert centres.shape == (1, 2) and np.hypot(*centres[0]) < 2.0
    ip, ix = junction_area_successors(g, 8.0)
    src = np.repeat(np.arange(g.n_states), np.diff(ip))
    old = set(zip(g.edge_sources().tolist(), g.succ_indices.tolist()))
    new = [(s, t) for s, t in zip(src.tolist(), ix.tolist()) if (s, t) not in old]
    assert new and old <= set(zip(src.tolist(), ix.tolist()))  # every road edge is kept
    for s, t in new:
        turn = abs((g.heading[t] - g.heading[s] + 180) % 360 - 180)
        assert 30 <= turn <= 150  # turns only: never straight on, never a U-turn
        assert np.hypot(*(g.xy[s] - centres[0])) <= 8.0 and np.hypot(*(g.xy[t] - centres[0])) <= 8.0
    # no area: the chain is exactly the roads'
    plain = OdometryMotion(30.0).chain(g)
    ptr, dst, length = _reachable(g.succ_indptr, g.succ_indices, g.xy, 30.0, np.arange(g.n_states))
    assert np.array_equal(plain.indptr, ptr) and np.array_equal(plain.indices, dst)
    assert np.allclose(plain.moves.length_m, length)


def test_junction_area_moves_are_straight_lines_and_shorten_turns():
    g, ids = crossing()
    a_before = int(ids["a"][np.flatnonzero(ids["coords"] == -6.0)[0]])  # on A, 6 m before the node
    b_before = int(ids["b"][np.flatnonzero(ids["coords"] == -4.0)[0]])  # on B, 4 m before the node
    b_after = int(ids["b"][np.flatnonzero(ids["coords"] == 4.0)[0]])
    plain, area = OdometryMotion(30.0).chain(g), OdometryMotion(30.0, junction_area_m=8.0).chain(g)

    def length(chain, s, t):
        seg = slice(chain.indptr[s], chain.indptr[s + 1])
        hit = np.flatnonzero(chain.indices[seg] == t)
        return float(chain.moves.length_m[seg][hit[0]]) if hit.size else None

    assert length(plain, a_before, b_before) is None  # behind the node on the other road: unreachable by road
    assert length(area, a_before, b_before) == pytest.approx(np.hypot(6.0, 4.0), rel=1e-5)
    assert length(plain, a_before, b_after) == pytest.approx(10.0, rel=1e-5)  # via the node
    assert length(area, a_before, b_after) == pytest.approx(np.hypot(6.0, 4.0), rel=1e-5)  # the corner cut
    for chain in (plain, area):  # kernels stop early: each row stays sorted by length
        rows = np.repeat(np.arange(chain.n_states), np.diff(chain.indptr))
        assert np.all((np.diff(chain.moves.length_m) >= 0) | (np.diff(rows) != 0))
    with pytest.raises(DataError, match="junction_area_m"):
        OdometryMotion(30.0, junction_area_m=-1.0)
    assert "junction_area_m=8" in repr(OdometryMotion(30.0, junction_area_m=8.0))


def test_a_turn_taken_before_the_node_keeps_the_track_only_with_junction_areas():
    """A car turning right from A onto B's near side, seen last 6 m before the node and next 4 m before it."""
    g, ids = crossing()
    a_before = int(ids["a"][np.flatnonzero(ids["coords"] == -6.0)[0]])
    on_b_before_node = ids["b"][ids["coords"] < 0]
    prior = np.zeros(g.n_states)
    prior[a_before] = 1.0
    mass = {}
    for area in (0.0, 8.0):
        hf = HistogramFilter(g, Flat(), [OdometryModel(0.1, 1.0), TurnModel("lr", 0.05, 60.0)],
                             OdometryMotion(30.0, junction_area_m=area), prior=prior)
        hf.step(0)
        belief = hf.step(0, [float(np.hypot(6.0, 4.0)), 2])  # 7.2 m, a right turn
        mass[area] = float(belief.probabilities[on_b_before_node].sum())
        on_b = float(belief.probabilities[ids["b"]].sum())
        assert on_b > 0.5 if area else True
    assert mass[0.0] == 0.0 and mass[8.0] > 0.3


def test_junction_areas_on_the_synthetic_city():
    city = synthetic_city(seed=0, spacing=2.0)
    centres = junction_centres(city)
    assert len(centres) > 5
    plain, area = OdometryMotion(25.0).chain(city), OdometryMotion(25.0, junction_area_m=6.0).chain(city)
    assert area.n_transitions > plain.n_transitions
    # a move's length is never longer with junction areas (more ways, shortest kept)
    key_p = dict(zip(zip(plain.moves.src.tolist(), plain.moves.dst.tolist()), plain.moves.length_m.tolist()))
    for s, t, ell in zip(area.moves.src.tolist(), area.moves.dst.tolist(), area.moves.length_m.tolist()):
        if (s, t) in key_p:
            assert ell <= key_p[(s, t)] + 1e-4


# ------------------------------------------------------------------ the pipeline on a hand-made city
R_EARTH = 6_371_008.8
LAT0, LON0 = 40.70, -74.00


def _latlon(xy: np.ndarray) -> np.ndarray:
    lat = LAT0 + np.degrees(xy[:, 1] / R_EARTH)
    lon = LON0 + np.degrees(xy[:, 0] / (R_EARTH * np.cos(np.radians(LAT0))))
    return np.column_stack([lat, lon])


def _write_route_area(folder: Path, legs: list[tuple[tuple[float, float], tuple[float, float]]], rng, offset: int):
    from streetlearn_fixture import write_area

    pts, yaw = [], []
    for (x0, y0), (x1, y1) in legs:
        n = int(round(np.hypot(x1 - x0, y1 - y0) / 10.0)) + 1
        t = np.linspace(0.0, 1.0, n)
        pts.append(np.column_stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0)]))
        yaw += [float(np.degrees(np.arctan2(x1 - x0, y1 - y0)) % 360.0)] * n
    xy = np.vstack(pts)
    n = len(xy)
    bits = rng.integers(0, 2, (n, 4))
    return write_area(folder, np.array(yaw), [[i + 1] if i + 1 < n else [] for i in range(n)], bits, bits,
                      np.arange(n)[None, :], latlon=_latlon(xy), oidx_offset=offset)


@pytest.fixture(scope="module")
def trial_city(tmp_path_factory):
    from _osm_city import write_city

    root = tmp_path_factory.mktemp("trial_city")
    osm = write_city(root / "city.osm", LAT0, LON0)
    rng = np.random.default_rng(3)
    test = _write_route_area(root / "test", [((100.0, 105.0), (100.0, 195.0)), ((105.0, 200.0), (295.0, 200.0))],
                             rng, 0)
    calib = _write_route_area(root / "calib", [((3.0, 103.0), (293.0, 103.0)), ((203.0, 5.0), (203.0, 295.0))],
                              rng, 10_000)
    return {"root": root, "osm": osm, "test": test, "calib": calib}


def _trial(city, *extra: str) -> list[str]:
    return ["trial", "--dataset", str(city["test"]), "--osm", str(city["osm"]), "--spacing", "2",
            "--no-smoothing", "--quiet", "--cache-dir", str(city["root"] / "cache"), *extra]


def test_trial_records_the_design_the_calibration_and_the_oracle(trial_city, tmp_path, capsys):
    from evaluation.cli import main
    from evaluation.dense.design import CHOSEN, CHOSEN_ELSEWHERE

    out = tmp_path / "t.json"
    assert main(_trial(trial_city, "--calibrate-on", str(trial_city["calib"]), str(trial_city["osm"]),
                       "--json", str(out))) == 0
    p = json.loads(out.read_text())
    # the fixture area is not a StreetLearn area the design was chosen or tested on (issue 21)
    assert p["design"] == CHOSEN.as_dict() and p["design_chosen_on"] == CHOSEN_ELSEWHERE
    assert p["bits_model"]["fitted_on"]["area"] == "calib" and p["bits_model"]["fallback"] is None
    assert p["bits_model"]["model"] == CHOSEN.bits and "JointBSDModel" in p["bits_model"]["repr"]
    assert p["map_definition"]["options"] == {"extra_highways": ["pedestrian"], "junction_radius_m": 35.0}
    assert p["oracle_bits"] == {"on": False} and "within_50m" in p["at_route_length"]
    assert f"junction_area_m={CHOSEN.junction_area_m:g}" in p["filter"]["motion"]
    printed = capsys.readouterr().out
    assert "fitted on calib" in printed and "ORACLE" not in printed

    oracle = tmp_path / "o.json"
    assert main(_trial(trial_city, "--calibrate-on", str(trial_city["calib"]), str(trial_city["osm"]),
                       "--oracle-bits", "--bits", "q", "--q", "0.9", "--compass", "15", "--json", str(oracle))) == 0
    o = json.loads(oracle.read_text())
    assert o["oracle_bits"]["on"] and "ORACLE" in o["oracle_bits"]["note"]
    assert o["design_chosen_on"].startswith("user-modified") and "ORACLE" in capsys.readouterr().out
    # perfect bits and a compass (the hand-made grid is mirror-symmetric): the route ends localised
    assert o["at_route_length"]["within_10m"] == 1.0


def test_trial_fallback_leakage_and_bad_design_flags(trial_city, tmp_path, capsys):
    from evaluation.cli import main

    out = tmp_path / "f.json"
    assert main(_trial(trial_city, "--json", str(out))) == 0
    p = json.loads(out.read_text())
    assert p["bits_model"]["fallback"] and "no --calibrate-on" in p["bits_model"]["fallback"]
    assert "FALLBACK" in capsys.readouterr().out
    bad = tmp_path / "bad.json"
    assert main(_trial(trial_city, "--calibrate-on", str(trial_city["test"]), str(trial_city["osm"]),
                       "--json", str(bad))) == 2
    assert "leaks" in capsys.readouterr().err
    for flag, value in (("--junction-area", "-1"), ("--temperature", "0"), ("--uninformative", "1"),
                        ("--turn-eps", "nan"), ("--q", "1.2"), ("--compass", "0"), ("--compass", "nan"),
                        ("--heading-change", "-1"), ("--jump", "1")):
        assert main(_trial(trial_city, flag, value, "--json", str(bad))) == 2
        assert flag in capsys.readouterr().err
    assert not bad.exists()


# ------------------------------------------------------------------ the design as data
def test_every_design_field_has_one_flag_and_a_json_entry():
    import argparse
    import dataclasses

    from evaluation.commands.trial import add_arguments
    from evaluation.dense.design import CHOSEN, TrialDesign
    from maps.definition import MapDefinition
    from maps.fields import declared

    p = argparse.ArgumentParser()
    add_arguments(p)
    dests = {a.dest for a in p._actions}
    for f, meta in declared(TrialDesign):
        if f.name != "map":
            assert f.name in dests and meta.flag in p._option_string_actions, f.name
    for f, meta in declared(MapDefinition):
        assert f"map.{f.name}" in dests and meta.flag in p._option_string_actions, f.name
    block = CHOSEN.as_dict()
    assert set(block) == {f.name for f in dataclasses.fields(TrialDesign)}
    assert TrialDesign.from_dict(block, "test") == CHOSEN  # the JSON form reads back to the same design


def test_design_file_reproduces_a_run_and_set_is_recorded(trial_city, tmp_path, capsys):
    from evaluation.cli import main
    from evaluation.dense.design import CHOSEN

    first = tmp_path / "a.json"
    args = ("--bits", "q", "--q", "0.8", "--junction-area", "2", "--set", "map.junction_radius_m=30")
    assert main(_trial(trial_city, *args, "--json", str(first))) == 0
    a = json.loads(first.read_text())
    assert a["design"]["q"] == 0.8 and a["design"]["map"]["junction_radius_m"] == 30.0
    assert a["design_source"]["flags"] == {"bits": "q", "q": 0.8, "junction_area_m": 2.0, "map.spacing_m": 2.0}
    assert a["design_source"]["set"] == {"map.junction_radius_m": 30.0}
    assert "map.junction_radius_m" in a["design_chosen_on"] and a["design_chosen_on"].startswith("user-modified")
    again = tmp_path / "b.json"
    assert main(_trial(trial_city, "--design", str(first), "--json", str(again))) == 0
    b = json.loads(again.read_text())
    assert b["design"] == a["design"] and b["within_5m"] == a["within_5m"]
    assert b["median_error_m"] == a["median_error_m"] and b["design_source"]["file"] == str(first)
    # a flag on top of the file wins, and the file's own block alone works too
    block = tmp_path / "block.json"
    block.write_text(json.dumps(a["design"]))
    third = tmp_path / "c.json"
    assert main(_trial(trial_city, "--design", str(block), "--q", "0.9", "--json", str(third))) == 0
    assert json.loads(third.read_text())["design"]["q"] == 0.9
    # the shipped design is the chosen one
    chosen = tmp_path / "d.json"
    assert main(_trial(trial_city, "--json", str(chosen))) == 0
    assert json.loads(chosen.read_text())["design"] == CHOSEN.as_dict()
    capsys.readouterr()


@pytest.mark.parametrize("content, what", [
    ("not json", "not JSON"),
    ('{"design": {"bits": "q", "colour": 3}}', "unknown setting 'colour'"),
    ('{"design": {"q": "high"}}', "q: expected a finite number"),
    ('{"design": {"q": 1.5}}', "--q 1.5"),
    ('{"design": {"map": {"spacing_m": 1e9}}}', "--spacing"),
    ('[1, 2]', "expected a JSON object"),
])
def test_a_bad_design_file_is_one_line(trial_city, tmp_path, capsys, content, what):
    from evaluation.cli import main

    bad = tmp_path / "bad.json"
    bad.write_text(content)
    out = tmp_path / "o.json"
    assert main(_trial(trial_city, "--design", str(bad), "--json", str(out))) == 2
    err = capsys.readouterr().err
    assert what in err and str(bad) in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("assignment, what", [
    ("spacing_m=4", "unknown setting"), ("map.colour=1", "unknown setting"), ("q", "expected KEY=VALUE"),
    ("q=abc", "expected a finite number"), ("jump_probability=1", "--jump"), ("map=3", "a group of settings"),
    ("error_runs=maybe", "true or false"),
])
def test_set_refuses_what_the_declaration_refuses(trial_city, tmp_path, capsys, assignment, what):
    from evaluation.cli import main

    out = tmp_path / "o.json"
    assert main(_trial(trial_city, "--set", assignment, "--json", str(out))) == 2
    err = capsys.readouterr().err
    assert what in err and "--set" in err and not out.exists()


def test_settings_round_trip_and_overrides():
    from maps.definition import MapDefinition
    from maps.fields import changed, settings_dict, settings_from_dict, with_overrides

    m = MapDefinition(spacing_m=2.0, extra_highways=("pedestrian", "footway"))
    assert m.extra_highways == ("footway", "pedestrian")  # one spelling of a set of classes
    assert settings_from_dict(MapDefinition, settings_dict(m), "t") == m
    m2, applied = with_overrides(m, ["junctions=name", "ray_length_m=35", "junction_radius_m=none", "sidewalks=no"])
    assert (m2.junctions, m2.ray_length_m, m2.junction_radius_m, m2.sidewalks) == ("name", 35.0, None, False)
    assert applied == {"junctions": "name", "ray_length_m": 35.0, "junction_radius_m": None, "sidewalks": False}
    assert changed(m2, m) == {"junctions": "name", "ray_length_m": 35.0, "sidewalks": False}
    with pytest.raises(DataError, match="--junctions 'roads'"):
        with_overrides(m, ["junctions=roads"])
    with pytest.raises(DataError, match=r"--spacing 1000000000.0: expected metres in \[0.1, 100\]"):
        MapDefinition(spacing_m=1e9).check()
    with pytest.raises(DataError, match="--radius"):
        MapDefinition(radius_m=1e9).check()
