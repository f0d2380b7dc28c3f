"""Real OSM (slow): the London map through the compare and accuracy-sweep experiments."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import shared_path

from evaluation.cli import main

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def london_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    osm = shared_path("osm", "london_fitzrovia_marylebone.osm.pbf")
    out = tmp_path_factory.mktemp("london") / "london.npz"
    assert main(["build-map", "--osm", str(osm), "--out", str(out), "--quiet"]) == 0
    return out


def test_compare_on_london(london_map: Path, tmp_path: Path) -> None:
    assert main(["experiment", "compare", "--map", str(london_map), "--alpha", "0.75", "--turns", "lr",
                 "--routes", "40", "--methods", "hamming,thesis", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "compare.json").read_text())
    for curve in data["curves"].values():
        assert curve["route_length"] == list(range(1, 41))
        assert curve["localised"][-1] >= 0.8  # long routes at α = 0.75 with turns localise
    details = json.loads((tmp_path / "compare_details.json").read_text())["curves"]["thesis"]
    assert details["db_mbytes"] < 100 and details["db_routes"] > 10_000


def test_accuracy_sweep_on_london(london_map: Path, tmp_path: Path) -> None:
    assert main(["experiment", "accuracy-sweep", "--map", str(london_map), "--alphas", "0.6,1.0", "--routes", "40",
                 "--workers", "1", "--out", str(tmp_path)]) == 0
    curves = json.loads((tmp_path / "accuracy-sweep.json").read_text())["curves"]
    assert curves["α=1"]["localised"][19] > curves["α=0.6"]["localised"][19]
    assert curves["α=1"]["localised"][-1] >= 0.95
