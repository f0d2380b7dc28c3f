"""A drawable base map in latitude/longitude: road polylines and building rings, for GeoJSON and the viewer.

Roads come from the OpenStreetMap segments when the map was built from OSM
data (:meth:`Basemap.from_osm`, :meth:`Basemap.from_roads`); a bare
:class:`~maps.location_graph.LocationGraph` (a saved ``.npz``, a StreetLearn
area) has no road geometry, so :meth:`Basemap.from_graph` derives it from the
graph itself: the successor links between distinct positions, merged into
polylines through every location where exactly two links meet. Such roads run
through the sample locations and cut corners at junctions by about one
spacing; they hold no buildings.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from maps.errors import DataError
from maps.geodesy import degree_scale
from maps.location_graph import LocationGraph
from maps.osm import BBox, OsmMap
from maps.roads import Buildings, RoadNetwork


def _metres_frame(latlon: np.ndarray) -> tuple[float, np.ndarray]:
    """Latitude of an equirectangular frame and its (2,) metres per degree of (lat, lon)."""
    lat0 = float(np.mean(latlon[:, 0])) if len(latlon) else 0.0
    return lat0, degree_scale(lat0)


def _in_box(latlon: np.ndarray, bbox: BBox) -> np.ndarray:
    w, s, e, n = bbox
    return (latlon[:, 1] >= w) & (latlon[:, 1] <= e) & (latlon[:, 0] >= s) & (latlon[:, 0] <= n)


def _overlaps(line: np.ndarray, bbox: BBox) -> bool:
    w, s, e, n = bbox
    lo, hi = line.min(axis=0), line.max(axis=0)
    return not (hi[1] < w or lo[1] > e or hi[0] < s or lo[0] > n)


@dataclass(frozen=True, eq=False)
class Basemap:
    """Roads and buildings in degrees.

    Attributes
    ----------
    roads
        Polylines, each (P_i, 2) latitude/longitude with P_i ≥ 2.
    buildings
        Exterior rings, each (P_i, 2) latitude/longitude (closed or not).
    name
        Area name.
    roads_from
        ``"osm"`` (road segments of the OSM data) or ``"graph"`` (derived from the location graph).
    """

    roads: list[np.ndarray] = field(default_factory=list)
    buildings: list[np.ndarray] = field(default_factory=list)
    name: str = ""
    roads_from: str = "osm"

    def __post_init__(self) -> None:
        for kind, items in (("roads", self.roads), ("buildings", self.buildings)):
            for i, a in enumerate(items):
                a = np.asarray(a)
                if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 2 or not np.all(np.isfinite(a)):
                    raise DataError(f"Basemap.{kind}[{i}]: expected a finite (P>=2, 2) lat/lon array, got {a.shape}")

    # ------------------------------------------------------------ constructors
    @classmethod
    def from_roads(cls, roads: RoadNetwork, buildings: Buildings | None = None,
                   to_latlon: Callable[[np.ndarray], np.ndarray] | None = None, name: str | None = None) -> Basemap:
        """From a metric road network (and buildings in the same frame).

        ``to_latlon`` defaults to ``roads.to_latlon``.
        """
        to_latlon = to_latlon or roads.to_latlon
        if to_latlon is None:
            raise DataError(f"roads {roads.name!r}: no to_latlon; pass the frame's to_latlon (e.g. projection.to_latlon)")
        lines = _convert(list(roads.edge_geometry), to_latlon)
        rings = _convert(list(buildings.polygons), to_latlon) if buildings is not None else []
        return cls(roads=lines, buildings=rings, name=name or roads.name, roads_from="osm")

    @classmethod
    def from_osm(cls, osm: OsmMap, name: str | None = None) -> Basemap:
        """From an extract read by :func:`maps.osm.read_osm` (or :func:`maps.networkx_io.osm_map_from_osmnx`)."""
        return cls.from_roads(osm.roads, osm.buildings, osm.projection.to_latlon, name=name)

    @classmethod
    def from_graph(cls, graph: LocationGraph, bbox: BBox | None = None) -> Basemap:
        """Roads derived from the graph's successor links (see the module docstring); no buildings.

        Parameters
        ----------
        graph
            A graph with ``latlon``.
        bbox
            Only states inside this (west, south, east, north) box.

        Raises
        ------
        DataError
            If the graph has no lat/lon.
        """
        if graph.latlon is None:
            raise DataError(f"graph {graph.name!r}: no lat/lon, so its roads cannot be drawn on a map")
        return cls(roads=graph_polylines(graph, bbox), buildings=[], name=graph.name, roads_from="graph")

    # --------------------------------------------------------------- editing
    def bounds(self) -> BBox | None:
        """(west, south, east, north) of everything, or None when empty."""
        pts = [a for a in self.roads + self.buildings]
        if not pts:
            return None
        ll = np.concatenate(pts)
        return (float(ll[:, 1].min()), float(ll[:, 0].min()), float(ll[:, 1].max()), float(ll[:, 0].max()))

    def cropped(self, bbox: BBox) -> Basemap:
        """Only the roads and buildings that overlap ``bbox`` (kept whole, not clipped)."""
        return Basemap(roads=[r for r in self.roads if _overlaps(r, bbox)],
                       buildings=[b for b in self.buildings if _overlaps(b, bbox)], name=self.name,
                       roads_from=self.roads_from)

    def simplified(self, tolerance_m: float) -> Basemap:
        """Douglas–Peucker simplification (shapely) of every line and ring to ``tolerance_m`` metres."""
        if tolerance_m <= 0:
            return self
        import shapely

        allpts = [a for a in self.roads + self.buildings]
        if not allpts:
            return self
        _, scale = _metres_frame(np.concatenate(allpts))

        def simplify(a: np.ndarray, ring: bool) -> np.ndarray | None:
            xy = np.asarray(a) * scale
            geom = shapely.Polygon(xy) if ring and len(a) >= 4 else shapely.LineString(xy)
            out = shapely.simplify(geom, tolerance_m, preserve_topology=True)
            coords = np.asarray(out.exterior.coords if ring and isinstance(out, shapely.Polygon) else out.coords)
            return coords / scale if len(coords) >= 2 else None

        roads = [r for r in (simplify(a, False) for a in self.roads) if r is not None]
        blds = [b for b in (simplify(a, True) for a in self.buildings) if b is not None]
        return Basemap(roads=roads, buildings=blds, name=self.name, roads_from=self.roads_from)


def _convert(items: Sequence[np.ndarray], to_latlon: Callable[[np.ndarray], np.ndarray]) -> list[np.ndarray]:
    """Project many (P_i, 2) metric arrays to lat/lon in one call."""
    items = [np.asarray(a, dtype=np.float64) for a in items if len(a) >= 2]
    if not items:
        return []
    sizes = np.array([len(a) for a in items])
    return np.split(np.asarray(to_latlon(np.concatenate(items))), np.cumsum(sizes)[:-1])


def graph_polylines(graph: LocationGraph, bbox: BBox | None = None, resolution_m: float = 0.05) -> list[np.ndarray]:
    """Road polylines (lat/lon) through the locations of a graph.

    States at the same position (the two directions of travel) are one
    location; each successor link between two locations is an undirected
    piece of road; pieces are merged into polylines through every location
    with exactly two of them.

    Parameters
    ----------
    graph
        A graph with ``latlon``.
    bbox
        Only links with both ends inside this box.
    resolution_m
        Positions closer than this are the same location.
    """
    if graph.latlon is None:
        raise DataError(f"graph {graph.name!r}: no lat/lon")
    latlon = np.asarray(graph.latlon)
    _, scale = _metres_frame(latlon)
    key = np.round(latlon * scale / resolution_m).astype(np.int64)
    _, loc = np.unique(key, axis=0, return_inverse=True)
    loc = loc.ravel()
    src, dst = graph.edge_sources(), np.asarray(graph.succ_indices)
    keep = loc[src] != loc[dst]
    if bbox is not None:
        keep &= _in_box(latlon[src], bbox) & _in_box(latlon[dst], bbox)
    a, b = loc[src[keep]], loc[dst[keep]]
    pairs = np.unique(np.column_stack([np.minimum(a, b), np.maximum(a, b)]), axis=0)
    if len(pairs) == 0:
        return []
    n_loc = int(loc.max()) + 1
    where = np.zeros((n_loc, 2))
    where[loc] = latlon
    # undirected adjacency in CSR form
    ends = np.concatenate([pairs, pairs[:, ::-1]])
    order = np.argsort(ends[:, 0], kind="stable")
    nbr = ends[order, 1]
    piece = np.concatenate([np.arange(len(pairs))] * 2)[order]
    indptr = np.concatenate([[0], np.cumsum(np.bincount(ends[:, 0], minlength=n_loc))])
    degree = np.diff(indptr)
    used = np.zeros(len(pairs), dtype=bool)
    lines: list[np.ndarray] = []

    def walk(start: int, first_slot: int) -> None:
        path = [start]
        node, slot = start, first_slot
        while True:
            used[piece[slot]] = True
            node = int(nbr[slot])
            path.append(node)
            if degree[node] != 2:
                break
            s0, s1 = indptr[node], indptr[node] + 1
            slot = s1 if piece[s0] == piece[slot] else s0
            if used[piece[slot]]:
                break
        lines.append(where[path])

    for start in np.flatnonzero((degree != 2) & (degree > 0)).tolist():
        for slot in range(indptr[start], indptr[start + 1]):
            if not used[piece[slot]]:
                walk(start, slot)
    for p in np.flatnonzero(~used).tolist():  # closed rings of degree-2 locations
        if not used[p]:
            start = int(pairs[p, 0])
            walk(start, int(indptr[start] + (0 if piece[indptr[start]] == p else 1)))
    return lines
