"""The synthetic city: deterministic, city-like, and the demo runs end to end on it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evaluation.cli import main
from maps.errors import DataError
from maps.synthetic import CityParams, synthetic_buildings, synthetic_city, synthetic_roads


@pytest.fixture(scope="module")
def city():
    return synthetic_city(seed=3)


def test_same_seed_same_city(city):
    again = synthetic_city(seed=3)
    assert np.array_equal(city.bsd, again.bsd) and np.array_equal(city.succ_indices, again.succ_indices)
    other = synthetic_city(seed=4)
    assert other.n_states != city.n_states or not np.allclose(other.xy, city.xy)


def test_city_has_one_way_and_two_way_streets_junctions_and_gaps():
    rng = np.random.default_rng(0)
    params = CityParams()
    roads = synthetic_roads(params, rng)
    assert 0 < roads.oneway.sum() < roads.n_edges
    degree = roads.node_degree()
    assert (degree >= 3).sum() >= 10 and (degree == 4).any()
    buildings = synthetic_buildings(roads, params, rng)
    assert len(buildings) > 4 * roads.n_edges


def test_city_graph_is_a_usable_state_space(city):
    assert 500 < city.n_states < 3000
    assert city.positions_known
    # every BSD bit takes both values, and most of the 16 patterns occur
    assert np.all((city.bsd.mean(axis=0) > 0.05) & (city.bsd.mean(axis=0) < 0.95))
    assert len(np.unique(city.bsd @ np.array([8, 4, 2, 1]))) >= 12
    # junctions branch: some states have several successors; successors are close by
    assert (city.out_degree() >= 2).sum() > 20
    src = city.edge_sources()
    step = np.linalg.norm(city.xy[city.succ_indices] - city.xy[src], axis=1)
    assert np.median(step) == pytest.approx(10.0, rel=0.35) and step.max() < 40


def test_bad_spacing():
    with pytest.raises(DataError, match="spacing"):
        synthetic_city(spacing=0)


def test_demo_writes_map_numbers_and_plots(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--routes", "20", "--length", "25", "--alpha", "1.0",
                 "--methods", "hamming"]) == 0
    payload = json.loads((out / "demo.json").read_text())
    curve = payload["results"]["hamming"]["top1"]
    assert len(curve) == 25 and curve[-1] >= 0.9  # perfect bits and turns localise nearly every route
    assert curve[0] < curve[-1]
    for name in ("map.npz", "map.png", "demo.png"):
        assert (out / name).stat().st_size > 1000
    assert "hamming" in capsys.readouterr().out


# ------------------------------------------------------------------ identical to the per-street generator
#: raw arrays left out of the comparison with the old generator: the junction search now reaches 100 m (was 90 m),
#: so distances between 90 and 100 m are kept where they were NaN; the bits do not depend on them
NEWER_RAW = ("dist_back_junction_m", "dist_front_junction_m")


def city_digest(g) -> str:
    """SHA-256 of every array of a graph: integers exactly, floats rounded to 1e-6 (robust to libm's last bit)."""
    import hashlib

    h = hashlib.sha256()
    raw = {k: v for k, v in dict(g.raw).items() if k not in NEWER_RAW}
    arrays = {"succ_indptr": g.succ_indptr.astype(np.int64), "succ_indices": g.succ_indices.astype(np.int64),
              "bsd": g.bsd.astype(np.uint8), "xy": g.xy, "heading": g.heading, "latlon": g.latlon, **raw}
    for key in sorted(arrays):
        a = np.asarray(arrays[key])
        if a.dtype.kind == "f":
            a = np.nan_to_num(np.round(a, 6), nan=-1e300) + 0.0  # + 0.0: no negative zeros
        h.update(key.encode())
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(g.source.encode())
    return h.hexdigest()


# Computed with the per-street / per-candidate-networkx generator this module had before the vectorised one
# (commit e431c45, `city_digest` above applied to its synthetic_city): the new code must reproduce it.
EXPECTED_DIGESTS = {
    "seed3": ("c24c158fdd14d35962a3da7950906a015f1a558be271c3f607af35b274ddb7ef", dict(seed=3)),
    "seed7-2m": ("0a46c886941bec279f6d5e8c8451e26ac6c6104cfd5c0939c1abb78a33492428", dict(seed=7, spacing=2.0)),
    "seed4-odd": ("f8df4e0ccc9d1af373cee3a76222ad348d2b3f54305bc8a96a018ba87219e915", dict(seed=4, params=CityParams(blocks_x=9, blocks_y=3, drop_street=0.4, oneway=0.6,
                                                           gap_prob=0.7), spacing=5.0, radius=25.0)),
}


@pytest.mark.parametrize("case", sorted(EXPECTED_DIGESTS))
def test_city_identical_to_the_per_street_generator(case):
    expected, kwargs = EXPECTED_DIGESTS[case]
    assert city_digest(synthetic_city(**kwargs)) == expected


def _per_building_reference(roads, params, rng):
    """The buildings as the generator drew them before: one street side at a time, one building at a time."""
    polys = []
    for a, b in zip(roads.edge_u, roads.edge_v):
        p, q = roads.node_xy[a], roads.node_xy[b]
        d = q - p
        length = float(np.linalg.norm(d))
        t = d / length
        for side in (1.0, -1.0):
            normal = np.array([t[1], -t[0]]) * side
            s, clear = params.setback_m + 4.0, params.setback_m + 4.0
            while True:
                w = rng.uniform(*params.frontage_m)
                if s + w > length - clear:
                    break
                lo = p + t * s + normal * params.setback_m
                hi = p + t * (s + w) + normal * params.setback_m
                polys.append(np.vstack([lo, hi, hi + normal * params.depth_m, lo + normal * params.depth_m]))
                s += w + (rng.uniform(*params.gap_m) if rng.random() < params.gap_prob else 0.0)
    return np.array(polys)


@pytest.mark.parametrize("gap_prob", [0.0, 0.3, 1.0])
def test_buildings_and_generator_state_as_drawn_one_by_one(gap_prob):
    params = CityParams(blocks_x=7, blocks_y=4, gap_prob=gap_prob)
    roads = synthetic_roads(params, np.random.default_rng(5))
    rng_new, rng_ref = np.random.default_rng(9), np.random.default_rng(9)
    new = synthetic_buildings(roads, params, rng_new).polygons
    ref = _per_building_reference(roads, params, rng_ref)
    assert new.shape == ref.shape and np.array_equal(new, ref)
    assert rng_new.random() == rng_ref.random()  # the generator is left where the per-building loop left it


def _remove_sequentially(n_nodes, u, v, candidates):
    """The street-removal rule as stated: visit candidates in order, remove each unless the graph disconnects."""
    import networkx as nx

    alive = np.ones(len(u), dtype=bool)
    for e in candidates:
        g = nx.Graph()
        g.add_nodes_from(range(n_nodes))
        g.add_edges_from((u[i], v[i]) for i in range(len(u)) if alive[i] and i != e)
        if nx.is_connected(g):
            alive[e] = False
    return alive


@pytest.mark.parametrize("seed", range(6))
def test_union_find_street_removal_equals_the_sequential_rule(seed):
    from maps._synthetic_kernel import removable_streets

    rng = np.random.default_rng(seed)
    n = 30
    # a random connected multigraph: a random spanning tree plus extra edges (parallel edges and cycles)
    tree_u = np.arange(1, n)
    tree_v = np.array([rng.integers(i) for i in range(1, n)])
    extra = rng.integers(0, n, (40, 2))
    extra = extra[extra[:, 0] != extra[:, 1]]
    u = np.concatenate([tree_u, extra[:, 0]]).astype(np.int64)
    v = np.concatenate([tree_v, extra[:, 1]]).astype(np.int64)
    candidates = rng.permutation(len(u))[: int(0.7 * len(u))].astype(np.int64)
    alive = np.ones(len(u), dtype=bool)
    alive[candidates[removable_streets(n, u, v, candidates)]] = False
    assert np.array_equal(alive, _remove_sequentially(n, u, v, candidates))
    assert 0 < (~alive).sum() < len(candidates)


def test_params_for_states_gives_cities_of_about_that_size():
    from maps.sampling import count_states
    from maps.synthetic import expected_states, params_for_states

    for n, spacing in ((5_000, 10.0), (20_000, 2.0)):
        params = params_for_states(n, spacing)
        roads = synthetic_roads(params, np.random.default_rng(0))
        assert abs(count_states(roads, spacing) / n - 1) < 0.1
        assert abs(expected_states(params, spacing) / n - 1) < 0.1
    with pytest.raises(DataError, match="n_states"):
        params_for_states(0)
    with pytest.raises(DataError, match="frontage_m"):
        synthetic_city(params=CityParams(frontage_m=(0.0, 10.0)))
