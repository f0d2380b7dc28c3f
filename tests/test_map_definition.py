"""Map-definition options: road classes, sidewalks, junction definitions, junction radius and gap-ray length."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _osm_city import write_city

from evaluation.cli import main as cli_main
from evaluation.dense.inputs import dense_map
from maps.bsd import compute_bsd
from maps.build import build_location_graph
from maps.definition import MapDefinition
from maps.errors import DataError
from maps.location_graph import BACK_JUNCTION, FRONT_JUNCTION, RIGHT_GAP
from maps.osm import read_osm
from maps.roads import Buildings, RoadNetwork


@pytest.fixture(scope="module")
def city(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_city(tmp_path_factory.mktemp("city") / "city.osm")


def _near(xy: np.ndarray, point: tuple[float, float], tol: float = 1.0) -> bool:
    return bool(np.any(np.hypot(*(np.asarray(xy) - point).T) < tol)) if len(xy) else False


def _net(points: list[tuple[float, float]], edges: list[tuple[int, int]], names: list[str]) -> RoadNetwork:
    node = np.asarray(points, dtype=float)
    geom = [node[[u, v]] for u, v in edges]
    return RoadNetwork(node_xy=node, edge_u=np.array([u for u, _ in edges]), edge_v=np.array([v for _, v in edges]),
                       edge_geometry=geom, oneway=np.zeros(len(edges), bool), edge_name=names)


# ------------------------------------------------------------------ junction definitions
def test_junction_definitions_on_a_hand_made_network() -> None:
    # 0 -- 1 -- 2 straight, "A" then "B" (a name change at 1); 2 is a T with an unnamed driveway 2-3 and "B" on 2-4;
    # 4 -- 5 turns by 90° between two ways of the same name
    pts = [(0, 0), (50, 0), (100, 0), (100, -20), (150, 0), (150, 50)]
    net = _net(pts, [(0, 1), (1, 2), (2, 3), (2, 4), (4, 5)], ["A", "B", "", "B", "B"])
    by = {d: set(np.flatnonzero(net.junction_mask(d))) for d in ("degree", "name", "degree+name", "degree+turn",
                                                                  "ways")}
    assert by["degree"] == {2}
    assert by["name"] == {1}  # the rename; node 2 joins only "B" and an unnamed way
    assert by["degree+name"] == {1, 2}
    assert by["degree+turn"] == {2, 4}  # 1 is straight (no turn), 4 turns by 90°
    assert by["ways"] == {1, 2, 4}
    assert np.allclose(net.junction_xy(definition="name"), [[50, 0]])
    assert len(net.junction_xy()) == 1  # default unchanged: degree >= 3


def test_turn_threshold() -> None:
    pts = [(0, 0), (50, 0), (100, 50 * np.tan(np.radians(8)))]  # an 8° bend at node 1
    net = _net(pts, [(0, 1), (1, 2)], ["A", "A"])
    assert not net.junction_mask("degree+turn", turn_deg=10.0)[1]
    assert net.junction_mask("degree+turn", turn_deg=5.0)[1]


def test_bad_junction_definition() -> None:
    net = _net([(0, 0), (1, 0)], [(0, 1)], ["A"])
    with pytest.raises(DataError, match="junction definition"):
        net.junction_mask("nearest")
    unnamed = RoadNetwork(net.node_xy, net.edge_u, net.edge_v, net.edge_geometry, net.oneway)
    with pytest.raises(DataError, match="no street names"):
        unnamed.junction_mask("name")
    with pytest.raises(DataError, match="edge_name"):
        RoadNetwork(net.node_xy, net.edge_u, net.edge_v, net.edge_geometry, net.oneway, edge_name=["A", "B"])


def test_osm_keeps_names_and_finds_the_name_change(city: Path) -> None:
    m = read_osm(city)
    assert "Upper Avenue" in m.roads.edge_name and "Zig Road" in m.roads.edge_name
    assert set(m.roads.edge_highway) == {"residential", "secondary"}
    deg = m.roads.junction_xy()
    name = m.roads.junction_xy(definition="name")
    centre = m.projection.to_xy(np.array([[40.70, -74.00]]))[0]  # the fixture's origin
    here = tuple(centre + (100.0, 250.0))
    assert _near(name, here) and not _near(deg, here)
    # the zig-zag joins are junctions only under degree+turn (about 41° turns)
    zig = tuple(centre + (340.0, 35.0))
    assert not _near(deg, zig) and _near(m.roads.junction_xy(definition="degree+turn"), zig)
    assert not _near(name, zig)  # same name on both ways


# ----------------------------------------------------------------------- road classes
def test_walk_network_includes_pedestrian_ways_and_sidewalks(city: Path) -> None:
    drive = read_osm(city)
    walk = read_osm(city, network="walk")
    assert "pedestrian" not in drive.roads.edge_highway and "footway" not in drive.roads.edge_highway
    assert {"pedestrian", "footway"} <= set(walk.roads.edge_highway)
    no_sidewalk = read_osm(city, network="walk", sidewalks=False)
    assert "pedestrian" in no_sidewalk.roads.edge_highway and "footway" not in no_sidewalk.roads.edge_highway
    assert no_sidewalk.selection == "network=walk sidewalks=False"


def test_extra_highways_add_pedestrian_ways_to_the_driving_map(city: Path) -> None:
    drive = read_osm(city)
    plus = read_osm(city, extra_highways=("pedestrian",))
    assert plus.roads.n_edges == drive.roads.n_edges + 3  # the plaza, and the two avenues cut where it joins
    e = list(plus.roads.edge_highway).index("pedestrian")
    assert not plus.roads.oneway[e]
    assert plus.selection == "network=drive extra_highways=pedestrian"
    # the plaza's ends join Avenue 0 and Avenue 1 mid-block: two new T-junctions
    assert len(plus.roads.junction_xy()) == len(drive.roads.junction_xy()) + 2
    with pytest.raises(DataError, match="extra_highways"):
        read_osm(city, extra_highways=("pedestrian; drop",))


# ------------------------------------------------------------ junction radius, gap rays
def test_junction_radius_and_long_junction_search() -> None:
    xy = np.zeros((3, 2))
    heading = np.zeros(3)
    junctions = np.array([[0.0, 33.0], [0.0, -80.0]])
    bits, raw = compute_bsd(xy, heading, junctions, Buildings([]))
    assert bits[0, FRONT_JUNCTION] == 0 and bits[0, BACK_JUNCTION] == 0
    assert raw["dist_front_junction_m"][0] == pytest.approx(33.0)
    assert raw["dist_back_junction_m"][0] == pytest.approx(80.0)  # kept beyond the radius, up to 100 m
    bits35, raw35 = compute_bsd(xy, heading, junctions, Buildings([]), junction_radius_m=35.0)
    assert bits35[0, FRONT_JUNCTION] == 1 and bits35[0, BACK_JUNCTION] == 0
    assert np.allclose(raw35["dist_front_junction_m"], raw["dist_front_junction_m"])
    _, short = compute_bsd(xy, heading, junctions, Buildings([]), junction_search_m=50.0)
    assert np.isnan(short["dist_back_junction_m"][0])
    with pytest.raises(DataError, match="junction_search_m"):
        compute_bsd(xy, heading, junctions, Buildings([]), junction_radius_m=40.0, junction_search_m=35.0)
    with pytest.raises(DataError, match="junction_radius_m"):
        compute_bsd(xy, heading, junctions, Buildings([]), junction_radius_m=-1.0)


def test_gap_ray_length_changes_the_gap_bit() -> None:
    # a long wall 32 m to the right of a state heading north: 30 m rays all miss it (open space, no gap);
    # 35 m rays hit it about the perpendicular and leave free runs towards both quadrant edges (a gap)
    wall = Buildings([np.array([[32.0, -200.0], [33.0, -200.0], [33.0, 200.0], [32.0, 200.0]])])
    xy, heading = np.zeros((1, 2)), np.zeros(1)
    bits30, raw30 = compute_bsd(xy, heading, np.zeros((0, 2)), wall)
    bits35, raw35 = compute_bsd(xy, heading, np.zeros((0, 2)), wall, ray_length_m=35.0)
    assert bits30[0, RIGHT_GAP] == 0 and raw30["gap_run_max_right"][0] == 46
    assert bits35[0, RIGHT_GAP] == 1 and 3 <= raw35["gap_run_max_right"][0] < 44


# -------------------------------------------------------------------- threading through
def test_build_options_are_recorded_and_change_the_bits(city: Path) -> None:
    m = read_osm(city)
    old = build_location_graph(m.roads, m.buildings, spacing=5.0)
    new = build_location_graph(m.roads, m.buildings, spacing=5.0, junctions="degree+turn", junction_radius_m=35.0)
    assert "junctions=degree+turn junction_turn_deg=10" in new.source and "junction_radius_m=35" in new.source
    assert "junctions" not in old.source
    assert np.array_equal(old.bsd[:, [1, 3]], new.bsd[:, [1, 3]])  # gap bits untouched
    assert new.bsd[:, 0].sum() > old.bsd[:, 0].sum()


def test_dense_map_cache_key_holds_the_options(city: Path, tmp_path: Path) -> None:
    m = read_osm(city)
    latlon = m.roads.to_latlon(np.concatenate(m.roads.edge_geometry))
    a = dense_map(latlon, city, MapDefinition(spacing_m=4.0), cache_dir=tmp_path, progress=False)
    b = dense_map(latlon, city, MapDefinition(spacing_m=4.0, junctions="degree+turn", ray_length_m=35.0),
                  cache_dir=tmp_path, progress=False)
    c = dense_map(latlon, city, MapDefinition(spacing_m=4.0, extra_highways=("pedestrian",)), cache_dir=tmp_path,
                  progress=False)
    assert len({a.cache_file, b.cache_file, c.cache_file}) == 3
    assert "junctions=degree+turn" in b.graph.source and "ray_length_m=35" in b.graph.source
    assert "extra_highways=pedestrian" in c.graph.source and c.graph.n_states > a.graph.n_states
    again = dense_map(latlon, city, MapDefinition(spacing_m=4.0, junctions="degree+turn", ray_length_m=35.0),
                      cache_dir=tmp_path, progress=False)
    assert again.cache_file == b.cache_file and again.seconds_to_build == 0.0
    assert np.array_equal(again.graph.bsd, b.graph.bsd)
    key = json.loads(b.cache_file.with_suffix(".json").read_text())["key"]
    assert key[-1]["junctions"] == "degree+turn" and key[-1]["ray_length_m"] == 35.0


def test_cli_exposes_the_options(city: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "m.npz"
    rc = cli_main(["build-map", "--osm", str(city), "--out", str(out), "--quiet", "--junctions", "name",
                   "--extra-highways", "pedestrian", "--junction-radius", "35"])
    assert rc == 0 and out.is_file()
    text = capsys.readouterr().out
    assert "junctions (name)" in text
    for bad in (["--junction-radius", "0"], ["--junction-turn", "200"], ["--junctions", "nearest"],
                ["--extra-highways", "a b"]):
        try:
            rc = cli_main(["build-map", "--osm", str(city), "--out", str(tmp_path / "x.npz"), "--quiet", *bad])
        except SystemExit as exc:  # argparse rejects an unknown choice itself
            rc = int(exc.code)
        assert rc == 2, bad
        assert not (tmp_path / "x.npz").exists()
