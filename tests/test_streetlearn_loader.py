"""The StreetLearn loader and `mapfilter evaluate` on a small area written in the benchmark's format."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.io
from streetlearn_fixture import routes_struct, write_area

from evaluation.cli import main
from maps.errors import DataError
from maps.streetlearn import StreetLearnArea


def ring_area(tmp_path, n: int = 40, with_coords: bool = True):
    """A one-way ring of n locations with a chord; CNN bits equal the OSM bits (a perfect classifier)."""
    rng = np.random.default_rng(0)
    yaw = (np.arange(n) * 360.0 / n) % 360
    neighbors = [[(i + 1) % n] for i in range(n)]
    neighbors[5].append(20)
    bsd = rng.integers(0, 2, (n, 4))
    routes = np.array([[(s + k) % n for k in range(8)] for s in range(0, 24, 3)])
    latlon = np.column_stack([40.7 + 1e-4 * np.cos(np.radians(yaw)), -74.0 + 1e-4 * np.sin(np.radians(yaw))])
    return write_area(tmp_path / "ring", yaw, neighbors, bsd, bsd.copy(), routes,
                      latlon if with_coords else None), bsd, routes


def test_loader_converts_indices_once(tmp_path):
    folder, bsd, routes = ring_area(tmp_path)
    area = StreetLearnArea(folder)
    g = area.graph
    assert g.n_states == 40
    assert g.successors(5).tolist() == [6, 20]
    assert g.successors(39).tolist() == [0]
    assert np.array_equal(g.bsd, bsd)
    assert np.array_equal(area.test_routes, routes)
    assert area.sources() == ["bsd:resnet18"]
    assert np.array_equal(area.observations("bsd:resnet18").query, bsd)
    assert g.raw["dist_front_junction_m"][0] == 12.5
    assert g.positions_known and g.latlon is not None
    # positions in metres: 2e-4 degrees span 22.2 m north-south and 22.2 cos(40.7°) = 16.9 m east-west
    extent = g.xy.max(axis=0) - g.xy.min(axis=0)
    assert np.allclose(extent, [16.85, 22.2], rtol=0.02), extent


def test_area_without_coordinates_loads(tmp_path):
    folder, _, _ = ring_area(tmp_path, with_coords=False)
    g = StreetLearnArea(folder).graph
    assert g.latlon is None and not g.positions_known


def test_evaluate_cli_writes_json_and_plot(tmp_path, capsys):
    folder, _, routes = ring_area(tmp_path)
    out = tmp_path / "out" / "ring.json"
    png = tmp_path / "out" / "ring.png"
    assert main(["evaluate", "--dataset", str(folder), "--turns", "binary", "--json", str(out),
                 "--plot", str(png)]) == 0
    payload = json.loads(out.read_text())
    assert payload["n_routes"] == len(routes)
    assert payload["route_length"] == list(range(1, 9))
    # perfect bits on a ring with random BSDs: localised once the descriptor is unique
    assert payload["top1"][-1] == 1.0
    assert payload["top1_last5"][-1] == 1.0
    assert png.stat().st_size > 1000
    assert "top-1 current" in capsys.readouterr().out


@pytest.mark.parametrize("mutate, message", [
    (lambda f: (f / "graph.mat").unlink(), "missing graph.mat"),
    (lambda f: scipy.io.savemat(f / "test_routes_500.mat", {"test_route": np.array([[1.0, 99.0]])}),
     r"test_route: expected 1-based integer indices in \[1, 40\]"),
    (lambda f: scipy.io.savemat(f / "test_routes_500.mat", {"wrong": np.array([[1.0]])}), "missing variable 'test_route'"),
    (lambda f: scipy.io.savemat(f / "bsd_resnet18.mat", {"routes": routes_struct(
        np.zeros(40), [[1]] * 40, {"BSDs": np.full((40, 4), 2), "CNNs": np.zeros((40, 4))})}), "BSDs: expected bits 0/1"),
    (lambda f: scipy.io.savemat(f / "bsd_resnet18.mat", {"routes": routes_struct(
        np.zeros(40), [[1]] * 40, {"BSDs": np.zeros((40, 3)), "CNNs": np.zeros((40, 3))})}), "must hold 4 values"),
])
def test_bad_dataset_exits_2_with_message(tmp_path, capsys, mutate, message):
    folder, _, _ = ring_area(tmp_path)
    mutate(folder)
    out = tmp_path / "never.json"
    assert main(["evaluate", "--dataset", str(folder), "--json", str(out)]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and __import__("re").search(message, err), err
    assert not out.exists()


def test_unknown_source_and_missing_folder(tmp_path, capsys):
    folder, _, _ = ring_area(tmp_path)
    assert main(["evaluate", "--dataset", str(folder), "--observations", "bsd:nonet"]) == 2
    assert "bsd_nonet.mat not found" in capsys.readouterr().err
    assert main(["evaluate", "--dataset", str(folder), "--observations", "radar"]) == 2
    assert "expected bsd:<net>" in capsys.readouterr().err
    with pytest.raises(DataError, match="dataset folder not found"):
        StreetLearnArea(tmp_path / "nowhere")
