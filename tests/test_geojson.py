"""GeoJSON outputs and the base map: RFC 7946 files that geopandas/shapely read back as written."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from maps.basemap import Basemap, graph_polylines
from maps.errors import DataError
from maps.geodesy import degree_scale
from maps.geojson import bsd_pattern, map_collection, polygon, state_features, track_collection, write_geojson
from maps.synthetic import CityParams, synthetic_buildings, synthetic_city, synthetic_roads


@pytest.fixture(scope="module")
def city():
    rng = np.random.default_rng(3)
    roads = synthetic_roads(CityParams(), rng)
    buildings = synthetic_buildings(roads, CityParams(), rng)
    return synthetic_city(seed=3), roads, buildings


def _read(path: Path):
    import geopandas as gpd

    return gpd.read_file(path)


def test_states_are_points_with_heading_and_pattern(city) -> None:
    graph, _, _ = city
    feats = state_features(graph, states=[0, 7])
    assert [f["properties"]["state"] for f in feats] == [0, 7]
    lon, lat = feats[1]["geometry"]["coordinates"]
    assert (lat, lon) == pytest.approx(tuple(graph.latlon[7]), abs=1e-7)  # RFC 7946: [lon, lat]
    props = feats[1]["properties"]
    assert props["bsd"] == bsd_pattern(graph.bsd[7]) and props["heading"] == pytest.approx(graph.heading[7], abs=0.01)
    assert [props[k] for k in ("front_junction", "right_gap", "back_junction", "left_gap")] == graph.bsd[7].tolist()


def test_map_file_opens_in_geopandas(tmp_path: Path, city) -> None:
    import shapely

    graph, roads, buildings = city
    base = Basemap.from_roads(roads, buildings)
    target = tmp_path / "out" / "map.geojson"
    write_geojson(target, map_collection(graph, base))
    raw = json.loads(target.read_text())
    assert raw["type"] == "FeatureCollection" and "crs" not in raw
    gdf = _read(target)
    assert gdf.crs.to_epsg() == 4326
    counts = gdf["kind"].value_counts().to_dict()
    assert counts == {"state": graph.n_states, "road": roads.n_edges, "building": len(buildings)}
    states = gdf[gdf["kind"] == "state"]
    assert np.allclose(np.column_stack([states.geometry.y, states.geometry.x]), graph.latlon, atol=1e-7)
    assert states["bsd"].str.fullmatch("[01]{4}").all()
    for f in raw["features"]:
        geom = shapely.geometry.shape(f["geometry"])
        assert geom.is_valid
        if f["properties"]["kind"] == "building":
            assert geom.exterior.is_ccw and geom.exterior.is_closed  # right-hand rule
    # the roads' end points are the synthetic junction/dead-end nodes
    ends = np.array([f["geometry"]["coordinates"][0] for f in raw["features"] if f["properties"]["kind"] == "road"])
    assert np.allclose(np.sort(ends[:, 1]), np.sort(roads.to_latlon(roads.node_xy[roads.edge_u])[:, 0]), atol=1e-7)


def test_polygon_orientation_and_closing() -> None:
    cw = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])  # lat/lon: north, then east = clockwise
    ring = np.array(polygon(cw)["coordinates"][0])
    assert np.array_equal(ring[0], ring[-1]) and len(ring) == 5
    area2 = np.sum(ring[:-1, 0] * ring[1:, 1] - ring[1:, 0] * ring[:-1, 1])
    assert area2 > 0  # counter-clockwise in lon/lat


def test_roads_derived_from_the_graph_cover_every_link(city) -> None:
    graph = city[0]
    lines = graph_polylines(graph)
    assert all(len(line) >= 2 for line in lines)
    # every successor link between two locations is exactly one piece of one polyline
    scale = degree_scale(float(np.mean(graph.latlon[:, 0])))
    keys = [tuple(k) for k in np.round(graph.latlon * scale / 0.05).astype(np.int64).tolist()]
    loc = {k: i for i, k in enumerate(sorted(set(keys)))}
    ids = np.array([loc[k] for k in keys])
    assert len(loc) < 0.6 * graph.n_states  # most locations hold two states (both directions)
    src, dst = ids[graph.edge_sources()], ids[graph.succ_indices]
    links = {(min(a, b), max(a, b)) for a, b in zip(src.tolist(), dst.tolist()) if a != b}
    pieces = sum(len(line) - 1 for line in lines)
    assert pieces == len(links)
    assert len(lines) < len(links) / 3  # merged into polylines, not one line per link
    base = Basemap.from_graph(graph)
    assert base.roads_from == "graph" and not base.buildings


def test_basemap_crop_and_simplify(city) -> None:
    import shapely

    _, roads, buildings = city
    base = Basemap.from_roads(roads, buildings)
    w, s, e, n = base.bounds()
    half = base.cropped((w, s, (w + e) / 2, (s + n) / 2))
    assert 0 < len(half.roads) < len(base.roads) and 0 < len(half.buildings) < len(base.buildings)
    dense = Basemap(roads=[np.column_stack([np.full(50, 51.5), np.linspace(-0.1, -0.099, 50)])])
    simple = dense.simplified(0.5)
    assert len(simple.roads[0]) == 2  # a straight line needs two points
    wiggly = base.simplified(1.0)
    scale = degree_scale(51.5)
    for a, b in zip(base.roads, wiggly.roads):
        assert shapely.hausdorff_distance(shapely.LineString(a * scale), shapely.LineString(b * scale)) <= 1.0 + 1e-6
    with pytest.raises(DataError, match="lat/lon"):
        Basemap(roads=[np.zeros((1, 2))])


def test_track_file_with_errors_and_posterior(tmp_path: Path) -> None:
    truth = np.column_stack([np.linspace(51.5, 51.501, 6), np.full(6, -0.1)])
    est = truth + np.array([0.0001, 0.0])
    est[0] = np.nan  # no estimate before the first observation is absorbed
    err = np.array([np.nan, 11.1, 11.1, 11.1, 11.1, 11.1])
    post = {3: (truth[2:5], np.array([0.2, 0.7, 0.1]))}
    fc = track_collection(est, truth_latlon=truth, error_m=err, posterior=post, time_s=np.arange(6.0), name="r0")
    target = tmp_path / "track.geojson"
    write_geojson(target, fc)
    gdf = _read(target)
    kinds = gdf["kind"].value_counts().to_dict()
    assert kinds == {"truth": 1, "estimate": 1, "estimate_point": 5, "posterior": 3}
    pts = gdf[gdf["kind"] == "estimate_point"].sort_values("step")
    assert pts["step"].tolist() == [1, 2, 3, 4, 5] and pts["error_m"].tolist() == pytest.approx([11.1] * 5)
    posterior = gdf[gdf["kind"] == "posterior"]
    assert posterior["weight"].sum() == pytest.approx(1.0) and set(posterior["step"]) == {3}
    line = gdf[gdf["kind"] == "truth"].geometry.iloc[0]
    assert np.allclose(np.asarray(line.coords)[:, ::-1], truth, atol=1e-7)
    raw = json.loads(target.read_text())
    first = next(f for f in raw["features"] if f["properties"]["kind"] == "estimate_point")
    assert first["properties"]["step"] == 1 and first["properties"]["truth_lat"] == pytest.approx(truth[1, 0])


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"estimate_latlon": np.zeros((3, 3))}, "estimate_latlon"),
    ({"estimate_latlon": np.zeros((3, 2)), "truth_latlon": np.zeros((2, 2))}, "truth_latlon"),
    ({"estimate_latlon": np.array([[91.0, 0.0]])}, "latitude"),
    ({"estimate_latlon": np.zeros((3, 2)), "error_m": np.zeros(2)}, "error_m"),
    ({"estimate_latlon": np.zeros((3, 2)), "posterior": {5: (np.zeros((1, 2)), np.ones(1))}}, "posterior step 5"),
    ({"estimate_latlon": np.zeros((3, 2)), "posterior": {1: (np.zeros((2, 2)), np.ones(1))}}, "weight"),
])
def test_track_bad_input(kwargs: dict, message: str) -> None:
    with pytest.raises(DataError, match=message):
        track_collection(**kwargs)


def test_write_refuses_non_collections_and_nan(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="FeatureCollection"):
        write_geojson(tmp_path / "x.geojson", {"type": "Feature"})
    with pytest.raises(ValueError):
        write_geojson(tmp_path / "x.geojson", {"type": "FeatureCollection", "features": [float("nan")]})
    assert not (tmp_path / "x.geojson").exists()  # atomic: nothing half-written


def test_graph_without_latlon_is_refused() -> None:
    from maps.location_graph import LocationGraph, csr_from_lists

    indptr, indices = csr_from_lists([[1], [0]])
    g = LocationGraph(xy=np.zeros((2, 2)), heading=np.zeros(2), succ_indptr=indptr, succ_indices=indices,
                      bsd=np.zeros((2, 4)))
    with pytest.raises(DataError, match="lat/lon"):
        state_features(g)
    with pytest.raises(DataError, match="lat/lon"):
        Basemap.from_graph(g)
