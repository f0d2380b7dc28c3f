"""LocationGraph: validation, immutability, atomic save/load."""

from __future__ import annotations

import numpy as np
import pytest

from maps.errors import DataError
from maps.location_graph import LocationGraph, csr_from_lists
from maps.networkx_io import to_networkx


def small_graph(**overrides) -> LocationGraph:
    indptr, indices = csr_from_lists([[1, 2], [2], [0]])
    fields = dict(xy=np.arange(6.0).reshape(3, 2), heading=np.array([0.0, 90.0, 180.0]), succ_indptr=indptr,
                  succ_indices=indices, bsd=np.array([[1, 0, 0, 1], [0, 0, 0, 0], [1, 1, 1, 1]]),
                  latlon=np.array([[51.5, -0.1], [51.5, -0.2], [51.6, -0.1]]),
                  raw={"dist_front_junction_m": np.array([10.0, np.nan, 3.0])}, name="tiny", source="test")
    fields.update(overrides)
    return LocationGraph(**fields)


def test_queries():
    g = small_graph()
    assert g.n_states == 3 and g.n_edges == 4
    assert g.successors(0).tolist() == [1, 2]
    assert g.out_degree().tolist() == [2, 1, 1]
    assert g.edge_sources().tolist() == [0, 0, 1, 2]
    assert g.positions_known
    nxg = to_networkx(g)
    assert sorted(nxg.edges()) == [(0, 1), (0, 2), (1, 2), (2, 0)]


def test_arrays_are_read_only():
    g = small_graph()
    with pytest.raises(ValueError):
        g.bsd[0, 0] = 0
    with pytest.raises(AttributeError):
        g.name = "other"  # type: ignore[misc]


@pytest.mark.parametrize("override, message", [
    ({"bsd": np.array([[1, 0, 0, 2], [0, 0, 0, 0], [1, 1, 1, 1]])}, "bits 0/1"),
    ({"bsd": np.zeros((3, 3))}, r"shape \(3, 4\)"),
    ({"succ_indices": np.array([1, 2, 2, 7])}, "out of range"),
    ({"succ_indptr": np.array([0, 2, 1, 4])}, "non-decreasing"),
    ({"heading": np.array([0.0, np.nan, 1.0])}, "finite"),
    ({"xy": np.zeros((2, 2))}, "xy"),
    ({"latlon": np.zeros((3, 3))}, "latlon"),
    ({"raw": {"x": np.zeros(2)}}, "raw"),
])
def test_validation_names_the_field(override, message):
    with pytest.raises(DataError, match=message):
        small_graph(**override)


def test_save_load_round_trip(tmp_path):
    g = small_graph()
    path = tmp_path / "maps" / "tiny.npz"
    g.save(path)
    h = LocationGraph.load(path)
    for name in ("xy", "heading", "succ_indptr", "succ_indices", "bsd", "latlon"):
        assert np.array_equal(getattr(g, name), getattr(h, name), equal_nan=True), name
    assert np.array_equal(h.raw["dist_front_junction_m"], g.raw["dist_front_junction_m"], equal_nan=True)
    assert (h.name, h.source) == ("tiny", "test")
    assert [p.name for p in path.parent.iterdir()] == ["tiny.npz"]  # no temporary left behind


def test_failed_save_leaves_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "g.npz"
    small_graph().save(path)
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(OSError):
        small_graph(name="new").save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.npz"]


def test_load_errors(tmp_path):
    with pytest.raises(DataError, match="not found"):
        LocationGraph.load(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    bad.write_text("not a zip")
    with pytest.raises(DataError, match="not a readable"):
        LocationGraph.load(bad)
    partial = tmp_path / "partial.npz"
    np.savez(partial, xy=np.zeros((1, 2)))
    with pytest.raises(DataError, match="missing field"):
        LocationGraph.load(partial)
