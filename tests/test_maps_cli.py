"""``mapfilter build-map`` and ``mapfilter validate-bsd`` end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path
from test_maps_osm import _extract

from evaluation.cli import main
from maps.location_graph import LocationGraph


@pytest.fixture()
def cross_osm(tmp_path: Path) -> Path:
    p = tmp_path / "cross.osm"
    p.write_text(_extract())
    return p


def test_build_map_writes_a_loadable_map(cross_osm: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out, png = tmp_path / "m.npz", tmp_path / "m.png"
    assert main(["build-map", "--osm", str(cross_osm), "--spacing", "10", "--out", str(out), "--plot", str(png),
                 "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "0.40 km of road" in text and "40 locations" in text and "BSD pattern" in text
    g = LocationGraph.load(out)
    assert g.n_states == 60  # two one-way arms (10 each) + two two-way half streets (20 each)
    assert g.latlon is not None and np.all(np.abs(g.latlon[:, 0] - 51.5) < 0.01)
    assert "dist_front_junction_m" in g.raw
    assert png.stat().st_size > 10_000


def test_build_map_geojson_opens_as_features(cross_osm: Path, tmp_path: Path) -> None:
    out, gj = tmp_path / "m.npz", tmp_path / "m.geojson"
    assert main(["build-map", "--osm", str(cross_osm), "--spacing", "10", "--out", str(out), "--geojson", str(gj),
                 "--quiet"]) == 0
    collection = json.loads(gj.read_text())
    kinds = [f["properties"]["kind"] for f in collection["features"]]
    assert kinds.count("state") == 60 and "road" in kinds  # every state with its heading and pattern, the roads
    state = next(f for f in collection["features"] if f["properties"]["kind"] == "state")
    assert {"heading", "bsd"} <= set(state["properties"]) and len(state["geometry"]["coordinates"]) == 2


@pytest.mark.parametrize("extra,msg", [(["--spacing", "0"], "spacing"), (["--radius", "-3"], "radius"),
                                       (["--bbox", "10,10,10.1,10.1"], "no drive roads"),
                                       (["--bbox", "1,2,3"], "bbox")])
def test_build_map_bad_input_exits_2(cross_osm: Path, tmp_path: Path, capsys: pytest.CaptureFixture,
                                     extra: list[str], msg: str) -> None:
    code = main(["build-map", "--osm", str(cross_osm), "--out", str(tmp_path / "m.npz"), "--quiet", *extra])
    assert code == 2
    assert msg in capsys.readouterr().err
    assert not (tmp_path / "m.npz").exists()


def test_build_map_corrupt_or_missing_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / "bad.osm.pbf"
    bad.write_bytes(b"not a pbf at all" * 10)
    assert main(["build-map", "--osm", str(bad), "--out", str(tmp_path / "m.npz")]) == 2
    assert main(["build-map", "--osm", str(tmp_path / "none.osm"), "--out", str(tmp_path / "m.npz")]) == 2
    err = capsys.readouterr().err
    assert "not a readable OSM file" in err and "not found" in err


@pytest.mark.slow
def test_validate_bsd_wallstreet(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Real data: our BSD at the published Wall Street locations agrees with the published bits well above chance."""
    ds = shared_path("streetlearn", "wallstreet5k")
    osm = shared_path("osm", "manhattan_lower_financial_district.osm.pbf")
    out = tmp_path / "v.json"
    assert main(["validate-bsd", "--dataset", str(ds), "--osm", str(osm), "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["n_locations"] == 5000
    assert len(rep["agreement"]) == 4 and len(rep["confusion"]) == 4
    # gaps agree ~87 %, junctions ~79 % (the OSM map of lower Manhattan changed since the labels, see docs/maps.md)
    assert min(rep["agreement"][1], rep["agreement"][3]) > 0.8
    assert min(rep["agreement"][0], rep["agreement"][2]) > 0.7
    assert rep["junction_distance_mae_m"] < 6.0
    assert "agreement" in capsys.readouterr().out
