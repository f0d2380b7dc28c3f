"""Reading OpenStreetMap files: a hand-written extract with known answers in all three formats, and a real file."""

from __future__ import annotations

import bz2
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path

from maps.errors import DataError
from maps.geodesy import METRES_PER_DEGREE
from maps.osm import parse_bbox, read_osm

LAT0, LON0 = 51.5, -0.1
DLAT = 100.0 / METRES_PER_DEGREE  # ~100 m
DLON = DLAT / np.cos(np.radians(LAT0))


def _node(i: int, de: float, dn: float) -> str:
    return f'<node id="{i}" version="1" lat="{LAT0 + dn * DLAT:.7f}" lon="{LON0 + de * DLON:.7f}"/>'


def _way(i: int, refs: list[int], **tags: str) -> str:
    nd = "".join(f'<nd ref="{r}"/>' for r in refs)
    tg = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
    return f'<way id="{i}" version="1">{nd}{tg}</way>'


def _extract(broken: bool = True) -> str:
    """A + crossing at (LAT0, LON0) with 100 m arms, a footway, and four buildings (two broken)."""
    nodes = [_node(1, 0, 0), _node(2, 1, 0), _node(3, 0, 1), _node(4, -1, 0), _node(5, 0, -1), _node(6, 0.5, 0.5)]
    # building corners (units of 100 m): NE block, SW block (relation), an open way, one with a missing node
    b = [(0.1, 0.1), (0.4, 0.1), (0.4, 0.4), (0.1, 0.4)]
    nodes += [_node(100 + k, x, y) for k, (x, y) in enumerate(b)]
    nodes += [_node(110 + k, -x, -y) for k, (x, y) in enumerate(b)]
    nodes += [_node(120 + k, x, -y) for k, (x, y) in enumerate(b)]
    ways = [
        _way(10, [5, 1, 3], highway="residential", name="North Street"),
        _way(11, [1, 2], highway="residential", oneway="yes"),
        _way(12, [4, 1], highway="tertiary", oneway="-1"),
        _way(13, [1, 6], highway="footway"),
        _way(20, [100, 101, 102, 103, 100], building="yes"),
        _way(21, [110, 111, 112, 113, 110]),
        _way(22, [120, 121, 122], building="yes"),  # open: cut at the extract edge
        _way(23, [120, 121, 999, 120], building="yes"),  # node 999 is missing
    ]
    if not broken:
        ways = ways[:-2]
    rel = ('<relation id="30" version="1"><member type="way" ref="21" role="outer"/>'
           '<tag k="type" v="multipolygon"/><tag k="building" v="yes"/></relation>')
    return ("<?xml version='1.0' encoding='UTF-8'?>\n<osm version=\"0.6\" generator=\"test\">\n"
            + "\n".join(nodes + ways + [rel]) + "\n</osm>\n")


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    import osmium

    d = tmp_path_factory.mktemp("osm")
    xml = d / "cross.osm"
    xml.write_text(_extract())
    bz = d / "cross.osm.bz2"
    bz.write_bytes(bz2.compress(xml.read_bytes()))
    pbf = d / "cross.osm.pbf"
    with osmium.SimpleWriter(str(pbf)) as writer:
        for obj in osmium.FileProcessor(str(xml)):
            writer.add(obj)
    clean = d / "clean.osm"  # osmnx refuses ways with missing nodes
    clean.write_text(_extract(broken=False))
    return {"xml": xml, "bz2": bz, "pbf": pbf, "clean": clean}


@pytest.mark.parametrize(("fmt", "engine"), [("pbf", "osmium"), ("xml", "osmium"), ("bz2", "osmium"),
                                             ("clean", "osmnx")])
def test_read_roads_and_buildings(files: dict[str, Path], fmt: str, engine: str) -> None:
    m = read_osm(files[fmt], engine=engine)
    roads = m.roads
    assert roads.n_edges == 4  # North Street split at the crossing, two arms; the footway is not drivable
    assert len(roads.junction_xy()) == 1
    assert np.allclose(roads.junction_xy()[0], [0, 0], atol=0.5)  # projection centred on the data
    assert roads.total_length_m() == pytest.approx(400.0, rel=0.01)
    assert int(roads.oneway.sum()) == 2
    # the one-way arms run centre -> east and (oneway=-1 on 4 -> 1) centre -> west
    for e in np.flatnonzero(roads.oneway):
        start = roads.edge_geometry[e][0]
        assert np.hypot(*start) < 1.0
    assert len(m.buildings) == 2  # the closed way and the multipolygon
    assert m.roads.to_latlon is not None
    ll = m.roads.to_latlon(np.zeros((1, 2)))[0]
    assert ll == pytest.approx([LAT0, LON0], abs=1e-6)


@pytest.mark.parametrize("fmt", ["pbf", "xml"])
def test_broken_buildings_are_counted(files: dict[str, Path], fmt: str) -> None:
    st = read_osm(files[fmt]).stats
    assert st["building_ways_open_dropped"] == 1
    assert st["buildings_unassembled_dropped"] == 1


def test_osmnx_engine_refuses_missing_nodes_clearly(files: dict[str, Path]) -> None:
    with pytest.raises(DataError, match="engine='osmium'"):
        read_osm(files["xml"], engine="osmnx")


def test_walk_network_adds_footway_and_ignores_oneway(files: dict[str, Path]) -> None:
    m = read_osm(files["pbf"], network="walk")
    assert m.roads.n_edges == 5 and not m.roads.oneway.any()


def test_bbox_cut(files: dict[str, Path]) -> None:
    # keep the centre and the east arm; the other arms' far ends fall outside
    bbox = (LON0 - 0.2 * DLON, LAT0 - 0.2 * DLAT, LON0 + 1.1 * DLON, LAT0 + 0.5 * DLAT)
    m = read_osm(files["pbf"], bbox=bbox)
    assert m.roads.n_edges == 1 and m.roads.total_length_m() == pytest.approx(100.0, rel=0.01)
    assert m.stats["road_ways_clipped_bbox"] == 2
    # the NE block is inside; the SW block is clipped to its corner inside the box
    assert len(m.buildings) == 2 and m.stats["buildings_clipped_bbox"] == 1
    lo = m.projection.to_xy(np.array([[bbox[1], bbox[0]]]))[0]
    assert all(np.all(p >= lo - 0.5) for p in m.buildings.polygons)


@pytest.mark.parametrize("text", ["-1,2,3", "a,b,c,d", "1,2,0,3", "10,50,5,60"])
def test_bad_bbox_text(text: str) -> None:
    with pytest.raises(DataError, match="bbox"):
        parse_bbox(text)


def test_bbox_outside_data(files: dict[str, Path]) -> None:
    with pytest.raises(DataError, match="no drive roads"):
        read_osm(files["pbf"], bbox=(10.0, 10.0, 10.1, 10.1))


@pytest.mark.parametrize("name,content", [("empty.osm.pbf", b""), ("bad.osm.pbf", b"\x00\x01garbage" * 50),
                                          ("bad.osm", b"<osm><way id='1'><nd"), ("none.osm", b"<osm></osm>"),
                                          ("bad.txt", b"hello")])
def test_bad_files(tmp_path: Path, name: str, content: bytes) -> None:
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(DataError):
        read_osm(p)


def test_missing_file_and_network(tmp_path: Path, files: dict[str, Path]) -> None:
    with pytest.raises(DataError, match="not found"):
        read_osm(tmp_path / "nope.osm.pbf")
    with pytest.raises(DataError, match="network"):
        read_osm(files["pbf"], network="boat")


def test_real_smallest_extract() -> None:
    """Leeds (40 KB): a real PBF reads, and every building and road is usable."""
    m = read_osm(shared_path("osm", "leeds_university_its.osm.pbf"))
    assert m.roads.n_edges > 30 and len(m.roads.junction_xy()) > 10 and len(m.buildings) >= 70
    assert 2.0 < m.roads.total_length_m() / 1000 < 20.0
    assert m.extent is not None and m.extent[0] == pytest.approx(-1.5612, abs=1e-3)
    deg = m.roads.node_degree()
    assert deg.min() >= 1 and set(np.unique(deg)) <= set(range(1, 9))


def test_real_extract_same_network_from_both_engines(tmp_path: Path) -> None:
    """Leeds written out as XML: osmnx's reader and pyosmium's give the same roads and buildings."""
    import osmium

    xml = tmp_path / "leeds.osm"
    with osmium.SimpleWriter(str(xml)) as writer:
        for obj in osmium.FileProcessor(str(shared_path("osm", "leeds_university_its.osm.pbf"))):
            writer.add(obj)
    a, b = read_osm(xml), read_osm(xml, engine="osmnx")
    assert a.roads.n_edges == b.roads.n_edges
    assert len(a.roads.junction_xy()) == len(b.roads.junction_xy())
    assert a.roads.total_length_m() == pytest.approx(b.roads.total_length_m(), rel=1e-6)
    assert len(a.buildings) == len(b.buildings)


def test_real_smallest_extract_builds_a_map(tmp_path: Path) -> None:
    """Leeds → BSD map: plausible bit rates, bits consistent with the raw distances, and a save/load round trip."""
    from maps.build import build_location_graph
    from maps.location_graph import LocationGraph

    m = read_osm(shared_path("osm", "leeds_university_its.osm.pbf"))
    g = build_location_graph(m.roads, m.buildings, spacing=10.0, radius=30.0)
    assert g.n_states > 500 and g.latlon is not None
    assert np.all((g.latlon[:, 0] > 53.79) & (g.latlon[:, 0] < 53.82))
    rates = g.bsd.mean(axis=0)
    assert np.all((rates > 0.05) & (rates < 0.8))
    front = np.nan_to_num(g.raw["dist_front_junction_m"], nan=np.inf)
    assert np.array_equal(g.bsd[:, 0] == 1, (front >= 1.0) & (front <= 30.0))
    gaps = g.raw["gap_run_max_left"]
    assert np.array_equal(g.bsd[:, 3] == 1, (gaps >= 3) & (gaps < 44))
    # most states have a successor (sinks only at one-way ends cut by the extract)
    assert np.mean(g.out_degree() > 0) > 0.95
    g.save(tmp_path / "leeds.npz")
    h = LocationGraph.load(tmp_path / "leeds.npz")
    assert np.array_equal(h.bsd, g.bsd) and np.allclose(h.xy, g.xy)


@pytest.mark.parametrize("bad", ["inf", "91", "-91"])
def test_osmnx_engine_drops_a_node_off_the_globe(tmp_path: Path, bad: str) -> None:
    """A road node at lat="inf" / "91" is no location: osmnx passes it on, so the reader drops it as osmium drops
    an invalid location (it made the projection's centre infinite once: a pyproj traceback instead of a map)."""
    import re

    text = re.sub(r'(<node id="2"[^>]*lat=")[^"]*"', rf'\g<1>{bad}"', _extract(broken=False), count=1)
    assert f'lat="{bad}"' in text
    path = tmp_path / "bad.osm"
    path.write_text(text)
    m = read_osm(path, engine="osmnx")
    assert m.stats["road_ways_missing_nodes"] == 1 and m.roads.n_edges == 3
    assert np.isfinite([m.projection.lat0, m.projection.lon0]).all()
    assert np.isfinite(m.roads.node_xy).all()


@pytest.mark.parametrize("engine", ["osmium", "osmnx"])
def test_a_building_beyond_the_projections_reach_is_dropped_and_counted(tmp_path: Path, engine: str) -> None:
    """A corner on the globe but 91° of longitude from the map (lat="0" lon="91": what a fuzzed lat="1e400"
    became) projects to inf on the map's transverse Mercator plane: that building is dropped and counted, the
    others are kept, and every ring is finite."""
    text = _extract(broken=False).replace(_node(102, 0.4, 0.4), '<node id="102" version="1" lat="0" lon="91"/>')
    assert 'lon="91"' in text
    path = tmp_path / "far.osm"
    path.write_text(text)
    m = read_osm(path, engine=engine)
    assert m.stats["buildings_unprojectable_dropped"] == 1
    assert len(m.buildings) == 1  # the multipolygon; the closed way 20 had the far corner
    assert all(np.isfinite(ring).all() for ring in m.buildings.polygons)
