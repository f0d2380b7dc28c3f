"""osmnx / networkx interoperability: a user's osmnx graph in, a ``LocationGraph`` out, and back.

In
--
:func:`from_osmnx` builds our location graph from an osmnx ``MultiDiGraph`` the
user already has (``ox.graph_from_xml(...)``, ``ox.load_graphml(...)``, a
projected graph, simplified or not) and buildings from a GeoDataFrame
(``ox.features_from_xml(..., tags={"building": True})``) or our own
:class:`maps.roads.Buildings`. The conversion mirrors :mod:`maps.osm`:

* **roads**: every edge whose ``highway`` belongs to the chosen ``network``
  (:data:`maps.osm.NETWORK_HIGHWAYS`, ``"drive"`` by default; ``None`` keeps
  every edge: the graph is already the user's road network). osmnx keeps only
  some way tags on edges (``highway``, ``access``, ``service``, ``area``,
  ``oneway``, ``junction`` …), so a way excluded by ``motor_vehicle=no`` or
  ``foot=no`` alone is kept here and dropped by :func:`maps.osm.read_osm`. A
  simplified edge merging ways of different ``highway`` values is kept when any
  of them belongs to the network (counted as ``mixed_highway_edges``);
* **one-way**: a directed edge whose reverse twin (same ends, reversed
  geometry) is absent is a one-way segment in its direction; the walking
  network ignores one-way, as in our OSM reader;
* **junctions**: a node's degree is the number of road segments meeting there
  *after* the network filter, and a junction is a node of degree ≥ 3, exactly
  as in :class:`maps.roads.RoadNetwork`. osmnx's simplification removes only
  degree-2 nodes, so it keeps every junction; the only difference it makes is
  that a road is not cut where two ways meet end to end, which moves a few
  sample locations by a fraction of the spacing;
* **projection**: coordinates are brought to lon/lat from the graph's ``crs``
  and projected to a :class:`maps.osm.LocalProjection` centred on the roads'
  extent, the frame :func:`maps.osm.read_osm` uses on the same data.

The map is then built by :func:`maps.build.build_location_graph`, the same
pipeline as for an OSM file.

Out
---
:func:`to_networkx` gives a
``networkx.MultiDiGraph`` of the *states* that ``osmnx.plot_graph``,
``osmnx.save_graphml`` and ``osmnx.save_graph_geopackage`` accept.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from maps.errors import DataError
from maps.osm import NETWORK_HIGHWAYS, BBox, LocalProjection, OsmMap, _is_road
from maps.roads import Buildings, RoadNetwork

if TYPE_CHECKING:
    import networkx as nx

    from maps.location_graph import LocationGraph

log = logging.getLogger(__name__)

WGS84 = "EPSG:4326"
_TWIN_ATOL_DEG = 1e-7  # about 1 cm: twins of a two-way street share their vertices exactly


# ---------------------------------------------------------------------------- coordinates
def _to_lonlat_fn(crs: Any) -> Any:
    """A function (n, 2) x/y in ``crs`` → (n, 2) lon/lat, or None when ``crs`` is WGS84 lon/lat already."""
    from pyproj import CRS, Transformer
    from pyproj.exceptions import CRSError

    try:
        src = CRS.from_user_input(crs)
    except CRSError as exc:
        raise DataError(f"graph crs {crs!r}: not a coordinate reference system pyproj knows ({exc})") from exc
    if src.equals(CRS.from_epsg(4326), ignore_axis_order=True):
        return None
    tf = Transformer.from_crs(src, WGS84, always_xy=True)

    def convert(xy: np.ndarray) -> np.ndarray:
        x, y = tf.transform(xy[:, 0], xy[:, 1])
        return np.column_stack([x, y])

    return convert


def _geometry_coords(geom: Any, where: str) -> np.ndarray:
    """(P, 2) coordinates of an edge's LineString (a shapely object or WKT text, as plain GraphML gives)."""
    import shapely

    if isinstance(geom, str):
        try:
            geom = shapely.from_wkt(geom)
        except shapely.errors.GEOSException as exc:
            raise DataError(f"{where}: geometry is not WKT ({exc})") from exc
    if not isinstance(geom, shapely.LineString):
        raise DataError(f"{where}: expected a LineString geometry, got {type(geom).__name__}")
    return np.asarray(geom.coords, dtype=np.float64)[:, :2]


def _first_or_all(value: Any) -> list[Any]:
    return list(value) if isinstance(value, (list, tuple, set)) else [value]


def _edge_is_road(data: dict[str, Any], network: str) -> tuple[bool, bool]:
    """(belongs to the network, merges several highway values) for one osmnx edge."""
    highways = _first_or_all(data.get("highway"))
    tags = {k: _first_or_all(v)[0] for k, v in data.items() if k in ("access", "service", "area", "foot",
                                                                        "motor_vehicle", "motorcar")}
    keep = any(_is_road({**tags, "highway": hw}, network) for hw in highways if hw is not None)
    return keep, len(set(map(str, highways))) > 1


# ---------------------------------------------------------------------------- roads
def _directed_edges(G: nx.Graph) -> Iterable[tuple[Any, Any, Any, dict[str, Any]]]:
    if G.is_multigraph():
        yield from G.edges(keys=True, data=True)
    else:
        for u, v, d in G.edges(data=True):
            yield u, v, 0, d


def _node_lonlat(G: nx.Graph, to_lonlat: Any) -> dict[Any, tuple[float, float]]:
    ids = list(G.nodes)
    try:
        xy = np.array([(float(G.nodes[n]["x"]), float(G.nodes[n]["y"])) for n in ids], dtype=np.float64)
    except KeyError as exc:
        raise DataError(f"osmnx graph: node without {exc.args[0]!r}; expected nodes with x/y coordinates") from exc
    except (TypeError, ValueError) as exc:
        raise DataError(f"osmnx graph: a node's x/y is not a number ({exc})") from exc
    if xy.size and not np.all(np.isfinite(xy)):
        raise DataError("osmnx graph: node x/y contain NaN or inf")
    ll = to_lonlat(xy) if (to_lonlat is not None and len(xy)) else xy
    return {n: (float(a), float(b)) for n, (a, b) in zip(ids, ll)}


def _edge_lonlat(u: Any, v: Any, k: Any, data: dict[str, Any], nodes: dict[Any, tuple[float, float]],
                 to_lonlat: Any) -> np.ndarray:
    """(P, 2) lon/lat polyline of one edge, running from ``u`` to ``v``."""
    pu, pv = np.array(nodes[u]), np.array(nodes[v])
    if data.get("geometry") is None:
        return np.vstack([pu, pv])
    g = _geometry_coords(data["geometry"], f"osmnx graph edge ({u}, {v}, {k})")
    if to_lonlat is not None:
        g = to_lonlat(g)
    # osmnx stores geometries from u to v; a hand-made graph may not: orient by the nearer end
    if u != v and np.hypot(*(g[0] - pv)) + np.hypot(*(g[-1] - pu)) < np.hypot(*(g[0] - pu)) + np.hypot(*(g[-1] - pv)):
        g = g[::-1]
    return g


@dataclass
class _Segment:
    u: Any
    v: Any
    geom: np.ndarray  # lon/lat, u -> v
    oneway: bool
    osmids: frozenset[str]


def _merge_through_bends(segments: list[_Segment]) -> list[_Segment]:
    """Join segments meeting end to end at a node where :func:`maps.osm.read_osm` would not cut a way.

    Our OSM reader cuts ways only at nodes shared by two ways (or by a way
    twice) and at way ends. A node of an osmnx graph joining exactly two road
    segments of the same way(s) (shared ``osmid``, or none known), both
    one-way in the same sense or both two-way, is a bend: an unsimplified
    graph has one at every OSM node, a simplified one where a dropped footway
    met the road. Joining them gives the reader's segments, hence its samples.
    """
    incident: dict[Any, list[int]] = {}
    for i, s in enumerate(segments):
        incident.setdefault(s.u, []).append(i)
        incident.setdefault(s.v, []).append(i)

    def bend(node: Any) -> bool:
        inc = incident[node]
        if len(inc) != 2 or inc[0] == inc[1]:
            return False
        a, b = segments[inc[0]], segments[inc[1]]
        if a.oneway != b.oneway or (a.osmids and b.osmids and not a.osmids & b.osmids):
            return False
        return not a.oneway or ((a.v == node) != (b.v == node))  # one-way: one arrives, the other leaves

    is_bend = {node: bend(node) for node in incident}
    used = np.zeros(len(segments), dtype=bool)
    out: list[_Segment] = []

    def walk(first: int, start: Any) -> None:
        parts, node, s, backwards = [], start, first, segments[first].u != start
        while True:
            used[s] = True
            seg = segments[s]
            forward = seg.u == node
            parts.append(seg.geom if forward else seg.geom[::-1])
            node = seg.v if forward else seg.u
            nxt = [j for j in incident[node] if j != s]
            if not is_bend[node] or used[nxt[0]]:
                break
            s = nxt[0]
        geom = np.concatenate([parts[0]] + [p[1:] for p in parts[1:]])
        u, v = start, node
        if backwards and segments[first].oneway:  # walked against the traffic: turn the chain round
            geom, u, v = geom[::-1], v, u
        out.append(_Segment(u, v, geom, segments[first].oneway, segments[first].osmids))

    for i, s in enumerate(segments):  # chains start at a node that is not a bend ...
        if not used[i]:
            if not is_bend[s.u]:
                walk(i, s.u)
            elif not is_bend[s.v]:
                walk(i, s.v)
    for i, s in enumerate(segments):  # ... except closed rings of bends
        if not used[i]:
            walk(i, s.u)
    return out


def roads_from_osmnx(G: nx.Graph, network: str | None = "drive", projection: LocalProjection | None = None,
                     name: str | None = None) -> tuple[RoadNetwork, LocalProjection, dict[str, int]]:
    """The road network of an osmnx graph in our metric frame (see the module docstring for the rules).

    Parameters
    ----------
    G
        An osmnx graph: ``networkx.MultiDiGraph`` (or any networkx graph) with
        node ``x``/``y`` in ``G.graph["crs"]``, optional edge ``geometry``
        (LineString, u → v) and ``highway``. Undirected graphs are two-way.
    network
        ``"drive"`` (default), ``"drive_service"``, ``"walk"``, or None to keep
        every edge.
    projection
        The metric frame (default: a transverse Mercator centred on the roads).
    name
        Area name (default ``G.graph["name"]`` or ``"osmnx"``).

    Returns
    -------
    roads, projection, stats
        The network (``to_latlon`` set), its frame and counts of what was kept and dropped.

    Raises
    ------
    DataError
        If ``G`` is not a graph with coordinates and a CRS, or no road is left.
    """
    import networkx as nx

    if not isinstance(G, nx.Graph):
        raise DataError(f"from_osmnx: expected a networkx graph (osmnx MultiDiGraph), got {type(G).__name__}")
    if network is not None and network not in NETWORK_HIGHWAYS:
        raise DataError(f"network {network!r}: expected one of {sorted(NETWORK_HIGHWAYS)} or None")
    crs = G.graph.get("crs")
    if crs is None:
        raise DataError("osmnx graph: G.graph['crs'] is missing; expected the CRS of the node x/y "
                        "(osmnx graphs carry one, e.g. 'epsg:4326')")
    name = name or str(G.graph.get("name") or "osmnx")
    to_lonlat = _to_lonlat_fn(crs)
    nodes = _node_lonlat(G, to_lonlat)
    stats = dict.fromkeys(("edges_read", "edges_not_in_network", "mixed_highway_edges", "two_way_segments",
                           "one_way_segments", "zero_length_dropped"), 0)
    kept: list[tuple[Any, Any, np.ndarray, frozenset[str]]] = []
    for u, v, k, data in _directed_edges(G):
        stats["edges_read"] += 1
        if network is not None:
            keep, mixed = _edge_is_road(data, network)
            if not keep:
                stats["edges_not_in_network"] += 1
                continue
            stats["mixed_highway_edges"] += int(mixed)
        osmids = frozenset(map(str, _first_or_all(data["osmid"]))) if data.get("osmid") is not None else frozenset()
        kept.append((u, v, _edge_lonlat(u, v, k, data, nodes, to_lonlat), osmids))
    # pair each directed edge with its reverse twin: the two directions of one two-way segment
    by_pair: dict[tuple[Any, Any], list[int]] = {}
    for i, (u, v, _, _) in enumerate(kept):
        by_pair.setdefault((u, v), []).append(i)
    directed = G.is_directed()
    twin_of = np.full(len(kept), -1, dtype=np.int64)
    for i, (u, v, geom, _) in enumerate(kept):
        if twin_of[i] >= 0 or not directed:
            continue
        for j in by_pair.get((v, u), []):
            if j != i and twin_of[j] < 0 and kept[j][2].shape == geom.shape and \
                    np.allclose(kept[j][2][::-1], geom, atol=_TWIN_ATOL_DEG, rtol=0.0):
                twin_of[i], twin_of[j] = j, i
                break
    walk = network is not None and not network.startswith("drive")
    segments: list[_Segment] = []
    for i, (u, v, geom, osmids) in enumerate(kept):
        if 0 <= twin_of[i] < i:
            continue  # the second direction of a segment already taken
        if np.all(geom[1:] == geom[:-1]):
            stats["zero_length_dropped"] += 1
            continue
        segments.append(_Segment(u, v, geom, directed and twin_of[i] < 0 and not walk, osmids))
    segments = _merge_through_bends(segments)
    seg_u = [s.u for s in segments]
    seg_v = [s.v for s in segments]
    seg_geom = [s.geom for s in segments]
    seg_oneway = [s.oneway for s in segments]
    stats["one_way_segments"] = int(sum(seg_oneway))
    stats["two_way_segments"] = len(segments) - stats["one_way_segments"]
    if not seg_geom:
        what = "edges" if network is None else f"{network} roads"
        raise DataError(f"osmnx graph: no {what} found ({stats['edges_read']} edges read, "
                        f"{stats['edges_not_in_network']} not in the network)")
    if projection is None:
        pts = np.concatenate(seg_geom)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        projection = LocalProjection(lat0=float((lo[1] + hi[1]) / 2), lon0=float((lo[0] + hi[0]) / 2))
    ends = list(dict.fromkeys(seg_u + seg_v))
    index = {n: i for i, n in enumerate(ends)}
    node_xy = projection.to_xy(np.array([nodes[n] for n in ends])[:, ::-1])
    sizes = np.array([len(g) for g in seg_geom])
    geom_xy = np.split(projection.to_xy(np.concatenate(seg_geom)[:, ::-1]), np.cumsum(sizes)[:-1])
    for g, u, v in zip(geom_xy, seg_u, seg_v):  # exact node positions at the ends (no rounding drift)
        g[0], g[-1] = node_xy[index[u]], node_xy[index[v]]
    roads = RoadNetwork(node_xy=node_xy, edge_u=np.array([index[n] for n in seg_u], dtype=np.int64),
                        edge_v=np.array([index[n] for n in seg_v], dtype=np.int64), edge_geometry=geom_xy,
                        oneway=np.array(seg_oneway, dtype=bool), to_latlon=projection.to_latlon, name=name)
    stats["road_segments"] = roads.n_edges
    stats["junctions"] = len(roads.junction_xy())
    return roads, projection, stats


# ------------------------------------------------------------------------ buildings
def buildings_from_geodataframe(gdf: Any, projection: LocalProjection) -> tuple[Buildings, int]:
    """Outer rings of the (Multi)Polygons of a GeoDataFrame (e.g. ``ox.features_from_xml``) in our frame.

    Returns
    -------
    buildings, dropped
        The footprints, and how many features had no polygon (building nodes, open ways).

    Raises
    ------
    DataError
        If ``gdf`` has no geometry or no CRS.
    """
    import shapely

    geometry = getattr(gdf, "geometry", None)
    crs = getattr(gdf, "crs", None)
    if geometry is None:
        raise DataError(f"buildings: expected a GeoDataFrame with a geometry column, got {type(gdf).__name__}")
    if crs is None:
        raise DataError("buildings: the GeoDataFrame has no CRS; set one (e.g. gdf.set_crs('EPSG:4326'))")
    to_lonlat = _to_lonlat_fn(crs)
    rings: list[np.ndarray] = []
    dropped = 0
    for geom in geometry:
        parts = [p for p in getattr(geom, "geoms", [geom]) if isinstance(p, shapely.Polygon) and not p.is_empty]
        dropped += int(not parts)
        rings.extend(np.asarray(p.exterior.coords, dtype=np.float64)[:, :2] for p in parts)
    if not rings:
        return Buildings([]), dropped
    sizes = np.array([len(r) for r in rings])
    ll = np.concatenate(rings)
    if to_lonlat is not None:
        ll = to_lonlat(ll)
    xy = projection.to_xy(ll[:, ::-1])
    return Buildings(np.split(xy, np.cumsum(sizes)[:-1])), dropped


def osm_map_from_osmnx(G: nx.Graph, buildings: Any = None, network: str | None = "drive",
                       projection: LocalProjection | None = None, name: str | None = None) -> OsmMap:
    """Roads and buildings of an osmnx graph as the :class:`maps.osm.OsmMap` :func:`maps.osm.read_osm` returns.

    Parameters
    ----------
    G
        The osmnx graph (see :func:`roads_from_osmnx`).
    buildings
        None, a GeoDataFrame of building footprints (any CRS), or our
        :class:`maps.roads.Buildings` (metric: then ``projection`` must be the
        frame they are in, e.g. ``read_osm(...).projection``).
    network, name
        See :func:`roads_from_osmnx`.
    projection
        The metric frame (default: centred on the roads).

    Raises
    ------
    DataError
        On a graph without coordinates or CRS, no road, or metric buildings without their projection.
    """
    if isinstance(buildings, Buildings) and projection is None:
        raise DataError("buildings: maps.roads.Buildings are in metres of some frame; pass projection= "
                        "(e.g. read_osm(...).projection) so the roads are put in the same frame")
    roads, projection, stats = roads_from_osmnx(G, network=network, projection=projection, name=name)
    if buildings is None:
        blds, dropped = Buildings([]), 0
    elif isinstance(buildings, Buildings):
        blds, dropped = buildings, 0
    else:
        blds, dropped = buildings_from_geodataframe(buildings, projection)
    stats["buildings_read"] = len(blds)
    stats["building_features_dropped"] = dropped
    log.info("osmnx graph %s: %s", roads.name, ", ".join(f"{k}={v}" for k, v in stats.items()))
    pts = np.concatenate(roads.edge_geometry)
    ll = projection.to_latlon(np.array([pts.min(axis=0), pts.max(axis=0)]))
    extent: BBox = (float(ll[:, 1].min()), float(ll[:, 0].min()), float(ll[:, 1].max()), float(ll[:, 0].max()))
    return OsmMap(roads=roads, buildings=blds, projection=projection, bbox=None, stats=stats,
                  source=f"osmnx:{roads.name}", extent=extent)


def from_osmnx(G: nx.Graph, buildings: Any = None, spacing: float = 10.0, radius: float = 30.0,
               network: str | None = "drive", projection: LocalProjection | None = None, name: str | None = None,
               allow_uturns: bool = False, uturn_at_dead_ends: bool = True, progress: bool = False,
               **bsd_options: Any) -> LocationGraph:
    """Build a :class:`~maps.location_graph.LocationGraph` from an osmnx graph a user already has.

    States every ``spacing`` metres with headings and BSDs, by the same
    pipeline as :func:`maps.build.build_location_graph` on an OSM file.

    Parameters
    ----------
    G
        osmnx ``MultiDiGraph`` (``ox.graph_from_xml``, ``ox.load_graphml``, a projected graph …).
    buildings
        GeoDataFrame (``ox.features_from_xml(path, tags={"building": True})``),
        :class:`maps.roads.Buildings` with ``projection``, or None (then no gap bit is ever 1).
    spacing, radius, allow_uturns, uturn_at_dead_ends, progress, **bsd_options
        As in :func:`maps.build.build_location_graph`.
    network, projection, name
        See :func:`osm_map_from_osmnx`.

    Examples
    --------
    >>> import osmnx as ox                                             # doctest: +SKIP
    >>> G = ox.graph_from_xml("area.osm", retain_all=True)             # doctest: +SKIP
    >>> bld = ox.features_from_xml("area.osm", tags={"building": True})  # doctest: +SKIP
    >>> graph = maps.from_osmnx(G, bld, spacing=10)                    # doctest: +SKIP
    """
    from maps.build import build_location_graph

    osm = osm_map_from_osmnx(G, buildings, network=network, projection=projection, name=name)
    return build_location_graph(osm.roads, osm.buildings, spacing=spacing, radius=radius, allow_uturns=allow_uturns,
                                uturn_at_dead_ends=uturn_at_dead_ends, source=f"{osm.source} network={network}",
                                progress=progress, **bsd_options)


# ------------------------------------------------------------------ PBF for osmnx
def osm_to_xml(source: str | os.PathLike[str], target: str | os.PathLike[str], bbox: BBox | None = None) -> Path:
    """Write the road and building ways of an OSM file (``.osm.pbf`` …) as OSM XML that osmnx reads.

    osmnx reads only XML (``ox.graph_from_xml``) and refuses ways that refer
    to missing nodes, so this keeps the ``highway`` and ``building`` ways whose
    nodes are all present and, with ``bbox``, that have a node inside it,
    whole (with all their nodes, even outside the box); relations are left
    out. Written atomically.

    Raises
    ------
    DataError
        If the source is missing or unreadable, or no way is left.
    """
    import osmium

    from maps.atomic import atomic_path
    from maps.osm import check_bbox

    source, target = Path(source), Path(target)
    if not source.is_file():
        raise DataError(f"{source}: OSM file not found")
    w, s, e, n = check_bbox(bbox) if bbox is not None else (-180.0, -90.0, 180.0, 90.0)
    ways: set[int] = set()
    need: set[int] = set()
    try:
        fp = (osmium.FileProcessor(str(source)).with_locations()
              .with_filter(osmium.filter.KeyFilter("highway", "building")))
        for obj in fp:
            if not obj.is_way():
                continue
            locs = [nd.location for nd in obj.nodes]
            if all(loc.valid() for loc in locs) and any(w <= loc.lon <= e and s <= loc.lat <= n for loc in locs):
                ways.add(obj.id)
                need.update(nd.ref for nd in obj.nodes)
        if not ways:
            raise DataError(f"{source}: no complete highway or building way" + (f" in bbox {bbox}" if bbox else ""))
        with atomic_path(target, suffix=".osm") as tmp, osmium.SimpleWriter(str(tmp), overwrite=True) as writer:
            for obj in osmium.FileProcessor(str(source), osmium.osm.NODE | osmium.osm.WAY):
                if obj.id in (need if obj.is_node() else ways):
                    writer.add(obj)
    except RuntimeError as exc:  # libosmium reports corrupt/unknown input as RuntimeError
        raise DataError(f"{source}: not a readable OSM file ({exc})") from exc
    return target


# ------------------------------------------------------------------------------ out
def _bsd_strings(bsd: np.ndarray) -> list[str]:
    return ["".join(map(str, row)) for row in np.asarray(bsd, dtype=np.uint8).tolist()]


def to_networkx(graph: LocationGraph, crs: str | None = None) -> nx.MultiDiGraph:
    """The states of ``graph`` as a ``networkx.MultiDiGraph`` osmnx can plot and save.

    Nodes are the state ids 0..N-1 with ``x``, ``y`` (see ``crs``), ``lat``,
    ``lon`` (when known), ``x_m``, ``y_m`` (the graph's metric frame),
    ``heading`` (degrees), ``bsd`` (the pattern as text, e.g. ``"1010"``, order
    [front junction, right gap, back junction, left gap]) and one 0/1 attribute
    per bit (``front_junction`` …). Edges are the successor links with key 0,
    ``length`` in metres and ``osmid`` = the edge's index in ``succ_indices``
    (osmnx's undirected conversion, used by ``save_graph_geopackage``, needs one).

    Parameters
    ----------
    graph
        The location graph.
    crs
        None: ``x``/``y`` are longitude/latitude and ``G.graph["crs"]`` is
        ``"EPSG:4326"`` where the graph has lat/lon; otherwise the metric
        ``xy`` with no ``crs`` (osmnx's plotting and GeoPackage writer need
        one: pass the frame's). A CRS string (e.g. ``"EPSG:32618"``, or
        ``read_osm(...).projection.crs``): the lat/lon projected to it, or, for
        a graph without lat/lon, ``xy`` taken to be in that CRS.
    """
    import networkx as nx

    n = graph.n_states
    xy = np.asarray(graph.xy)
    latlon = graph.latlon
    out_crs: str | None
    if crs is None and latlon is not None:
        px, py, out_crs = latlon[:, 1], latlon[:, 0], WGS84
    elif crs is not None and latlon is not None:
        from pyproj import Transformer

        px, py = Transformer.from_crs(WGS84, crs, always_xy=True).transform(latlon[:, 1], latlon[:, 0])
        out_crs = crs
    else:
        px, py, out_crs = xy[:, 0], xy[:, 1], crs
    src = graph.edge_sources()
    dst = np.asarray(graph.succ_indices)
    if latlon is not None:
        from pyproj import Geod

        _, _, length = Geod(ellps="WGS84").inv(latlon[src, 1], latlon[src, 0], latlon[dst, 1], latlon[dst, 0])
    else:
        length = np.hypot(*(xy[dst] - xy[src]).T)
    meta: dict[str, Any] = {"name": graph.name, "source": graph.source,
                            "created_with": "mapfilter (maps.networkx_io.to_networkx)"}
    if out_crs is not None:
        meta["crs"] = out_crs
    g = nx.MultiDiGraph(**meta)
    bits = np.asarray(graph.bsd, dtype=np.int64)
    patterns = _bsd_strings(graph.bsd)
    from maps.location_graph import BSD_BIT_NAMES

    for i in range(n):
        attrs: dict[str, Any] = {"x": float(px[i]), "y": float(py[i]), "x_m": float(xy[i, 0]),
                                 "y_m": float(xy[i, 1]), "heading": float(graph.heading[i]), "bsd": patterns[i]}
        attrs.update(zip(BSD_BIT_NAMES, map(int, bits[i])))
        if latlon is not None:
            attrs["lat"], attrs["lon"] = float(latlon[i, 0]), float(latlon[i, 1])
        g.add_node(i, **attrs)
    g.add_edges_from((int(a), int(b), 0, {"length": float(ln), "osmid": e})
                     for e, (a, b, ln) in enumerate(zip(src.tolist(), dst.tolist(), np.nan_to_num(length).tolist())))
    return g


#: the former name of :func:`to_networkx`
graph_to_networkx = to_networkx
