"""osmnx / networkx both ways: ``maps.from_osmnx`` against our own OSM reader, ``maps.networkx_io.to_networkx`` into osmnx."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from _osm_extracts import DLAT, DLON, LAT0, LON0, crossing_xml
from conftest import shared_path

import maps
from maps.build import build_location_graph
from maps.errors import DataError
from maps.networkx_io import osm_map_from_osmnx, osm_to_xml, to_networkx
from maps.osm import read_osm
from maps.plot import pattern_histogram
from maps.synthetic import synthetic_city

ox = pytest.importorskip("osmnx")


def _osmnx_read(xml: Path, simplify: bool, buildings: bool = True):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # osmnx warns about its own settings; not ours to fix
        g = ox.graph_from_xml(xml, retain_all=True, simplify=simplify)
        b = ox.features_from_xml(xml, tags={"building": True}) if buildings else None
    return g, b


def _sorted_states(g: maps.LocationGraph) -> np.ndarray:
    """States as rows (lat, lon, heading, bits), in a canonical order: ids differ between builders."""
    rows = np.column_stack([np.round(g.latlon, 7), np.round(g.heading, 3), g.bsd])
    return rows[np.lexsort(rows.T[::-1])]


@pytest.fixture(scope="module")
def crossing(tmp_path_factory: pytest.TempPathFactory) -> Path:
    xml = tmp_path_factory.mktemp("nx") / "crossing.osm"
    xml.write_text(crossing_xml())
    return xml


def test_unsimplified_graph_gives_the_reader_s_map_exactly(crossing: Path) -> None:
    G, B = _osmnx_read(crossing, simplify=False)
    ours = read_osm(crossing)
    theirs = osm_map_from_osmnx(G, B)
    assert theirs.roads.n_edges == ours.roads.n_edges == 5  # node 3 cuts ways 10 | 14; the bend node 7 does not
    assert theirs.roads.oneway.sum() == ours.roads.oneway.sum() == 2
    assert len(theirs.roads.junction_xy()) == 1 and theirs.projection == ours.projection
    assert theirs.roads.total_length_m() == pytest.approx(ours.roads.total_length_m(), rel=1e-12)
    assert len(theirs.buildings) == 2 and theirs.stats["building_features_dropped"] == 1  # the building node
    assert theirs.stats["edges_not_in_network"] > 0  # footway and building outlines
    a = build_location_graph(ours.roads, ours.buildings, spacing=10.0)
    b = maps.from_osmnx(G, B, spacing=10.0)
    assert np.array_equal(_sorted_states(a), _sorted_states(b))
    assert b.bsd[:, 1].any() or b.bsd[:, 3].any()  # the buildings made it into the BSD


def test_one_way_arms_run_the_way_of_travel(crossing: Path) -> None:
    G, B = _osmnx_read(crossing, simplify=True)
    m = osm_map_from_osmnx(G, B)
    centre = m.projection.to_xy(np.array([[LAT0, LON0]]))[0]
    assert m.roads.oneway.sum() == 2
    for e in np.flatnonzero(m.roads.oneway):  # both one-way arms leave the centre (oneway=yes, and -1 reversed)
        geom = m.roads.edge_geometry[e] - centre
        assert np.hypot(*geom[0]) < 0.01 and np.hypot(*geom[-1]) > 90.0


def test_simplified_and_projected_graphs_give_the_same_map(crossing: Path) -> None:
    G, B = _osmnx_read(crossing, simplify=False)
    Gs, _ = _osmnx_read(crossing, simplify=True)
    exact = maps.from_osmnx(G, B, spacing=10.0)
    # simplification drops node 3 (two ways end to end): one segment fewer, same roads and junctions
    simple = osm_map_from_osmnx(Gs, B)
    assert simple.roads.n_edges == 4 and len(simple.roads.junction_xy()) == 1
    assert simple.roads.total_length_m() == pytest.approx(osm_map_from_osmnx(G, B).roads.total_length_m(), rel=1e-9)
    # a projected graph and projected buildings: the same states, to projection round-off
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        Gp = ox.project_graph(G)
    assert "utm" in str(Gp.graph["crs"]).lower() or "326" in str(Gp.graph["crs"])
    proj = maps.from_osmnx(Gp, B.to_crs(Gp.graph["crs"]), spacing=10.0)
    assert proj.n_states == exact.n_states and np.array_equal(proj.bsd, exact.bsd)
    assert np.allclose(proj.latlon, exact.latlon, atol=1e-8)


def test_our_buildings_need_their_frame(crossing: Path) -> None:
    G, _ = _osmnx_read(crossing, simplify=True)
    ours = read_osm(crossing)
    with pytest.raises(DataError, match="projection"):
        maps.from_osmnx(G, ours.buildings)
    a = maps.from_osmnx(G, ours.buildings, projection=ours.projection, spacing=10.0)
    b = maps.from_osmnx(G, _osmnx_read(crossing, simplify=True)[1], spacing=10.0)
    assert np.array_equal(_sorted_states(a), _sorted_states(b))


def test_walk_network_is_two_way_and_keeps_the_footway(crossing: Path) -> None:
    G, B = _osmnx_read(crossing, simplify=False)
    walk = osm_map_from_osmnx(G, B, network="walk").roads
    assert walk.n_edges == read_osm(crossing, network="walk").roads.n_edges and not walk.oneway.any()


def test_bad_input_is_one_clear_error(crossing: Path) -> None:
    import networkx as nx

    G, _ = _osmnx_read(crossing, simplify=True)
    with pytest.raises(DataError, match="networkx graph"):
        maps.from_osmnx({"not": "a graph"})
    bare = nx.MultiDiGraph()
    bare.add_edge(1, 2)
    with pytest.raises(DataError, match="crs"):
        maps.from_osmnx(bare)
    bare.graph["crs"] = "epsg:4326"
    with pytest.raises(DataError, match="x"):
        maps.from_osmnx(bare)
    with pytest.raises(DataError, match="network"):
        maps.from_osmnx(G, network="boat")
    footways = G.edge_subgraph([e for e in G.edges(keys=True) if G.edges[e].get("highway") == "footway"])
    with pytest.raises(DataError, match="no drive roads"):
        maps.from_osmnx(footways)
    with pytest.raises(DataError, match="not a coordinate reference system"):
        maps.from_osmnx(nx.MultiDiGraph(G, crs="no such crs"))


def test_osm_to_xml_for_osmnx(tmp_path: Path, crossing: Path) -> None:
    import osmium

    pbf = tmp_path / "crossing.osm.pbf"
    with osmium.SimpleWriter(str(pbf)) as writer:
        for obj in osmium.FileProcessor(str(crossing)):
            writer.add(obj)
    xml = osm_to_xml(pbf, tmp_path / "out" / "crossing.osm")
    G, B = _osmnx_read(xml, simplify=False)
    assert osm_map_from_osmnx(G, B).roads.n_edges == 5 and len(B) == 2  # the building node is not a way
    # a box around the east arm only: the ways touching it are kept whole
    box = (LON0 + 0.7 * DLON, LAT0 - 0.1 * DLAT, LON0 + 1.1 * DLON, LAT0 + 0.1 * DLAT)
    east, _ = _osmnx_read(osm_to_xml(pbf, tmp_path / "east.osm", box), simplify=False, buildings=False)
    assert osm_map_from_osmnx(east, None).roads.n_edges == 1
    with pytest.raises(DataError, match="not found"):
        osm_to_xml(tmp_path / "missing.osm.pbf", tmp_path / "x.osm")
    with pytest.raises(DataError, match="no complete highway"):
        osm_to_xml(pbf, tmp_path / "x.osm", (10.0, 10.0, 10.1, 10.1))
    assert not (tmp_path / "x.osm").exists()


def test_hand_made_graph_without_tags(crossing: Path) -> None:
    """A user's own graph: no highway tags (network=None), straight edges, an undirected ring."""
    import networkx as nx

    g = nx.Graph(crs="EPSG:4326")
    corners = [(-0.1, 51.5), (-0.098, 51.5), (-0.098, 51.5012), (-0.1, 51.5012)]
    for i, (x, y) in enumerate(corners):
        g.add_node(i, x=x, y=y)
    g.add_edges_from([(0, 1), (1, 2), (2, 3), (3, 0), (0, 2)])
    m = osm_map_from_osmnx(g, network=None)
    # corners 1 and 3 are bends (two edges, no way ids to tell them apart): 0-1-2, 2-3-0 and the diagonal
    assert m.roads.n_edges == 3 and not m.roads.oneway.any() and len(m.roads.junction_xy()) == 2
    assert sorted(len(geom) for geom in m.roads.edge_geometry) == [2, 3, 3]
    graph = maps.from_osmnx(g, network=None, spacing=10.0)
    assert graph.n_states == 2 * sum(max(1, round(np.linalg.norm(np.diff(geom, axis=0), axis=1).sum() / 10.0))
                                     for geom in m.roads.edge_geometry)
    assert not graph.bsd[:, [1, 3]].any()  # no buildings: no gaps


def test_to_networkx_goes_into_osmnx(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import geopandas as gpd
    import matplotlib.pyplot as plt

    g = synthetic_city(seed=2)
    G = to_networkx(g)
    assert G.is_multigraph() and G.graph["crs"] == "EPSG:4326"
    assert G.number_of_nodes() == g.n_states and G.number_of_edges() == g.n_edges
    node = G.nodes[5]
    assert node["x"] == pytest.approx(g.latlon[5, 1]) and node["y"] == pytest.approx(g.latlon[5, 0])
    assert node["bsd"] == "".join(map(str, g.bsd[5])) and node["heading"] == pytest.approx(g.heading[5])
    u, v = int(g.edge_sources()[0]), int(g.succ_indices[0])
    assert G.edges[u, v, 0]["length"] == pytest.approx(np.hypot(*(g.xy[v] - g.xy[u])), rel=0.01)
    ox.save_graphml(G, tmp_path / "map.graphml")
    H = ox.load_graphml(tmp_path / "map.graphml", node_dtypes={"heading": float})
    assert H.number_of_edges() == g.n_edges and H.nodes[5]["bsd"] == node["bsd"]
    assert H.nodes[5]["heading"] == pytest.approx(node["heading"])
    ox.save_graph_geopackage(G, tmp_path / "map.gpkg", directed=True)
    nodes = gpd.read_file(tmp_path / "map.gpkg", layer="nodes")
    edges = gpd.read_file(tmp_path / "map.gpkg", layer="edges")
    assert len(nodes) == g.n_states and len(edges) == g.n_edges and nodes.crs.to_epsg() == 4326
    ox.save_graph_geopackage(G, tmp_path / "undirected.gpkg")  # osmnx's default undirected export
    fig, ax = ox.plot_graph(G, show=False, close=False, node_size=2)
    assert len(ax.collections) >= 2  # edges and nodes drawn
    plt.close(fig)
    utm = to_networkx(g, crs="EPSG:32630")  # projected (the city sits at a nominal London origin)
    assert abs(utm.nodes[5]["x"] - utm.nodes[6]["x"]) < 1_000 and utm.graph["crs"] == "EPSG:32630"
    assert sorted(G.edges(keys=False)) == sorted(zip(g.edge_sources().tolist(), g.succ_indices.tolist()))


@pytest.mark.slow
@pytest.mark.parametrize(("extract", "bbox"), [
    ("manhattan_lower_financial_district.osm.pbf", (-74.0120, 40.7040, -74.0040, 40.7100)),
    ("london_fitzrovia_marylebone.osm.pbf", (-0.1420, 51.5195, -0.1330, 51.5250)),
    ("leeds_university_its.osm.pbf", (-1.5612, 53.8063, -1.5498, 53.8093)),
])
def test_real_extract_from_osmnx_matches_our_reader(tmp_path: Path, extract: str, bbox: tuple) -> None:
    """A bbox cut of a shared extract as OSM XML: osmnx's graph through from_osmnx against read_osm.

    Unsimplified: the same map state for state. Simplified (osmnx's default):
    roads are no longer cut where two ways meet end to end, and edges merging
    a road with a footway are kept whole, so a few states move; measured on
    these cuts: state counts within 0.5 %, BSD pattern histograms within a
    total-variation distance of 0.03, per-bit rates within 0.013.
    """
    xml = osm_to_xml(shared_path("osm", extract), tmp_path / "cut.osm", bbox)
    ours = read_osm(xml)
    a = build_location_graph(ours.roads, ours.buildings, spacing=10.0)
    assert a.n_states > 500
    G, B = _osmnx_read(xml, simplify=False)
    b = maps.from_osmnx(G, B, spacing=10.0)
    assert np.array_equal(_sorted_states(a), _sorted_states(b))
    Gs, _ = _osmnx_read(xml, simplify=True)
    c = maps.from_osmnx(Gs, B, spacing=10.0)
    assert abs(c.n_states - a.n_states) <= 0.03 * a.n_states
    ha, hc = pattern_histogram(a.bsd) / a.n_states, pattern_histogram(c.bsd) / c.n_states
    assert 0.5 * np.abs(ha - hc).sum() < 0.05
    assert np.abs(a.bsd.mean(axis=0) - c.bsd.mean(axis=0)).max() < 0.03
    assert len(osm_map_from_osmnx(Gs, B).roads.junction_xy()) == len(ours.roads.junction_xy())


@pytest.mark.slow
def test_real_extract_to_networkx_saves_and_plots(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import geopandas as gpd
    import matplotlib.pyplot as plt

    osm = read_osm(shared_path("osm", "leeds_university_its.osm.pbf"))
    g = build_location_graph(osm.roads, osm.buildings, spacing=10.0)
    G = to_networkx(g)
    ox.save_graphml(G, tmp_path / "leeds.graphml")
    assert ox.load_graphml(tmp_path / "leeds.graphml").number_of_nodes() == g.n_states
    ox.save_graph_geopackage(G, tmp_path / "leeds.gpkg")
    assert len(gpd.read_file(tmp_path / "leeds.gpkg", layer="nodes")) == g.n_states
    fig, _ = ox.plot_graph(G, show=False, close=False, save=True, filepath=tmp_path / "leeds.png", dpi=60)
    plt.close(fig)
    assert (tmp_path / "leeds.png").stat().st_size > 10_000
    local = to_networkx(g, crs=osm.projection.crs)  # our own metric frame: x/y equal the map's xy
    assert local.nodes[7]["x"] == pytest.approx(g.xy[7, 0], abs=1e-3)
    assert local.nodes[7]["y"] == pytest.approx(g.xy[7, 1], abs=1e-3)
