"""A procedural city the project generates itself.

Junctions on a jittered grid (irregular blocks), a share of the streets
removed and a share made one-way, buildings lining each street with random
frontages and random gaps. The same :mod:`maps.sampling` / :mod:`maps.bsd`
pipeline as for OpenStreetMap then turns it into a
:class:`~maps.location_graph.LocationGraph`. It is the embedded default of
``mapfilter demo`` and the fixture of the fast tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maps._synthetic_kernel import place_buildings, removable_streets
from maps.errors import DataError
from maps.location_graph import LocationGraph
from maps.memory import build_nbytes, check_fits
from maps.osm import LocalProjection
from maps.roads import Buildings, RoadNetwork

# The city is placed at a nominal origin so that lat/lon-based code (haversine scoring) runs on it too.
NOMINAL_ORIGIN = LocalProjection(lat0=51.5, lon0=-0.13)


@dataclass(frozen=True)
class CityParams:
    """Parameters of the synthetic city.

    Attributes
    ----------
    blocks_x, blocks_y
        Grid size in blocks (junctions are ``(blocks_x + 1) × (blocks_y + 1)``).
    block_m
        Range of block sides in metres (each grid row and column draws its own).
    jitter_m
        Standard deviation of the junction positions around the grid.
    drop_street
        Probability that a street segment is removed (kept if that would disconnect the city).
    oneway
        Probability that a street is one-way.
    setback_m
        Distance from the street centreline to the building fronts.
    depth_m
        Building depth.
    frontage_m
        Range of building frontages.
    gap_prob, gap_m
        Probability that a building is followed by a gap, and the gap width range.
    """

    blocks_x: int = 6
    blocks_y: int = 5
    block_m: tuple[float, float] = (45.0, 130.0)
    jitter_m: float = 9.0
    drop_street: float = 0.12
    oneway: float = 0.3
    setback_m: float = 7.0
    depth_m: float = 14.0
    frontage_m: tuple[float, float] = (8.0, 30.0)
    gap_prob: float = 0.3
    gap_m: tuple[float, float] = (6.0, 16.0)


def _grid_streets(nx_: int, ny_: int) -> tuple[np.ndarray, np.ndarray]:
    """Street ends of the full grid: per junction in row-major order, the street east, then the one north."""
    k = np.arange(nx_ * ny_, dtype=np.int64).reshape(ny_, nx_)
    ends = np.full((ny_, nx_, 2, 2), -1, dtype=np.int64)
    ends[:, :-1, 0, 0], ends[:, :-1, 0, 1] = k[:, :-1], k[:, 1:]
    ends[:-1, :, 1, 0], ends[:-1, :, 1, 1] = k[:-1, :], k[1:, :]
    ends = ends.reshape(-1, 2)
    ends = ends[ends[:, 0] >= 0]
    return ends[:, 0], ends[:, 1]


def synthetic_roads(params: CityParams, rng: np.random.Generator) -> RoadNetwork:
    """The street network of the synthetic city.

    ``edge_geometry`` is one (M, 3, 2) array (every street is a polyline of
    three points: a slight bend in the middle), not a list of M arrays.
    """
    nx_, ny_ = params.blocks_x + 1, params.blocks_y + 1
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(*params.block_m, nx_ - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(*params.block_m, ny_ - 1))])
    gx, gy = np.meshgrid(xs, ys, indexing="xy")
    node_xy = np.column_stack([gx.ravel(), gy.ravel()]) + rng.normal(0.0, params.jitter_m, (nx_ * ny_, 2))
    u, v = _grid_streets(nx_, ny_)
    # remove a share of streets for irregular blocks, never disconnecting the city: the streets are visited
    # in random order and each drawn one goes unless it is the last link (one draw per street, in that order)
    order = rng.permutation(u.shape[0])
    drawn = order[rng.random(u.shape[0]) < params.drop_street]
    alive = np.ones(u.shape[0], dtype=bool)
    alive[drawn[removable_streets(node_xy.shape[0], u, v, drawn)]] = False
    u, v = u[alive], v[alive]
    p, q = node_xy[u], node_xy[v]
    # a slight bend in the middle so headings vary along a street
    mid = (p + q) / 2 + rng.normal(0.0, 2.0, (u.shape[0], 2))
    geometry = np.stack([p, mid, q], axis=1)
    oneway = rng.random(u.shape[0]) < params.oneway
    return RoadNetwork(node_xy=node_xy, edge_u=u, edge_v=v, edge_geometry=geometry, oneway=oneway,
                       to_latlon=NOMINAL_ORIGIN.to_latlon, name="synthetic")


def _check_frontage(params: CityParams) -> None:
    # the draws of a street are bounded through the narrowest building
    if not 0 < params.frontage_m[0] <= params.frontage_m[1]:
        raise DataError(f"frontage_m: expected 0 < min <= max metres, got {params.frontage_m}")


def _draws_used(rng: np.random.Generator, n: int, chunk: int = 1 << 22) -> None:
    """Advance ``rng`` past ``n`` uniform doubles (as ``n`` calls of ``rng.random()`` would)."""
    while n > 0:
        rng.random(min(n, chunk))
        n -= chunk


def synthetic_buildings(roads: RoadNetwork, params: CityParams, rng: np.random.Generator) -> Buildings:
    """Building footprints lining both sides of every (straight, junction-to-junction) street.

    ``polygons`` is one (B, 4, 2) array of rectangles. The generator is left
    exactly where drawing the buildings one by one would leave it.
    """
    _check_frontage(params)
    node_xy = np.asarray(roads.node_xy, dtype=np.float64)
    p, q = node_xy[roads.edge_u], node_xy[roads.edge_v]
    d = q - p
    # the 1-D norm of each street vector as np.linalg.norm computes it (a dot product), bit for bit
    length = np.sqrt(np.matmul(d[:, None, :], d[:, :, None])[:, 0, 0])
    t = d / length[:, None]
    normal = np.column_stack([t[:, 1], -t[:, 0]])  # right-hand normal; the left side is its negative
    clear = params.setback_m + 4.0
    # at most 3 draws per building and 1 to end each side: an upper bound of the draws of a block of streets
    per_street = 2 * (3 * (np.maximum(length - 2 * clear, 0.0) // params.frontage_m[0] + 1) + 1)
    parts: list[tuple[np.ndarray, ...]] = []
    e = 0
    while e < length.shape[0]:
        stop = int(np.searchsorted(np.cumsum(per_street[e:]), 1 << 22)) + e + 1
        n_draws = int(per_street[e:stop].sum()) + 3
        n_max = n_draws // 3 + 1
        saved = rng.bit_generator.state
        draws = rng.random(n_draws)
        street, side = np.empty(n_max, dtype=np.int64), np.empty(n_max, dtype=np.int8)
        start, width = np.empty(n_max), np.empty(n_max)
        nxt, n_b, used = place_buildings(length, e, clear, params.frontage_m[0], params.frontage_m[1],
                                         params.gap_prob, params.gap_m[0], params.gap_m[1], draws,
                                         street, side, start, width)
        if nxt == e:  # cannot happen with the bound above; guards against an endless loop
            raise AssertionError("synthetic_buildings: the draw bound is too small")
        rng.bit_generator.state = saved  # rewind, then consume exactly the draws used
        _draws_used(rng, used)
        parts.append((street[:n_b], side[:n_b], start[:n_b], width[:n_b]))
        e = nxt
    street, side, start, width = (np.concatenate(c) for c in zip(*parts)) if parts else (np.zeros(0, np.int64),) * 4
    sign = np.where(side == 0, 1.0, -1.0)[:, None]
    te, ne = t[street], normal[street] * sign
    pe = p[street]
    a = pe + te * start[:, None] + ne * params.setback_m
    b = pe + te * (start + width)[:, None] + ne * params.setback_m
    polys = np.stack([a, b, b + ne * params.depth_m, a + ne * params.depth_m], axis=1)
    return Buildings(polygons=polys)


def synthetic_city(seed: int = 0, params: CityParams | None = None, spacing: float = 10.0,
                   radius: float = 30.0) -> LocationGraph:
    """Generate the synthetic city as a location graph with BSDs.

    Parameters
    ----------
    seed
        Seed of the generator; the same seed gives the same city.
    params
        City parameters (defaults: 6 × 5 blocks of 45–130 m, about 1,000 states).
    spacing
        Metres between locations along the streets.
    radius
        BSD radius in metres.

    Examples
    --------
    >>> g = synthetic_city(seed=1)
    >>> g.n_states > 500, g.bsd.shape[1]
    (True, 4)
    """
    if spacing <= 0:
        raise DataError(f"spacing: expected a positive number of metres, got {spacing}")
    from maps.build import build_location_graph

    params = params or CityParams()
    _check_frontage(params)
    # refuse a city too large for the memory available before generating any of it
    n_expected = expected_states(params, spacing)
    check_fits(build_nbytes(n_expected), f"synthetic city of about {n_expected:,} states "
               f"({params.blocks_x} × {params.blocks_y} blocks at {spacing:g} m)")
    rng = np.random.default_rng(seed)
    roads = synthetic_roads(params, rng)
    buildings = synthetic_buildings(roads, params, rng)
    return build_location_graph(roads, buildings, spacing=spacing, radius=radius,
                                name=f"synthetic-{seed}",
                                source=f"maps.synthetic.synthetic_city(seed={seed}, spacing={spacing}, {params})")


def _states_per_street(params: CityParams, spacing: float) -> float:
    """Expected states of one grid street (both directions where two-way), the streets removed included."""
    side = (params.block_m[0] + params.block_m[1]) / 2
    # 1.045: the streets kept to stay connected and the rounding to whole pieces; measured over cities of
    # 10³–10⁶ states at 1, 2 and 10 m (count_states of the roads against this estimate: 0.95 with 1.1)
    return 1.045 * max(1.0, side / spacing) * (1.0 - params.drop_street) * (2.0 - params.oneway)


def expected_states(params: CityParams, spacing: float = 10.0) -> int:
    """About how many states :func:`synthetic_city` makes with ``params`` at ``spacing`` (within a few per cent)."""
    streets = (params.blocks_x + 1) * params.blocks_y + params.blocks_x * (params.blocks_y + 1)
    return int(round(streets * _states_per_street(params, spacing)))


def params_for_states(n_states: float, spacing: float = 10.0, base: CityParams | None = None) -> CityParams:
    """City parameters (a square grid of blocks) for about ``n_states`` states at ``spacing`` metres.

    The other parameters are those of ``base`` (default :class:`CityParams`);
    the city built differs from ``n_states`` by a few per cent
    (:func:`expected_states`).

    Examples
    --------
    >>> p = params_for_states(100_000)
    >>> p.blocks_x == p.blocks_y, abs(expected_states(p) / 100_000 - 1) < 0.05
    (True, True)
    """
    if not n_states > 0:
        raise DataError(f"n_states: expected a positive number of states, got {n_states}")
    if not spacing > 0:
        raise DataError(f"spacing: expected a positive number of metres, got {spacing}")
    from dataclasses import replace

    base = base or CityParams()
    # a b × b grid has 2 b (b + 1) streets
    streets = n_states / _states_per_street(base, spacing)
    blocks = max(1, int(round((np.sqrt(1.0 + 2.0 * streets) - 1.0) / 2.0)))
    return replace(base, blocks_x=blocks, blocks_y=blocks)
