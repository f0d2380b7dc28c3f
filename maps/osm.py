"""Read OpenStreetMap extracts into a :class:`maps.roads.RoadNetwork` and :class:`maps.roads.Buildings`.

Formats: ``.osm.pbf``, ``.osm`` and ``.osm.bz2`` through pyosmium (libosmium:
fast, tolerant of extracts cut at a bbox); OSM XML optionally through osmnx
(``engine="osmnx"``: ``graph_from_xml`` / ``features_from_xml``); a place name
through osmnx and the Overpass API (:func:`read_place`, needs internet).

Roads: ways whose ``highway`` value belongs to the chosen network
(:data:`NETWORK_HIGHWAYS`; ``"drive"`` by default, ``"walk"`` for footways
too; ``extra_highways`` adds classes, e.g. ``pedestrian``, and
``sidewalks=False`` leaves out the footways mapped along or across a street),
cut into segments at every node shared by two or more ways (and at way
ends), so a node's degree is the number of segments meeting there and a
*junction* is by default a node of degree ≥ 3 (see
:meth:`maps.roads.RoadNetwork.junction_mask` for the others; each segment
keeps its street name and road class). ``oneway`` is honoured for driving only.

Buildings: outer rings of ``building=*`` closed ways and multipolygon
relations (pyosmium's area assembler). Ways cut open at the extract edge, or
referring to nodes missing from the file, cannot be closed and are dropped;
road ways lose their missing nodes and are split there. Everything dropped or
clipped is counted in :attr:`OsmMap.stats` and logged, never raised.

Coordinates: a transverse Mercator projection centred on the bbox (or the
data), in metres (east, north); :class:`LocalProjection` converts both ways.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from maps.errors import DataError
from maps.geodesy import LocalProjection, margin_degrees, on_globe  # noqa: F401 - LocalProjection: re-exported for users
from maps.roads import Buildings, RoadNetwork

log = logging.getLogger(__name__)

_MOTOR = ("motorway", "trunk", "primary", "secondary", "tertiary", "unclassified", "residential",
          "motorway_link", "trunk_link", "primary_link", "secondary_link", "tertiary_link", "living_street", "road")
NETWORK_HIGHWAYS: dict[str, frozenset[str]] = {
    # osmnx's "drive": public roads for cars, no service roads
    "drive": frozenset(_MOTOR),
    "drive_service": frozenset(_MOTOR + ("service",)),
    # walking: streets without motorways/trunks, plus pedestrian ways
    "walk": frozenset(tuple(h for h in _MOTOR if not h.startswith(("motorway", "trunk")))
                      + ("service", "pedestrian", "footway", "path", "steps", "track", "cycleway", "corridor")),
}
_NO_ACCESS = frozenset(("no", "private"))
# footways that are part of a street (drawn beside or across it), not ways of their own
SIDEWALK_FOOTWAYS = frozenset(("sidewalk", "crossing", "traffic_island"))
_SKIP_SERVICE = frozenset(("parking", "parking_aisle", "driveway", "private", "emergency_access"))
BBox = tuple[float, float, float, float]  # west, south, east, north (degrees)


@dataclass(frozen=True, eq=False)
class OsmMap:
    """An OpenStreetMap extract in a local metric frame.

    Attributes
    ----------
    roads
        The road network (``to_latlon`` set).
    buildings
        Building footprints (outer rings).
    projection
        The metric frame.
    bbox
        The cut box (west, south, east, north) or None.
    stats
        Counts of what was read, dropped and clipped.
    extent
        Where the data is (west, south, east, north): the bbox if given, else the
        file header's box, else the extent of the roads and buildings read.
    source
        The file or place read.
    selection
        Which ways were read as roads (network, extra classes, sidewalks).
    """

    roads: RoadNetwork
    buildings: Buildings
    projection: LocalProjection
    bbox: BBox | None = None
    stats: dict[str, int] = field(default_factory=dict)
    source: str = ""
    extent: BBox | None = None
    selection: str = ""

    def contains(self, latlon: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """(n,) bool: points inside :attr:`extent` by at least ``margin_m`` metres."""
        latlon = np.asarray(latlon, dtype=np.float64).reshape(-1, 2)
        if self.extent is None:
            return np.ones(len(latlon), dtype=bool)
        w, s, e, n = self.extent
        dlat, dlon = margin_degrees(margin_m, (s + n) / 2)
        return ((latlon[:, 1] >= w + dlon) & (latlon[:, 1] <= e - dlon) & (latlon[:, 0] >= s + dlat)
                & (latlon[:, 0] <= n - dlat))


# what libosmium / pyosmium raise for unreadable input: corrupt blocks and unknown formats (RuntimeError),
# illegal ids or coordinates in the text (ValueError), numbers too large (OverflowError), bad encodings
def _osmium_input_errors() -> tuple[type[BaseException], ...]:
    import osmium

    # InvalidLocationError (a coordinate such as lat="nan") derives from Exception only
    return (RuntimeError, ValueError, OverflowError, KeyError, UnicodeError, EOFError, OSError,
            osmium.InvalidLocationError)


def _osmium_objects(objects: Any, path: Path) -> Any:
    """The objects of a pyosmium file processor; what pyosmium raises while reading becomes a DataError."""
    it = iter(objects)
    while True:
        try:
            obj = next(it)
        except StopIteration:
            return
        except _osmium_input_errors() as exc:
            raise DataError(f"{path}: not a readable OSM file ({type(exc).__name__}: {exc})") from exc
        yield obj


def file_bbox(path: str | os.PathLike[str]) -> BBox | None:
    """The bounding box in a PBF/XML file header, or None when it has none (or the file is unreadable)."""
    import osmium

    try:
        box = osmium.io.Reader(str(path), osmium.osm.osm_entity_bits.NOTHING).header().box()
    except _osmium_input_errors():
        return None
    if not box.valid():
        return None
    return (box.bottom_left.lon, box.bottom_left.lat, box.top_right.lon, box.top_right.lat)


# ----------------------------------------------------------------------------- helpers
def parse_bbox(text: str) -> BBox:
    """Parse ``"W,S,E,N"`` (degrees) into a checked bbox tuple."""
    try:
        w, s, e, n = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise DataError(f"--bbox {text!r}: expected four numbers W,S,E,N (degrees)") from exc
    return check_bbox((w, s, e, n))


def check_bbox(bbox: BBox) -> BBox:
    """Validate a (west, south, east, north) box."""
    w, s, e, n = (float(v) for v in bbox)
    if not all(np.isfinite([w, s, e, n])) or not (-180 <= w < e <= 180 and -90 <= s < n <= 90):
        raise DataError(f"bbox {bbox}: expected west < east in [-180, 180] and south < north in [-90, 90]")
    return (w, s, e, n)


@dataclass(frozen=True)
class _Selection:
    """Which ways are roads: the network's classes and rules, plus extra classes (walking rules)."""

    network: str = "drive"
    extra: frozenset[str] = frozenset()
    sidewalks: bool = True

    def is_road(self, tags: Any) -> bool:
        hw = tags.get("highway")
        if tags.get("area") == "yes":
            return False
        if not self.sidewalks and hw == "footway" and tags.get("footway") in SIDEWALK_FOOTWAYS:
            return False
        if hw in NETWORK_HIGHWAYS[self.network]:
            return _is_road(tags, self.network)
        return hw in self.extra and _is_road(tags, "walk", check_class=False)

    def oneway(self, tags: Any) -> int:
        return _oneway(tags, self.network if tags.get("highway") in NETWORK_HIGHWAYS[self.network] else "walk")

    @property
    def label(self) -> str:
        """E.g. ``"network=drive extra_highways=pedestrian sidewalks=False"`` (defaults left out)."""
        text = f"network={self.network}"
        if self.extra:
            text += f" extra_highways={','.join(sorted(self.extra))}"
        return text + ("" if self.sidewalks else " sidewalks=False")


def _is_road(tags: Any, network: str, check_class: bool = True) -> bool:
    hw = tags.get("highway")
    if check_class and hw not in NETWORK_HIGHWAYS[network]:
        return False
    if tags.get("area") == "yes":
        return False
    if network.startswith("drive"):
        if tags.get("access") in _NO_ACCESS or tags.get("motor_vehicle") in _NO_ACCESS or \
                tags.get("motorcar") in _NO_ACCESS or tags.get("service") in _SKIP_SERVICE:
            return False
    elif tags.get("foot") == "no" or tags.get("access") == "private":
        return False
    return True


def _oneway(tags: Any, network: str) -> int:
    """+1 one-way along the way, -1 against it, 0 two-way (always 0 for walking)."""
    if not network.startswith("drive"):
        return 0
    ow = str(tags.get("oneway", "")).lower()
    if ow in ("yes", "true", "1"):
        return 1
    if ow in ("-1", "reverse"):
        return -1
    if ow in ("no", "false", "0", "reversible", "alternating"):
        return 0
    if tags.get("junction") in ("roundabout", "circular") or tags.get("highway") == "motorway":
        return 1
    return 0


def _inside(lonlat: np.ndarray, bbox: BBox | None) -> np.ndarray:
    if bbox is None:
        return np.ones(len(lonlat), dtype=bool)
    w, s, e, n = bbox
    return (lonlat[:, 0] >= w) & (lonlat[:, 0] <= e) & (lonlat[:, 1] >= s) & (lonlat[:, 1] <= n)


@dataclass
class _Ways:
    """Road ways as node-id runs (all nodes present and inside the bbox) plus node coordinates."""

    runs: list[np.ndarray] = field(default_factory=list)
    oneway: list[int] = field(default_factory=list)
    lonlat: dict[int, tuple[float, float]] = field(default_factory=dict)
    name: list[str] = field(default_factory=list)
    highway: list[str] = field(default_factory=list)


def _add_way(ways: _Ways, ids: np.ndarray, lonlat: np.ndarray, valid: np.ndarray, oneway: int, bbox: BBox | None,
             stats: dict[str, int], name: str = "", highway: str = "") -> None:
    """Split a way into runs of consecutive usable nodes (valid location, inside bbox)."""
    ok = valid.copy()
    ok[valid] &= _inside(lonlat[valid], bbox)
    if not valid.all():
        stats["road_ways_missing_nodes"] += 1
    if valid.any() and not ok[valid].all():
        stats["road_ways_clipped_bbox"] += 1
    if not ok.any():
        return
    # runs of True
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        if b - a >= 2:
            run = ids[a:b]
            ways.runs.append(run)
            ways.oneway.append(oneway)
            ways.name.append(name)
            ways.highway.append(highway)
            for i, nid in zip(range(a, b), run):
                ways.lonlat[int(nid)] = (float(lonlat[i, 0]), float(lonlat[i, 1]))


def _segments(ways: _Ways, proj: LocalProjection, name: str) -> RoadNetwork:
    """Cut the runs at shared nodes into a :class:`RoadNetwork`."""
    if not ways.runs:
        raise DataError(f"{name}: no roads found (empty file, wrong network type, or a bbox outside the data)")
    all_ids = np.concatenate(ways.runs)
    uniq, counts = np.unique(all_ids, return_counts=True)
    index = {int(n): i for i, n in enumerate(uniq)}
    lonlat = np.array([ways.lonlat[int(n)] for n in uniq])
    node_xy_all = proj.to_xy(lonlat[:, ::-1])
    shared = counts >= 2  # a node used twice (two ways, or a loop) ends segments
    eu, ev, geoms, oneway, names, classes = [], [], [], [], [], []
    for run, ow, nm, hw in zip(ways.runs, ways.oneway, ways.name, ways.highway):
        idx = np.fromiter((index[int(n)] for n in run), dtype=np.int64, count=len(run))
        cut = np.flatnonzero(shared[idx[1:-1]]) + 1
        bounds = np.concatenate([[0], cut, [len(idx) - 1]])
        for a, b in zip(bounds[:-1], bounds[1:]):
            seg = idx[a : b + 1]
            if ow < 0:
                seg = seg[::-1]
            g = node_xy_all[seg]
            if np.all(g[1:] == g[:-1]):
                continue  # zero-length
            eu.append(seg[0])
            ev.append(seg[-1])
            geoms.append(g)
            oneway.append(ow != 0)
            names.append(nm)
            classes.append(hw)
    # keep only end nodes, renumbered
    ends = np.unique(np.concatenate([eu, ev]))
    remap = np.full(len(uniq), -1, dtype=np.int64)
    remap[ends] = np.arange(len(ends))
    return RoadNetwork(node_xy=node_xy_all[ends], edge_u=remap[np.asarray(eu)], edge_v=remap[np.asarray(ev)],
                       edge_geometry=geoms, oneway=np.asarray(oneway, dtype=bool), to_latlon=proj.to_latlon,
                       name=name, edge_name=tuple(names), edge_highway=tuple(classes))


def _clip_rings(rings: list[np.ndarray], bbox: BBox | None, proj: LocalProjection,
                stats: dict[str, int]) -> Buildings:
    """Project building rings (lon/lat) and clip them to the bbox."""
    import shapely

    polys: list[np.ndarray] = []  # lon/lat, projected together at the end
    w = s = e = n = 0.0
    if bbox is not None:
        w, s, e, n = bbox
    for ring in rings:
        if bbox is not None:
            inside = _inside(ring, bbox)
            if not inside.any():
                lo, hi = ring.min(axis=0), ring.max(axis=0)
                if hi[0] < w or lo[0] > e or hi[1] < s or lo[1] > n:
                    continue  # wholly outside: not part of the map
            if not inside.all():
                poly = shapely.Polygon(ring)
                if not poly.is_valid:
                    poly = shapely.make_valid(poly)
                clipped = shapely.clip_by_rect(poly, w, s, e, n)
                stats["buildings_clipped_bbox"] += 1
                for part in getattr(clipped, "geoms", [clipped]):
                    if isinstance(part, shapely.Polygon) and not part.is_empty and part.area > 0:
                        polys.append(np.asarray(part.exterior.coords)[:, :2])
                continue
        polys.append(ring)
    if not polys:
        return Buildings([])
    sizes = np.array([len(p) for p in polys])
    xy = proj.to_xy(np.concatenate(polys)[:, ::-1])
    rings_xy = np.split(xy, np.cumsum(sizes)[:-1])
    # a ring with a corner the map's plane cannot hold (transverse Mercator reaches 90° of longitude from the map's
    # centre: a node at lon="91", lat="0" of a London extract projects to inf) is no building of the map
    kept = [r for r in rings_xy if np.isfinite(r).all()]
    stats["buildings_unprojectable_dropped"] += len(rings_xy) - len(kept)
    return Buildings(kept)


def _log_stats(source: str, stats: dict[str, int]) -> None:
    dropped = {k: v for k, v in stats.items() if v and ("dropped" in k or "missing" in k or "clipped" in k)}
    log.info("%s: %s", source, ", ".join(f"{k}={v}" for k, v in stats.items()))
    if dropped:
        log.warning("%s: dropped/clipped geometry: %s", source, ", ".join(f"{k}={v}" for k, v in dropped.items()))


def _new_stats() -> dict[str, int]:
    keys = ("road_ways", "road_ways_missing_nodes", "road_ways_clipped_bbox", "building_ways", "building_relations",
            "buildings_read", "building_ways_open_dropped", "buildings_unassembled_dropped",
            "buildings_clipped_bbox", "buildings_unprojectable_dropped")
    return dict.fromkeys(keys, 0)


# ------------------------------------------------------------------------------- readers
def _read_pbf(path: Path, bbox: BBox | None, sel: _Selection, stats: dict[str, int]
              ) -> tuple[_Ways, list[np.ndarray]]:
    import osmium

    ways = _Ways()
    rings: list[np.ndarray] = []
    try:
        fp = (osmium.FileProcessor(str(path)).with_locations().with_areas()
              .with_filter(osmium.filter.KeyFilter("highway", "building")))
        n_bld_rel = n_bld_closed = n_area_way = 0
        for obj in _osmium_objects(fp, path):
            if obj.is_way():
                tags = obj.tags
                if "building" in tags:
                    stats["building_ways"] += 1
                    if len(obj.nodes) < 4 or obj.nodes[0].ref != obj.nodes[-1].ref:
                        stats["building_ways_open_dropped"] += 1
                    else:
                        n_bld_closed += 1
                if "highway" in tags and sel.is_road(tags):
                    stats["road_ways"] += 1
                    ids = np.fromiter((nd.ref for nd in obj.nodes), dtype=np.int64, count=len(obj.nodes))
                    valid = np.fromiter((nd.location.valid() for nd in obj.nodes), dtype=bool, count=len(obj.nodes))
                    ll = np.array([(nd.location.lon, nd.location.lat) if v else (np.nan, np.nan)
                                   for nd, v in zip(obj.nodes, valid)], dtype=np.float64).reshape(-1, 2)
                    _add_way(ways, ids, ll, valid, sel.oneway(tags), bbox, stats, tags.get("name", ""),
                             tags.get("highway", ""))
            elif obj.is_relation():
                if "building" in obj.tags and obj.tags.get("type") == "multipolygon":
                    n_bld_rel += 1
            elif obj.is_area() and "building" in obj.tags:
                if obj.from_way():
                    n_area_way += 1
                else:
                    stats["building_relations"] += 1
                for outer in obj.outer_rings():
                    try:
                        ring = np.array([(nd.lon, nd.lat) for nd in outer], dtype=np.float64)
                    except osmium.InvalidLocationError:
                        stats["buildings_unassembled_dropped"] += 1
                        continue
                    if len(ring) >= 4:
                        rings.append(ring)
        # closed ways and relations that osmium could not make into areas (missing nodes, broken rings)
        stats["buildings_unassembled_dropped"] += max(0, n_bld_rel - stats["building_relations"])
        stats["buildings_unassembled_dropped"] += max(0, n_bld_closed - n_area_way)
    except RuntimeError as exc:  # libosmium reports corrupt/unknown input as RuntimeError
        raise DataError(f"{path}: not a readable OSM file ({exc})") from exc
    return ways, rings


def _read_xml(path: Path, bbox: BBox | None, sel: _Selection, stats: dict[str, int]
              ) -> tuple[_Ways, list[np.ndarray]]:
    """OSM XML through osmnx: the unsimplified graph gives the ways' node chains, features give buildings."""
    import warnings

    import osmnx as ox

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            g = ox.graph_from_xml(path, bidirectional=False, simplify=False, retain_all=True)
    except Exception as exc:  # osmnx/xml raise many types for bad input; all mean "unreadable"
        raise DataError(f"{path}: osmnx cannot read this OSM XML file ({exc}); "
                        "engine='osmium' reads extracts with missing nodes") from exc
    ways = _ways_from_graph(g, sel, bbox, stats)
    return ways, _buildings_from_features(lambda: ox.features_from_xml(path, tags={"building": True}), str(path),
                                          stats)


def _ways_from_graph(g: Any, sel: _Selection, bbox: BBox | None, stats: dict[str, int]) -> _Ways:
    """Road ways of an unsimplified osmnx graph (one-way ways carry edges in travel direction only)."""
    chains: dict[Any, list[tuple[int, int]]] = {}
    tags_of: dict[Any, dict[str, Any]] = {}
    for u, v, data in g.edges(data=True):
        if data.get("reversed") is True and not data.get("oneway"):
            continue  # the reverse copy osmnx adds for a two-way way: keep the way's own node order
        osmid = data.get("osmid")
        osmid = tuple(osmid) if isinstance(osmid, list) else osmid
        chains.setdefault(osmid, []).append((u, v))
        tags_of[osmid] = data
    ways = _Ways()
    for osmid, pairs in chains.items():
        data = tags_of[osmid]
        tags = {k: (v[0] if isinstance(v, list) else v) for k, v in data.items()}
        tags["oneway"] = "yes" if bool(tags.get("oneway")) else "no"
        if not sel.is_road(tags):
            continue
        one = sel.oneway(tags) != 0
        stats["road_ways"] += 1
        for chain in _chains(pairs):
            ids = np.asarray(chain, dtype=np.int64)
            ll = np.array([(g.nodes[n]["x"], g.nodes[n]["y"]) for n in chain], dtype=np.float64)
            _add_way(ways, ids, ll, _valid_lonlat(ll), 1 if one else 0, bbox, stats,
                     str(tags.get("name", "") or ""), str(tags.get("highway", "") or ""))
    return ways


def _valid_lonlat(lonlat: np.ndarray) -> np.ndarray:
    """(K,) whether each (lon, lat) is a location (:func:`maps.geodesy.on_globe`).

    osmium marks a node outside that range invalid, as if it were missing;
    osmnx passes whatever the file says (``lat="inf"``, ``lat="91"``), so its
    nodes are checked here the same way.
    """
    return on_globe(lonlat[:, ::-1])


def _chains(pairs: list[tuple[int, int]]) -> list[list[int]]:
    """Chains of node ids from directed edges of one way (both directions present for two-way ways)."""
    succ: dict[int, list[int]] = {}
    seen: set[tuple[int, int]] = set()
    for u, v in pairs:
        if (v, u) in seen:
            continue  # the reverse of a two-way edge
        seen.add((u, v))
        succ.setdefault(u, []).append(v)
    indeg: dict[int, int] = {}
    for u, vs in succ.items():
        for v in vs:
            indeg[v] = indeg.get(v, 0) + 1
    out: list[list[int]] = []
    used: set[tuple[int, int]] = set()
    starts = [u for u in succ if indeg.get(u, 0) == 0] + list(succ)
    for s in starts:
        for v0 in succ.get(s, []):
            if (s, v0) in used:
                continue
            chain = [s]
            u, v = s, v0
            while (u, v) not in used:
                used.add((u, v))
                chain.append(v)
                nxt = [w for w in succ.get(v, []) if (v, w) not in used]
                if not nxt:
                    break
                u, v = v, nxt[0]
            out.append(chain)
    return out


def _buildings_from_features(fetch: Any, where: str, stats: dict[str, int]) -> list[np.ndarray]:
    """Outer rings (lon/lat) of the building features that osmnx returns from ``fetch()``."""
    import warnings

    import shapely

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gdf = fetch()
    except Exception as exc:  # noqa: BLE001 - osmnx raises when there is no building at all: not an error
        log.info("%s: no buildings read (%s)", where, exc)
        return []
    rings = []
    for geom in gdf.geometry:
        kept = False
        for part in getattr(geom, "geoms", [geom]):
            if isinstance(part, shapely.Polygon) and not part.is_empty:
                kept = True
                ring = np.asarray(part.exterior.coords, dtype=np.float64)[:, :2]
                if _valid_lonlat(ring).all():
                    rings.append(ring)
                else:  # a node off the globe: osmium would not assemble the area either
                    stats["buildings_unassembled_dropped"] += 1
        if not kept:
            stats["building_ways_open_dropped"] += 1
    return rings


def read_osm(path: str | os.PathLike[str], bbox: BBox | None = None, network: str = "drive",
             name: str | None = None, engine: str = "osmium", extra_highways: Iterable[str] = (),
             sidewalks: bool = True) -> OsmMap:
    """Read roads and buildings of an OSM file (``.osm.pbf``, ``.osm``, ``.osm.bz2``).

    Parameters
    ----------
    path
        The OSM file.
    bbox
        Optional (west, south, east, north) box in degrees: roads are cut at it
        and buildings clipped to it.
    network
        Which roads: ``"drive"`` (default), ``"drive_service"`` or ``"walk"``.
    name
        Area name (default: the file name without its suffixes).
    engine
        ``"osmium"`` (default; pyosmium reads PBF and XML, bz2 included, and
        assembles multipolygons) or ``"osmnx"`` for XML files (osmnx's
        ``graph_from_xml`` / ``features_from_xml``; it refuses extracts whose
        ways refer to missing nodes). Both give the same network.
    extra_highways
        Further ``highway`` classes read as roads on top of the network's
        (e.g. ``("pedestrian",)``: pedestrian streets and plazas on a driving
        map); they follow the walking rules (two-way, ``foot=no`` excluded).
    sidewalks
        Keep footways tagged ``footway=sidewalk|crossing|traffic_island`` (the
        ``walk`` network has them; ``False`` keeps only footways of their own).

    Returns
    -------
    OsmMap
        Roads, buildings, the projection and the counts of what was dropped.

    Raises
    ------
    DataError
        If the file is missing, unreadable or empty, or holds no road in the bbox.
    """
    path = Path(path)
    sel = _selection(network, extra_highways, sidewalks)
    if not path.is_file():
        raise DataError(f"{path}: OSM file not found")
    if path.stat().st_size == 0:
        raise DataError(f"{path}: the OSM file is empty")
    if bbox is not None:
        bbox = check_bbox(bbox)
    if engine not in ("osmium", "osmnx"):
        raise DataError(f"engine {engine!r}: expected 'osmium' or 'osmnx'")
    name = name or path.name.split(".")[0]
    low = path.name.lower()
    stats = _new_stats()
    if not low.endswith((".pbf", ".osm", ".osm.bz2", ".xml", ".xml.bz2")):
        raise DataError(f"{path}: unknown OSM format; expected .osm.pbf, .osm or .osm.bz2")
    if engine == "osmnx" and not low.endswith(".pbf"):
        ways, rings = _read_xml(path, bbox, sel, stats)
    else:
        ways, rings = _read_pbf(path, bbox, sel, stats)
    extent = bbox or file_bbox(path)
    return _assemble(ways, rings, bbox, sel, name, str(path), stats, extent)


def _selection(network: str, extra_highways: Iterable[str], sidewalks: bool) -> _Selection:
    """Check the road selection options (before anything is read)."""
    if network not in NETWORK_HIGHWAYS:
        raise DataError(f"network {network!r}: expected one of {sorted(NETWORK_HIGHWAYS)}")
    if isinstance(extra_highways, str):
        extra_highways = [h for h in extra_highways.split(",") if h]
    extra = frozenset(str(h).strip() for h in extra_highways)
    bad = sorted(h for h in extra if not h or not h.replace("_", "").isalnum())
    if bad:
        raise DataError(f"extra_highways {bad}: expected OSM highway values such as 'pedestrian'")
    return _Selection(network=network, extra=extra - NETWORK_HIGHWAYS[network], sidewalks=bool(sidewalks))


def _assemble(ways: _Ways, rings: list[np.ndarray], bbox: BBox | None, sel: _Selection, name: str, source: str,
              stats: dict[str, int], extent: BBox | None = None) -> OsmMap:
    if not ways.runs:
        where = f" inside bbox {bbox}" if bbox is not None else ""
        raise DataError(f"{source}: no {sel.network} roads found{where} (empty file, or a bbox outside the data)")
    proj = _projection(ways, bbox)
    roads = _segments(ways, proj, name)
    buildings = _clip_rings(rings, bbox, proj, stats)
    stats["buildings_read"] = len(buildings)
    stats["road_segments"] = roads.n_edges
    stats["junctions"] = int(len(roads.junction_xy()))
    _log_stats(source, stats)
    if extent is None:
        pts = np.concatenate([np.array(list(ways.lonlat.values()))] + [r[:, :2] for r in rings])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        extent = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
    return OsmMap(roads=roads, buildings=buildings, projection=proj, bbox=bbox, stats=stats, source=source,
                  extent=extent, selection=sel.label)


def _projection(ways: _Ways, bbox: BBox | None) -> LocalProjection:
    if bbox is not None:
        return LocalProjection(lat0=(bbox[1] + bbox[3]) / 2, lon0=(bbox[0] + bbox[2]) / 2)
    ll = np.array(list(ways.lonlat.values()))
    lo, hi = ll.min(axis=0), ll.max(axis=0)
    return LocalProjection(lat0=float((lo[1] + hi[1]) / 2), lon0=float((lo[0] + hi[0]) / 2))


def read_place(place: str, network: str = "drive", name: str | None = None, extra_highways: Iterable[str] = (),
               sidewalks: bool = True) -> OsmMap:  # pragma: no cover
    """Download roads and buildings of a named place through osmnx (needs internet; not tested offline).

    The place is geocoded by Nominatim and its roads and buildings fetched from
    the Overpass API, then processed exactly like a file read by :func:`read_osm`
    (cut to the place's bounding box).
    """
    import osmnx as ox

    sel = _selection(network, extra_highways, sidewalks)
    try:
        w, s, e, n = (float(v) for v in ox.geocode_to_gdf(place).total_bounds)
        bbox = check_bbox((w, s, e, n))
        g = ox.graph_from_bbox(bbox, network_type="all", simplify=False, retain_all=True)
    except DataError:
        raise
    except Exception as exc:  # geocoding/HTTP/empty-response errors of osmnx: all mean "cannot download"
        raise DataError(f"--place {place!r}: could not geocode or download it with osmnx ({exc}); "
                        "this needs internet access") from exc
    stats = _new_stats()
    ways = _ways_from_graph(g, sel, bbox, stats)
    rings = _buildings_from_features(lambda: ox.features_from_bbox(bbox, tags={"building": True}), place, stats)
    return _assemble(ways, rings, bbox, sel, name or place, f"place:{place}", stats, bbox)
