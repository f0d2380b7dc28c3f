"""mapfilter localise: a live stream in, one JSON line out per observation; bad lines reported, the stream goes on."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evaluation.simulate import dense_walks
from maps.synthetic import synthetic_city
from observation_models import BSDModel, TurnModel
from observation_models.base import Moves
from observation_models.odometry import OdometryModel

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def dense_map_and_stream(tmp_path_factory):
    folder = tmp_path_factory.mktemp("live")
    graph = synthetic_city(seed=2, spacing=2.0)
    graph.save(folder / "dense.npz")
    rng = np.random.default_rng(3)
    walk = dense_walks(graph, 1, 30, rng)[0]
    bits = BSDModel(0.9).simulate_many(walk["states"], graph, rng)
    moves = Moves(graph, walk["states"][:-1], walk["states"][1:], walk["steps_m"])
    odo, turns = OdometryModel(0.05, 0.0).simulate(moves, rng), TurnModel("lr", 0.0, 60.0).simulate(moves, rng)
    lines = []
    for k in range(30):
        row = {"time": 8.0 * k, "observation": bits[k].tolist()}
        if k:
            row["between"] = [float(odo[k - 1]), int(turns[k - 1])]
        lines.append(json.dumps(row))
    return folder, graph, walk, lines


def _run(args, stdin):
    return subprocess.run([sys.executable, "-m", "mapfilter", "localise", *args], input=stdin, capture_output=True,
                          text=True, cwd=REPO, timeout=300)


def test_stream_localises_and_survives_bad_lines(dense_map_and_stream, tmp_path):
    folder, graph, walk, lines = dense_map_and_stream
    bad = ["not json", '{"observation": [1, 0, 2, 0]}', '{"observation": [1, 0, 0, 0], "between": [10.0]}',
           '{"observaton": [1, 0, 0, 0]}']
    stream = "\n".join(lines[:10] + bad + lines[10:]) + "\n"
    res = _run(["--map", str(folder / "dense.npz"), "--observations", 'bsd:{"q": 0.9}', "--transitions",
                'odometry:{"sigma_rel": 0.15, "sigma_min_m": 2.0}', "--transitions", 'turns:{"mode": "lr", '
                '"eps": 0.05, "threshold": 60}', "--geojson", str(tmp_path / "live.geojson"),
                "--html", str(tmp_path / "live.html")], stream)
    assert res.returncode == 0, res.stderr
    out = [json.loads(line) for line in res.stdout.splitlines()]
    assert len(out) == 30  # one line per good observation, flushed as it comes
    errors = [e for e in res.stderr.splitlines() if ": line " in e]
    assert len(errors) == 4 and all(e.startswith("mapfilter localise: stdin: line ") for e in errors)
    assert {"lat", "lon", "state", "heading_deg", "mode_probability", "entropy", "localised",
            "latency_ms"} <= set(out[-1])
    from maps.geodesy import haversine_m

    err = haversine_m(np.array([out[-1]["lat"], out[-1]["lon"]]), walk["latlon"][-1])
    assert out[-1]["localised"] and err < 10.0
    assert "smoothed_lat" in out[-1]
    assert (tmp_path / "live.html").stat().st_size > 5000 and (tmp_path / "live.geojson").is_file()


def test_empty_stream_is_a_clean_end(dense_map_and_stream):
    folder = dense_map_and_stream[0]
    res = _run(["--map", str(folder / "dense.npz"), "--observations", "bsd"], "")
    assert res.returncode == 0 and res.stdout == ""


def test_bad_arguments_are_one_line(dense_map_and_stream, tmp_path):
    folder = dense_map_and_stream[0]
    res = _run(["--map", str(folder / "dense.npz"), "--observations", "nosuch:Model"], "")
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
    res = _run(["--map", str(folder / "dense.npz"), "--observations", "bsd", "--input", str(tmp_path / "none")], "")
    assert res.returncode == 2 and "--input" in res.stderr
