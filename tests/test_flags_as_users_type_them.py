"""Flags as a new user types them (issue 19): a shell glob after --sequence, and map spacings/radii that make no map."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _osm_city import write_city
from _ros_bags import city_route

from evaluation.cli import main
from evaluation.dense.sequence_files import write_sequence


def test_several_sequences_after_one_flag_as_a_glob_gives_them(tmp_path, capsys):
    osm = write_city(tmp_path / "city.osm")
    files = [str(write_sequence(tmp_path / f"walk{k}.csv", city_route(seed=k))) for k in range(3)]
    common = ["--osm", str(osm), "--spacing", "2", "--no-smoothing", "--quiet", "--cache-dir", str(tmp_path / "c")]
    assert main(["trial", "--sequence", *files, *common, "--json", str(tmp_path / "glob.json")]) == 0
    repeated = [a for f in files for a in ("--sequence", f)]
    assert main(["trial", *repeated, *common, "--json", str(tmp_path / "repeated.json")]) == 0
    mixed = ["--sequence", files[0], "--sequence", files[1], files[2]]
    assert main(["trial", *mixed, *common, "--json", str(tmp_path / "mixed.json")]) == 0
    a, b, c = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("glob", "repeated", "mixed"))
    assert a["n_routes"] == b["n_routes"] == c["n_routes"] == 3
    assert a["sequence_files"] == b["sequence_files"] == c["sequence_files"] == files
    assert a["within_5m"] == b["within_5m"] == c["within_5m"]
    capsys.readouterr()
    assert main(["trial", "--sequence", *common, "--json", str(tmp_path / "none.json")]) == 2  # no file after it
    assert "argument --sequence: expected at least one argument" in capsys.readouterr().err


def _one_line_exit_2(argv: list[str], capsys, fragment: str, folder: Path) -> None:
    before = sorted(folder.rglob("*"))
    assert main(argv) == 2
    lines = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert len(lines) == 1 and fragment in lines[0], lines
    assert sorted(folder.rglob("*")) == before


@pytest.mark.parametrize(("flag", "value", "fragment"), [
    ("--spacing", "1e9", "argument --spacing: expected metres in [0.1, 100] (locations every 10-15 m"),
    ("--spacing", "101", "got '101'"),
    ("--spacing", "0", "argument --spacing"),
    ("--radius", "1e9", "argument --radius: expected metres in [1, 100] (junctions count from 1 m"),
    ("--radius", "0.5", "argument --radius: expected metres in [1, 100]"),
])
def test_build_map_refuses_spacings_and_radii_that_make_no_map(tmp_path, capsys, flag, value, fragment):
    osm = write_city(tmp_path / "city.osm")
    _one_line_exit_2(["build-map", "--osm", str(osm), flag, value, "--out", str(tmp_path / "m.npz")], capsys,
                     fragment, tmp_path)


def test_the_bounds_themselves_build_a_map(tmp_path):
    osm = write_city(tmp_path / "city.osm")
    assert main(["build-map", "--osm", str(osm), "--spacing", "100", "--radius", "100", "--out",
                 str(tmp_path / "m.npz"), "--quiet"]) == 0
    from maps.location_graph import LocationGraph

    g = LocationGraph.load(tmp_path / "m.npz")
    assert g.n_states > 0 and np.all(g.bsd[:, [0, 2]].max(axis=0) == 1)


@pytest.mark.parametrize(("flag", "value"), [("--spacing", "1e9"), ("--radius", "0")])
def test_trial_and_validate_share_the_bounds(tmp_path, capsys, flag, value):
    osm = write_city(tmp_path / "city.osm")
    seq = write_sequence(tmp_path / "w.csv", city_route())
    _one_line_exit_2(["trial", "--sequence", str(seq), "--osm", str(osm), flag, value, "--json",
                      str(tmp_path / "t.json")], capsys, f"argument {flag}", tmp_path)
    if flag == "--radius":
        _one_line_exit_2(["validate-bsd", "--dataset", str(tmp_path), "--osm", str(osm), flag, value], capsys,
                         "argument --radius: expected metres in [1, 100]", tmp_path)
