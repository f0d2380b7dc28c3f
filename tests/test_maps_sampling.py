"""Sampling states along roads and building the location graph."""

from __future__ import annotations

import numpy as np
import pytest

from maps.build import build_location_graph
from maps.errors import DataError
from maps.location_graph import LocationGraph
from maps.roads import Buildings, RoadNetwork
from maps.sampling import sample_locations


def _cross(oneway: tuple[bool, ...] = (False,) * 4, arm: float = 100.0) -> RoadNetwork:
    """A + junction at the origin: arms to the east, north, west and south (edges 0..3)."""
    node = np.array([[0, 0], [arm, 0], [0, arm], [-arm, 0], [0, -arm]], dtype=float)
    ev = np.array([1, 2, 3, 4])
    return RoadNetwork(node_xy=node, edge_u=np.zeros(4, dtype=int), edge_v=ev,
                       edge_geometry=[np.array([node[0], node[v]]) for v in ev], oneway=np.array(oneway))


def _states_of(st, edge: int, direction: int) -> np.ndarray:
    return np.flatnonzero((st.edge_id == edge) & (st.direction == direction))


def test_locations_at_piece_centres() -> None:
    st = sample_locations(_cross(), spacing=10.0)
    assert st.n_states == 4 * 10 * 2
    east = _states_of(st, 0, 1)
    assert np.allclose(st.xy[east, 0], np.arange(5, 100, 10)) and np.allclose(st.xy[east, 1], 0)
    assert np.allclose(st.heading[east], 90.0)
    assert np.allclose(st.heading[_states_of(st, 0, -1)], 270.0)
    assert np.allclose(st.heading[_states_of(st, 1, 1)], 0.0)
    assert np.allclose(st.offset_m[east], np.arange(5, 100, 10))
    # k = max(1, round(L / spacing)) pieces: 100 m at 30 m spacing -> 3 locations per direction
    assert sample_locations(_cross(), spacing=30.0).n_states == 4 * 3 * 2
    assert sample_locations(_cross(), spacing=500.0).n_states == 4 * 1 * 2


def test_successors_through_junction_without_uturn() -> None:
    st = sample_locations(_cross(), spacing=10.0)
    west_in = _states_of(st, 0, -1)  # travelling west on the east arm, towards the junction
    last = west_in[-1]
    assert np.allclose(st.xy[last], [5, 0])
    succ = st.succ_indices[st.succ_indptr[last] : st.succ_indptr[last + 1]]
    firsts = {int(_states_of(st, e, 1)[0]) for e in (1, 2, 3)}
    assert set(succ.tolist()) == firsts  # north, west, south; not back east
    # along the segment: exactly the next location
    assert st.succ_indices[st.succ_indptr[west_in[0]] : st.succ_indptr[west_in[0] + 1]].tolist() == [west_in[1]]


def test_uturn_option_and_dead_ends() -> None:
    st = sample_locations(_cross(), spacing=10.0, allow_uturns=True)
    last = _states_of(st, 0, -1)[-1]
    assert int(_states_of(st, 0, 1)[0]) in st.succ_indices[st.succ_indptr[last] : st.succ_indptr[last + 1]]
    # dead end at the east end: U-turn by default, none when disabled
    for flag, want in ((True, 1), (False, 0)):
        st = sample_locations(_cross(), spacing=10.0, uturn_at_dead_ends=flag)
        end = _states_of(st, 0, 1)[-1]
        succ = st.succ_indices[st.succ_indptr[end] : st.succ_indptr[end + 1]]
        assert len(succ) == want
        if want:
            assert succ[0] == _states_of(st, 0, -1)[0]


def test_one_way_streets() -> None:
    # east arm one-way outwards (u=centre -> v=east end)
    st = sample_locations(_cross(oneway=(True, False, False, False)), spacing=10.0)
    assert len(_states_of(st, 0, -1)) == 0
    assert st.n_states == 10 + 3 * 20
    # arriving from the north at the centre you may turn east (with the one-way) ...
    last_south = _states_of(st, 1, -1)[-1]
    succ = set(st.succ_indices[st.succ_indptr[last_south] : st.succ_indptr[last_south + 1]].tolist())
    assert int(_states_of(st, 0, 1)[0]) in succ
    # ... and the one-way's far end is a sink (no way back against the traffic)
    end = _states_of(st, 0, 1)[-1]
    assert st.succ_indptr[end + 1] == st.succ_indptr[end]


def test_polyline_headings_and_stable_ids() -> None:
    geom = np.array([[0, 0], [50, 0], [50, 50]], dtype=float)  # east then north
    rn = RoadNetwork(node_xy=geom[[0, 2]], edge_u=np.array([0]), edge_v=np.array([1]), edge_geometry=[geom],
                     oneway=np.array([False]))
    st = sample_locations(rn, spacing=10.0)
    fwd = _states_of(st, 0, 1)
    assert np.allclose(st.heading[fwd[:5]], 90.0) and np.allclose(st.heading[fwd[5:]], 0.0)
    assert np.allclose(st.xy[fwd[5]], [50, 5])
    again = sample_locations(rn, spacing=10.0)
    assert np.array_equal(again.xy, st.xy) and np.array_equal(again.succ_indices, st.succ_indices)


def test_bad_spacing_and_empty_network() -> None:
    for s in (0.0, -1.0, float("nan")):
        with pytest.raises(DataError, match="spacing"):
            sample_locations(_cross(), spacing=s)
    empty = RoadNetwork(node_xy=np.zeros((0, 2)), edge_u=np.zeros(0, int), edge_v=np.zeros(0, int),
                        edge_geometry=[], oneway=np.zeros(0, bool))
    with pytest.raises(DataError, match="no road"):
        sample_locations(empty)


def test_build_location_graph_round_trip(tmp_path) -> None:
    rn = _cross()
    rn = RoadNetwork(rn.node_xy, rn.edge_u, rn.edge_v, rn.edge_geometry, rn.oneway,
                     to_latlon=lambda xy: np.column_stack([51.5 + xy[:, 1] / 111e3, -0.1 + xy[:, 0] / 70e3]),
                     name="cross")
    b = Buildings([np.array([[-30, 5], [-6, 5], [-6, 30], [-30, 30]], float)])
    g = build_location_graph(rn, b, spacing=10.0, radius=30.0, source="test")
    assert g.n_states == 80 and g.name == "cross" and g.latlon is not None
    east = np.flatnonzero((g.raw["edge_id"] == 0) & (g.raw["direction"] == -1))
    # travelling west 5 m from the junction: junction ahead, and 25 m: also ahead (<= 30)
    assert g.bsd[east[-1], 0] == 1 and g.bsd[east[-3], 0] == 1 and g.bsd[east[-4], 0] == 0
    path = tmp_path / "cross.npz"
    g.save(path)
    h = LocationGraph.load(path)
    assert np.array_equal(h.bsd, g.bsd) and np.array_equal(h.succ_indices, g.succ_indices)
    assert np.allclose(h.latlon, g.latlon)
    assert np.array_equal(np.isnan(h.raw["dist_front_junction_m"]), np.isnan(g.raw["dist_front_junction_m"]))


def test_turn_patterns_at_the_junction() -> None:
    """maps.turns on a sampled crossing: from westbound, north is a right turn, south a left, west straight on."""
    from maps.turns import LEFT, NO_TURN, RIGHT, edge_turns

    st = sample_locations(_cross(), spacing=10.0)
    last = _states_of(st, 0, -1)[-1]
    succ = st.succ_indices[st.succ_indptr[last] : st.succ_indptr[last + 1]]
    codes = edge_turns(st.heading, np.full(len(succ), last), succ, "lr")
    want = {int(_states_of(st, 1, 1)[0]): RIGHT, int(_states_of(st, 2, 1)[0]): NO_TURN,
            int(_states_of(st, 3, 1)[0]): LEFT}
    assert {int(s): int(c) for s, c in zip(succ, codes)} == want
    assert edge_turns(st.heading, np.full(len(succ), last), succ, "binary").tolist() == \
        [int(want[int(s)] != NO_TURN) for s in succ]
    # along a straight segment: never a turn
    src = np.flatnonzero(np.diff(st.succ_indptr) == 1)
    assert not edge_turns(st.heading, src, st.succ_indices[st.succ_indptr[src]], "binary", 60.0)[:5].any()


def test_polylines_as_list_or_one_array_give_the_same_states() -> None:
    from maps.sampling import count_states
    from maps.synthetic import CityParams, synthetic_roads

    roads = synthetic_roads(CityParams(blocks_x=5, blocks_y=4), np.random.default_rng(3))
    assert isinstance(roads.edge_geometry, np.ndarray) and roads.edge_geometry.shape[1:] == (3, 2)
    as_list = RoadNetwork(node_xy=roads.node_xy, edge_u=roads.edge_u, edge_v=roads.edge_v,
                          edge_geometry=[g.copy() for g in roads.edge_geometry], oneway=roads.oneway)
    for spacing in (10.0, 1.5):
        a, b = sample_locations(roads, spacing), sample_locations(as_list, spacing)
        for field in ("xy", "heading", "succ_indptr", "succ_indices", "edge_id", "offset_m", "direction"):
            assert np.array_equal(getattr(a, field), getattr(b, field)), field
        assert count_states(roads, spacing) == a.n_states


def test_count_states_matches_sampling_on_degenerate_polylines() -> None:
    from maps.sampling import count_states

    # repeated points (zero-length pieces), a zero-length road and a one-way road
    geom = [np.array([[0, 0], [0, 0], [30, 0], [30, 0], [30, 40]], float), np.array([[30, 40], [30, 40]], float),
            np.array([[30, 40], [0, 0]], float)]
    roads = RoadNetwork(node_xy=np.array([[0, 0], [30, 40]], float), edge_u=np.array([0, 1, 1]),
                        edge_v=np.array([1, 1, 0]), edge_geometry=geom, oneway=np.array([False, False, True]))
    st = sample_locations(roads, spacing=7.0)
    assert count_states(roads, 7.0) == st.n_states == 2 * 10 + 2 * 1 + 7
    first = _states_of(st, 0, 1)
    assert np.allclose(st.heading[first[:4]], 90.0) and np.allclose(st.heading[first[-5:]], 0.0)
    assert np.allclose(st.heading[_states_of(st, 1, 1)], 0.0)  # no direction on a zero-length road
    with pytest.raises(DataError, match="spacing"):
        count_states(roads, 0.0)
