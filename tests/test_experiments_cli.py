"""Every experiment end to end on the synthetic city (small route counts), JSON shape and sanity, bad input."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from evaluation.cli import main
from maps.location_graph import LocationGraph
from maps.synthetic import synthetic_city


def save_city(seed: int, path: Path) -> Path:
    """The synthetic city saved with a short provenance string (some methods treat it as a path)."""
    dataclasses.replace(synthetic_city(seed=seed), source=f"synthetic_city(seed={seed})").save(path)
    return path


@pytest.fixture(scope="module")
def city_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_city(0, tmp_path_factory.mktemp("city") / "city.npz")


def _run(*argv: str) -> int:
    return main(["experiment", *argv])


def _check_curve(curve: dict, length: int) -> None:
    assert curve["route_length"] == list(range(1, length + 1))
    for key in ("top1", "localised"):
        v = np.asarray(curve[key])
        assert v.shape == (length,) and np.all((v >= 0) & (v <= 1))


def test_compare_schema(city_map: Path, tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    assert _run("compare", "--map", str(city_map), "--alpha", "0.75", "--turns", "lr", "--routes", "20",
                "--seed", "0", "--out", str(out)) == 0
    data = json.loads((out / "compare.json").read_text())
    assert set(data) == {"map", "alpha", "turns", "n_routes", "curves"}
    assert data["alpha"] == 0.75 and data["turns"] == "lr" and data["n_routes"] == 20
    assert {"hamming", "thesis"} <= set(data["curves"])
    for curve in data["curves"].values():
        assert set(curve) == {"route_length", "top1", "localised", "seconds_per_route"}
        _check_curve(curve, 40)
        assert curve["seconds_per_route"] > 0
    assert (out / "compare.png").is_file() and (out / "routes.npz").is_file() and (out / "compare.md").is_file()


def test_accuracy_sweep_rises_with_alpha(city_map: Path, tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    assert _run("accuracy-sweep", "--map", str(city_map), "--alphas", "0.6,0.8,1.0", "--routes", "30",
                "--workers", "1", "--out", str(out)) == 0
    data = json.loads((out / "accuracy-sweep.json").read_text())
    curves = data["curves"]
    assert list(curves) == ["α=0.6", "α=0.8", "α=1"]
    for c in curves.values():
        _check_curve(c, 40)
    area = [np.mean(c["localised"]) for c in curves.values()]
    assert area[0] < area[1] < area[2]
    assert curves["α=1"]["localised"][-1] >= 0.9  # α = 1 with turns localises nearly every route
    assert (out / "accuracy-sweep.png").is_file()


def test_features_turns_routes(city_map: Path, tmp_path: Path) -> None:
    assert _run("features", "--map", str(city_map), "--map", str(city_map), "--alphas", "1.0,0.6",
                "--routes", "15", "--length", "25", "--workers", "2", "--out", str(tmp_path / "f")) == 0
    feats = json.loads((tmp_path / "f" / "features.json").read_text())
    (city,) = feats["maps"]  # the same map twice: one entry
    curves = feats["maps"][city]["curves"]
    assert len(curves) == 8
    assert np.mean(curves["all four α=1"]["localised"]) >= np.mean(curves["front junction α=1"]["localised"])
    assert _run("turns", "--map", str(city_map), "--routes", "15", "--length", "25", "--workers", "1",
                "--out", str(tmp_path / "t")) == 0
    turns = json.loads((tmp_path / "t" / "turns.json").read_text())["curves"]
    assert len(turns) == 5
    assert np.mean(turns["BSD + left/right turns"]["top1"]) >= np.mean(turns["turns only (binary)"]["top1"])
    assert _run("routes", "--map", str(city_map), "--counts", "10,20", "--length", "20", "--workers", "1",
                "--out", str(tmp_path / "r")) == 0
    routes = json.loads((tmp_path / "r" / "routes.json").read_text())["curves"]
    assert [c["n_routes"] for c in routes.values()] == [10, 20]
    for c in routes.values():
        _check_curve(c, 20)


def test_hotspots_images_and_gif(city_map: Path, tmp_path: Path) -> None:
    out = tmp_path / "h"
    assert _run("hotspots", "--map", str(city_map), "--routes", "4", "--length", "12", "--snapshots", "2,6,12",
                "--out", str(out)) == 0
    data = json.loads((out / "hotspots.json").read_text())
    assert data["images"] == ["hotspots_L02.png", "hotspots_L06.png", "hotspots_L12.png"]
    for name in [*data["images"], "hotspots.gif", "hotspots.png"]:
        assert (out / name).stat().st_size > 0
    _check_curve(data["curves"]["posterior MAP"], 12)
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary leftovers


@pytest.mark.parametrize("argv, message", [
    (["nonsense"], None),
    (["compare", "--alpha", "0.3"], "alpha"),
    (["accuracy-sweep", "--alphas", "0.5,1.2"], "alpha"),
    (["compare", "--methods", "nope"], "method"),
    (["turns", "--option", "oops"], "KEY=VALUE"),
    (["compare", "--methods", "bayes", "--option", "bsd_model=raw"], "--option bsd_model: only `mapfilter evaluate"),
])
def test_bad_input_exit_2(city_map: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str],
                          message: str | None) -> None:
    out = tmp_path / "bad"
    if argv[0] == "nonsense":
        assert _run(*argv) == 2
        assert "invalid choice: 'nonsense'" in capsys.readouterr().err
        return
    assert _run(*argv, "--map", str(city_map), "--routes", "3", "--out", str(out)) == 2
    assert message in capsys.readouterr().err
    assert not list(out.glob("*.json"))


def test_map_without_turn_data(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    g = synthetic_city(seed=0)
    flat = LocationGraph(xy=g.xy, heading=np.zeros(g.n_states), succ_indptr=g.succ_indptr,
                         succ_indices=g.succ_indices, bsd=g.bsd, name="flat")
    flat.save(tmp_path / "flat.npz")
    assert _run("turns", "--map", str(tmp_path / "flat.npz"), "--routes", "3", "--out", str(tmp_path / "o")) == 2
    assert "turn data" in capsys.readouterr().err
    assert not (tmp_path / "o" / "turns.json").exists()


def test_all_rejects_unknown_city(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _run("all", "--osm-dir", str(tmp_path), "--cities", "london,atlantis", "--out", str(tmp_path / "o")) == 2
    assert "atlantis" in capsys.readouterr().err


def test_all_with_cached_maps_writes_summary(tmp_path: Path) -> None:
    out = tmp_path / "all"
    (out / "maps").mkdir(parents=True)
    save_city(0, out / "maps" / "london.npz")  # a cached map is used as is
    save_city(1, out / "maps" / "monaco.npz")
    assert _run("all", "--osm-dir", str(tmp_path), "--cities", "london,monaco", "--routes", "8", "--length", "20",
                "--route-counts", "4,8", "--workers", "1", "--out", str(out)) == 0
    summary = (out / "summary.md").read_text()
    for png in ("accuracy-sweep/accuracy-sweep.png", "turns/turns.png", "routes/routes.png", "hotspots/hotspots.png",
                "compare/compare.png"):
        assert png in summary and (out / png).is_file()
    feats = json.loads((out / "features" / "features.json").read_text())
    assert set(feats["maps"]) == {"synthetic-0", "synthetic-1"}
