"""The same seed gives the same result: every method of every command, run twice in separate processes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from maps.synthetic import synthetic_city

REPO = Path(__file__).resolve().parents[1]
TIMING = ("seconds", "created", "latency", "ms_per", "cache", "_s_", "per_route")


def _strip(value: Any) -> Any:
    """The payload without its timing fields (any key naming a duration or a time stamp) and paths."""
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items()
                if not any(t in k for t in TIMING) and k not in ("map", "out", "osm", "json")}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    return value


def _run_twice(args_of, tmp_path: Path, outputs: list[str]) -> list[Any]:
    results = []
    for k in range(2):
        folder = tmp_path / f"run{k}"
        folder.mkdir()
        res = subprocess.run([sys.executable, "-m", "mapfilter", *args_of(folder)], cwd=REPO, capture_output=True,
                             text=True, timeout=600)
        assert res.returncode == 0, res.stderr[-2000:]
        results.append([_strip(json.loads((folder / o).read_text())) for o in outputs])
    return results


@pytest.fixture(scope="module")
def maps(tmp_path_factory):
    folder = tmp_path_factory.mktemp("maps")
    synthetic_city(seed=0).save(folder / "city.npz")
    synthetic_city(seed=2, spacing=2.0).save(folder / "dense.npz")
    return folder


@pytest.mark.parametrize("method", ["hamming", "thesis", "bayes", "particle", "viterbi"])
def test_evaluate_map_is_deterministic(maps, tmp_path, method):
    a, b = _run_twice(lambda d: ["evaluate", "--map", str(maps / "city.npz"), "--method", method, "--turns", "lr",
                                 "--routes", "20", "--length", "15", "--seed", "3", "--particles", "2000",
                                 "--json", str(d / "e.json")], tmp_path, ["e.json"])
    assert a == b


def test_experiments_are_deterministic(maps, tmp_path):
    def args(d: Path) -> list[str]:
        return ["experiment", "compare", "--map", str(maps / "city.npz"), "--out", str(d), "--routes", "12",
                "--length", "12", "--seed", "5", "--workers", "1"]

    a, b = _run_twice(args, tmp_path, ["compare_details.json"])
    assert a == b and set(a[0]["curves"]) == {"hamming", "thesis", "viterbi", "bayes", "particle"}


def test_dense_experiment_is_deterministic(maps, tmp_path):
    a, b = _run_twice(lambda d: ["experiment", "dense", "--map", str(maps / "dense.npz"), "--out", str(d),
                                 "--routes", "4", "--length", "12", "--methods", "bayes,particle",
                                 "--particles", "2000", "--seed", "1"], tmp_path, ["dense.json"])
    assert a == b


def test_demo_is_deterministic(tmp_path):
    a, b = _run_twice(lambda d: ["demo", "--out", str(d / "demo"), "--routes", "10", "--length", "10"], tmp_path,
                      ["demo/demo.json"])
    assert a == b


@pytest.mark.slow
@pytest.mark.parametrize("method", ["bayes", "particle"])
def test_trial_is_deterministic(streetlearn_dir, osm_dir, tmp_path, method):
    cache = tmp_path / "cache"

    def args(d: Path) -> list[str]:
        return ["trial", "--dataset", str(streetlearn_dir / "wallstreet5k"),
                "--osm", str(osm_dir / "manhattan_lower_financial_district.osm.pbf"), "--routes", "3",
                "--method", method, "--particles", "3000", "--q", "0.75", "--seed", "2", "--cache-dir", str(cache),
                "--quiet", "--json", str(d / "t.json")]

    a, b = _run_twice(args, tmp_path, ["t.json"])
    assert a == b
