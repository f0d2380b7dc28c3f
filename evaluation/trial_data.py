"""Inputs of the real-world dense-map trial: a cached dense OSM map around a StreetLearn area, and its routes."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.trial import TrialSequence, simulate_sequence, truth_graph
from maps.atomic import write_json
from maps.errors import DataError
from maps.location_graph import LocationGraph
from maps.streetlearn import StreetLearnArea
from maps.geodesy import haversine_m

_CACHE_VERSION = 2  # 2: raw junction distances searched to 100 m; map-definition options in the key
OFF_ROAD_M = 15.0
# The map definition chosen by evaluation.studies.bit_agreement on unionsquare5k (issue 11): pedestrian ways are
# roads and a junction bit counts junctions within 35 m. Use as dense_map(..., **CALIBRATED_MAP_OPTIONS); the
# defaults stay today's definition (the thesis' and every synthetic experiment's).
CALIBRATED_MAP_OPTIONS: dict[str, Any] = {"extra_highways": ("pedestrian",), "junction_radius_m": 35.0}


def default_cache_dir() -> Path:
    """``$MAPFILTER_CACHE`` or ``$XDG_CACHE_HOME/mapfilter`` (``~/.cache/mapfilter``)."""
    env = os.environ.get("MAPFILTER_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "mapfilter"


def _bbox_of(latlon: np.ndarray, margin_m: float) -> tuple[float, float, float, float]:
    dlat = margin_m / 111_320.0
    dlon = dlat / np.cos(np.radians(latlon[:, 0].mean()))
    return (float(latlon[:, 1].min() - dlon), float(latlon[:, 0].min() - dlat),
            float(latlon[:, 1].max() + dlon), float(latlon[:, 0].max() + dlat))


def _inside(latlon: np.ndarray, box: tuple[float, float, float, float]) -> np.ndarray:
    w, s, e, n = box
    return (latlon[:, 1] >= w) & (latlon[:, 1] <= e) & (latlon[:, 0] >= s) & (latlon[:, 0] <= n)


@dataclass(frozen=True)
class DenseMap:
    """A dense location graph cut from an OSM extract around a dataset, and where the extract ends."""

    graph: LocationGraph
    extent: tuple[float, float, float, float]
    cache_file: Path | None
    seconds_to_build: float


def dense_map(latlon: np.ndarray, osm_path: str | Path, spacing: float, radius: float = 30.0,
              cache_dir: str | Path | None = None, margin_m: float = 150.0, progress: bool = True,
              network: str = "drive", two_way: bool = False, *, extra_highways: tuple[str, ...] = (),
              sidewalks: bool = True, junctions: str = "degree", junction_turn_deg: float = 10.0,
              **bsd_options: Any) -> DenseMap:
    """Build (or load from the cache) the dense map of the extract around ``latlon``.

    ``network``, ``extra_highways`` and ``sidewalks`` pick the roads (see
    :func:`maps.osm.read_osm`); ``two_way`` lets every road be travelled both
    ways (a pedestrian, or a map whose one-way tags are newer than the
    observations); ``junctions`` / ``junction_turn_deg`` say which road nodes are
    junctions (:meth:`maps.roads.RoadNetwork.junction_mask`); ``bsd_options``
    go to :func:`maps.bsd.compute_bsd` (e.g. ``ray_length_m``,
    ``junction_radius_m``). Every option is part of the cache key and of the
    graph's ``source``.

    Raises
    ------
    DataError
        If spacing ≤ 0, or the extract does not overlap the locations.
    """
    import time

    from maps.build import build_location_graph
    from maps.osm import file_bbox, read_osm

    if not np.isfinite(spacing) or spacing <= 0:
        raise DataError(f"--spacing {spacing}: expected a positive distance in metres")
    osm_path = Path(osm_path)
    if not osm_path.is_file():
        raise DataError(f"{osm_path}: OSM file not found")
    extent = file_bbox(osm_path)
    want = _bbox_of(latlon, margin_m)
    if extent is None:
        extent = want
    box = (max(want[0], extent[0]), max(want[1], extent[1]), min(want[2], extent[2]), min(want[3], extent[3]))
    if box[0] >= box[2] or box[1] >= box[3] or not _inside(latlon, extent).any():
        raise DataError(f"{osm_path}: the extract {extent} does not overlap the dataset's locations {want}")
    st = osm_path.stat()
    extra = tuple(sorted(str(h) for h in extra_highways))
    options = {"network": network, "two_way": bool(two_way), "extra_highways": list(extra),
               "sidewalks": bool(sidewalks), "junctions": junctions, "junction_turn_deg": float(junction_turn_deg),
               **{k: bsd_options[k] for k in sorted(bsd_options)}}
    key = json.dumps([_CACHE_VERSION, str(osm_path.resolve()), st.st_size, int(st.st_mtime), [round(v, 6) for v in box],
                      float(spacing), float(radius), options])
    digest = hashlib.sha1(key.encode()).hexdigest()[:16]
    cache = None if cache_dir is None else Path(cache_dir) / f"dense-{osm_path.name.split('.')[0]}-{digest}.npz"
    if cache is not None and cache.is_file():
        return DenseMap(graph=LocationGraph.load(cache), extent=extent, cache_file=cache, seconds_to_build=0.0)
    t0 = time.perf_counter()
    osm = read_osm(osm_path, bbox=box, network=network, extra_highways=extra, sidewalks=sidewalks)
    roads = dataclasses.replace(osm.roads, oneway=np.zeros_like(osm.roads.oneway)) if two_way else osm.roads
    roads_text = f"network={network}" + (f" extra_highways={','.join(extra)}" if extra else "") + \
        ("" if sidewalks else " sidewalks=False") + (" two_way=True" if two_way else "")
    graph = build_location_graph(roads, osm.buildings, spacing=spacing, radius=radius,
                                 name=f"{osm_path.name.split('.')[0]}-dense{spacing:g}m",
                                 source=f"{osm_path} bbox={box} {roads_text}",
                                 progress=progress, junctions=junctions, junction_turn_deg=junction_turn_deg,
                                 **bsd_options)
    seconds = time.perf_counter() - t0
    if cache is not None:
        graph.save(cache)
        write_json(cache.with_suffix(".json"), {"key": json.loads(key), "n_states": graph.n_states})
    return DenseMap(graph=graph, extent=extent, cache_file=cache, seconds_to_build=seconds)


@dataclass(frozen=True)
class TrialRoutes:
    """The sequences of a dataset that lie inside the extract, and what was left out."""

    sequences: list[TrialSequence]
    route_ids: list[int]
    skipped_outside: int
    off_road_panoramas: int
    n_panoramas: int
    max_off_road_m: float


def streetlearn_sequences(area: StreetLearnArea, source: str, dense: DenseMap, simulated: Sequence[Any],
                          transitions: Sequence[Any], rng: np.random.Generator,
                          n_routes: int | None = None, bits: np.ndarray | None = None) -> TrialRoutes:
    """The published test routes as trial sequences: the real CNN bits, plus sensors simulated at the truth.

    Each sequence's first observation batch is the CNN bits of ``source``; then
    one batch per ``simulated`` observation model (e.g. a compass), simulated
    at each panorama's true pose (its position and heading; map attributes from
    the matched dense state); then one batch per transition model (odometry,
    turns, heading change) simulated along the true moves between panoramas
    (the haversine distance and the change of the panoramas' headings).

    Routes with a panorama outside the extract are skipped and counted;
    panoramas farther than 15 m from every road of the dense map are counted
    (and kept: the filter must cope). ``bits`` (one row per panorama of the
    area) replaces the CNN bits of ``source``, e.g. :func:`oracle_bits`.
    """
    from scipy.spatial import cKDTree

    if area.latlon is None:
        raise DataError(f"{area.folder}: the dataset has no coords.csv; the trial needs each panorama's lat/lon")
    table = area.observations(source)
    if table.kind != "bsd":
        raise DataError(f"--observations {source!r}: the trial takes BSD bits (bsd:<net>)")
    observed = table.query if bits is None else np.asarray(bits)
    if observed.shape != table.query.shape:
        raise DataError(f"bits: expected one row of 4 bits per panorama {table.query.shape}, got {observed.shape}")
    routes = area.test_routes if n_routes is None else area.test_routes[:n_routes]
    latlon = area.latlon
    graph = dense.graph
    assert graph.latlon is not None
    # nearest road: the dense map's states are on the road centrelines every 1–2 m
    lat0 = float(np.mean(graph.latlon[:, 0]))
    scale = np.array([111_320.0, 111_320.0 * np.cos(np.radians(lat0))])
    tree = cKDTree(graph.latlon * scale)
    match = matched_states(area, dense) if simulated else None
    sequences, ids = [], []
    skipped = off_road = n_pano = 0
    worst = 0.0
    for r, route in enumerate(routes):
        ll = latlon[route]
        if not _inside(ll, dense.extent).all():
            skipped += 1
            continue
        dist, _ = tree.query(ll * scale)
        off_road += int((dist > OFF_ROAD_M).sum())
        worst = max(worst, float(dist.max()))
        n_pano += len(route)
        steps = haversine_m(ll[:-1], ll[1:])
        truth = truth_graph(ll, area.graph.heading[route], graph, None if match is None else match[route])
        obs, between = simulate_sequence(truth, steps, simulated, transitions, rng)
        sequences.append(TrialSequence(truth_latlon=ll, observations=[observed[route], *obs], between=between,
                                       travelled_m=np.concatenate([[0.0], np.cumsum(steps)]), name=str(r),
                                       truth_heading_deg=truth.heading))
        ids.append(r)
    if not sequences:
        raise DataError(f"{area.name}: no test route lies inside the extract {dense.extent}")
    return TrialRoutes(sequences=sequences, route_ids=ids, skipped_outside=skipped, off_road_panoramas=off_road,
                       n_panoramas=n_pano, max_off_road_m=worst)


def matched_states(area: StreetLearnArea, dense: DenseMap, max_distance_m: float = OFF_ROAD_M,
                   max_heading_deg: float = 60.0, k: int = 32) -> np.ndarray:
    """(N,) the nearest dense state heading the panorama's way (within the limits) for each panorama; -1 if none."""
    from maps.matching import match_states  # the one matcher (mapfilter label-bsd uses it too)

    assert area.latlon is not None
    return match_states(dense.graph, area.latlon, area.graph.heading, max_distance_m, max_heading_deg, k).state


def oracle_bits(area: StreetLearnArea, dense: DenseMap, source: str) -> tuple[np.ndarray, int]:
    """An ORACLE: our map's bits at each panorama's matched dense state instead of the CNN bits of ``source``.

    Localising with these bounds what the filter and the map can do with
    perfect bits (an upper bound, not a result). Panoramas without a matched
    state (farther than 15 m from a road heading their way) keep their CNN
    bits; their number is returned beside the (N, 4) bits.
    """
    match = matched_states(area, dense)
    bits = np.array(area.observations(source).query, dtype=np.uint8, copy=True)
    ok = match >= 0
    bits[ok] = dense.graph.bsd[match[ok]]
    return bits, int((~ok).sum())


def labelled_bits(area: StreetLearnArea, dense: DenseMap, source: str) -> tuple[np.ndarray, np.ndarray]:
    """(map bits of the matched dense state, observed CNN bits) for every panorama with a match.

    This is the labelled table a per-bit confusion is fitted from. Fit it on a
    *different* area from the one the trial runs on: fitting on the test area
    itself leaks the answer.
    """
    match = matched_states(area, dense)
    ok = match >= 0
    return dense.graph.bsd[match[ok]], area.observations(source).query[ok]

