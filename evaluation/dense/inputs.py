"""Inputs of a dense-map trial: the dense OSM map around an area (cached), its routes, the labelled calibration bits.

* :func:`dense_map` — the dense map of a :class:`~maps.definition.MapDefinition`
  cut from an extract around a set of positions, built once and cached;
* :func:`streetlearn_sequences` — a StreetLearn area's published test routes as
  trial sequences: the real CNN bits, other sensors simulated at the truth;
* :func:`matched_states`, :func:`oracle_bits` — each panorama's state on the
  dense map, and our map's bits there (an ORACLE);
* :class:`LabelledBits` / :func:`calibration_area` — the CNN bits of ANOTHER
  area matched to its dense map, which the bits' models are fitted on (the
  leakage rule of :mod:`evaluation.calibration.leakage` refuses the test area);
* :func:`prepare` — all of it for one setup: :class:`TrialInputs`.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.calibration.leakage import refuse_leakage
from evaluation.dense.design import CHOSEN, TrialSetup
from evaluation.dense.sequence import TrialSequence, simulate_sequence, truth_graph
from maps.atomic import write_json
from maps.definition import MapDefinition
from maps.errors import DataError
from maps.geodesy import degree_scale, haversine_m, margin_degrees
from maps.location_graph import LocationGraph
from maps.streetlearn import StreetLearnArea
from observation_models.example_compass import Compass
from observation_models.heading_change import HeadingChangeModel
from observation_models.odometry import OdometryModel
from observation_models.turns import TurnModel

_CACHE_VERSION = 2  # 2: raw junction distances searched to 100 m; map-definition options in the key
OFF_ROAD_M = 15.0
#: a panorama's matched state heads its way within this many degrees
MATCH_HEADING_DEG = 60.0


def default_cache_dir() -> Path:
    """``$MAPFILTER_CACHE`` or ``$XDG_CACHE_HOME/mapfilter`` (``~/.cache/mapfilter``)."""
    env = os.environ.get("MAPFILTER_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "mapfilter"


def _bbox_of(latlon: np.ndarray, margin_m: float) -> tuple[float, float, float, float]:
    dlat, dlon = margin_degrees(margin_m, float(latlon[:, 0].mean()))
    return (float(latlon[:, 1].min() - dlon), float(latlon[:, 0].min() - dlat),
            float(latlon[:, 1].max() + dlon), float(latlon[:, 0].max() + dlat))


def inside_box(latlon: np.ndarray, box: tuple[float, float, float, float]) -> np.ndarray:
    """(K,) whether each lat/lon lies inside the box (W, S, E, N), edges included."""
    w, s, e, n = box
    return (latlon[:, 1] >= w) & (latlon[:, 1] <= e) & (latlon[:, 0] >= s) & (latlon[:, 0] <= n)


@dataclass(frozen=True)
class DenseMap:
    """A dense location graph cut from an OSM extract around a dataset, and where the extract ends."""

    graph: LocationGraph
    extent: tuple[float, float, float, float]
    cache_file: Path | None
    seconds_to_build: float


def dense_map(latlon: np.ndarray, osm_path: str | Path, definition: MapDefinition,
              cache_dir: str | Path | None = None, margin_m: float = 150.0, progress: bool = True) -> DenseMap:
    """Build (or load from the cache) the dense map of ``definition`` in the extract around ``latlon``.

    The roads, junctions and bits follow ``definition``
    (:class:`maps.definition.MapDefinition`); every field is part of the cache
    key and of the graph's ``source``.

    Raises
    ------
    DataError
        A definition its checks refuse, or an extract that does not overlap the locations.
    """
    import time

    from maps.build import build_location_graph
    from maps.osm import file_bbox, read_osm

    definition.check()
    spacing, radius = definition.spacing_m, definition.radius_m
    osm_path = Path(osm_path)
    if not osm_path.is_file():
        raise DataError(f"{osm_path}: OSM file not found")
    extent = file_bbox(osm_path)
    want = _bbox_of(latlon, margin_m)
    if extent is None:
        extent = want
    box = (max(want[0], extent[0]), max(want[1], extent[1]), min(want[2], extent[2]), min(want[3], extent[3]))
    if box[0] >= box[2] or box[1] >= box[3] or not inside_box(latlon, extent).any():
        raise DataError(f"{osm_path}: the extract {extent} does not overlap the dataset's locations {want}")
    st = osm_path.stat()
    key = json.dumps([_CACHE_VERSION, str(osm_path.resolve()), st.st_size, int(st.st_mtime), [round(v, 6) for v in box],
                      float(spacing), float(radius), definition.cache_options()])
    digest = hashlib.sha1(key.encode()).hexdigest()[:16]
    cache = None if cache_dir is None else Path(cache_dir) / f"dense-{osm_path.name.split('.')[0]}-{digest}.npz"
    if cache is not None and cache.is_file():
        return DenseMap(graph=LocationGraph.load(cache), extent=extent, cache_file=cache, seconds_to_build=0.0)
    t0 = time.perf_counter()
    osm = read_osm(osm_path, bbox=box, **definition.osm_options())
    graph = build_location_graph(definition.roads(osm.roads), osm.buildings, spacing=spacing, radius=radius,
                                 name=f"{osm_path.name.split('.')[0]}-dense{spacing:g}m",
                                 source=f"{osm_path} bbox={box} {definition.roads_text()}",
                                 progress=progress, **definition.build_options())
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
    scale = degree_scale(float(np.mean(graph.latlon[:, 0])))
    tree = cKDTree(graph.latlon * scale)
    match = matched_states(area, dense) if simulated else None
    sequences, ids = [], []
    skipped = off_road = n_pano = 0
    worst = 0.0
    for r, route in enumerate(routes):
        ll = latlon[route]
        if not inside_box(ll, dense.extent).all():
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
                   max_heading_deg: float = MATCH_HEADING_DEG, k: int = 32) -> np.ndarray:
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


@dataclass(frozen=True)
class LabelledBits:
    """The labelled CNN bits of the calibration area: observed bits at panoramas matched to its dense map."""

    area: str
    osm: str
    graph: LocationGraph
    states: np.ndarray
    observed: np.ndarray
    pair_states: np.ndarray | None = None
    pair_observed: np.ndarray | None = None

    @property
    def map_bits(self) -> np.ndarray:
        return self.graph.bsd[self.states]


@dataclass
class TrialInputs:
    """Everything a design runs on: the test area's dense map and routes, the calibration table."""

    setup: TrialSetup
    area: StreetLearnArea
    osm: Path
    dense: DenseMap
    routes: TrialRoutes
    simulated_observations: list[Any]
    simulated_transitions: list[Any]
    calibration: LabelledBits | None
    map_definition: MapDefinition = CHOSEN.map
    oracle_unmatched: int | None = None


def _check_calibration_area(test: StreetLearnArea, other: StreetLearnArea) -> None:
    """Refuse a calibration area that holds panoramas of the test area (the leakage rule), or has no positions."""
    refuse_leakage(test, other, "--calibrate-on")
    if other.latlon is None:
        raise DataError(f"{other.folder}: --calibrate-on needs an area with coords.csv")


def prepare(setup: TrialSetup, dataset: str | Path, osm: str | Path,
            calibrate_on: tuple[str | Path, str | Path] | None = None, cache_dir: str | Path | None = None,
            progress: bool = True, map_definition: MapDefinition = CHOSEN.map) -> TrialInputs:
    """Load the area, build (or load) its dense map, simulate the routes' sensors, label the calibration bits.

    ``map_definition`` is the dense map's (a design's ``map``; default the chosen design's).

    Raises
    ------
    DataError
        Bad setup values, an area without coordinates, a calibration area that shares panoramas with the
        test area (leakage), an extract that misses the area.
    """
    setup.check()
    map_definition.check()
    area = StreetLearnArea(dataset)
    if area.latlon is None:
        raise DataError(f"{area.folder}: the dataset has no coords.csv; the trial needs each panorama's lat/lon")
    if calibrate_on is not None:  # refused before the (long) map builds
        _check_calibration_area(area, StreetLearnArea(calibrate_on[0]))
    dense = map_around(area.latlon, osm, map_definition, setup.bbox, cache_dir, progress)
    sim_obs: list[Any] = [Compass(setup.compass_deg)] if setup.compass_deg else []
    sim_obs += list(setup.user_observation_models)
    sim_between: list[Any] = [OdometryModel(sigma_rel=setup.odometry_noise, sigma_min_m=0.0)]
    if setup.turns != "none":
        sim_between.append(TurnModel(setup.turns, 0.0, setup.threshold))
    if setup.heading_change_deg:
        sim_between.append(HeadingChangeModel(setup.heading_change_deg))
    sim_between += list(setup.user_transition_models)
    bits, unmatched = (oracle_bits(area, dense, setup.observations) if setup.oracle_bits else (None, None))
    routes = streetlearn_sequences(area, setup.observations, dense, sim_obs, sim_between,
                                   np.random.default_rng(setup.seed), setup.n_routes, bits=bits)
    calibration = (None if calibrate_on is None
                   else calibration_area(calibrate_on[0], calibrate_on[1], setup, map_definition, cache_dir,
                                         progress))  # checked above
    return TrialInputs(setup=setup, area=area, osm=Path(osm), dense=dense, routes=routes,
                       simulated_observations=sim_obs, simulated_transitions=sim_between, calibration=calibration,
                       oracle_unmatched=unmatched, map_definition=map_definition)


def map_around(latlon: np.ndarray | None, osm: str | Path, definition: MapDefinition,
               bbox: tuple[float, float, float, float] | None, cache_dir: str | Path | None,
               progress: bool = True) -> DenseMap:
    """The dense map of ``definition`` around ``latlon`` (150 m margin), or exactly ``bbox`` (W, S, E, N)."""
    margin = 150.0
    if bbox is not None:  # the two corners, no margin: exactly the box given
        w, s_, e, n = bbox
        latlon, margin = np.array([[s_, w], [n, e]]), 0.0
    if latlon is None:
        raise DataError("--sequence: no file has lat/lon to place the map: give --bbox W,S,E,N")
    return dense_map(latlon, osm, definition, cache_dir, margin_m=margin, progress=progress)


def calibration_area(dataset: str | Path, osm: str | Path, setup: TrialSetup, definition: MapDefinition,
                     cache_dir: str | Path | None, progress: bool = True,
                     test: StreetLearnArea | None = None) -> LabelledBits:
    """The labelled CNN bits of a calibration area on its dense map of ``definition``.

    ``test``: the area under test, refused if ``dataset`` shares its panoramas (leakage).
    """
    other = StreetLearnArea(dataset)
    if test is not None:
        _check_calibration_area(test, other)
    elif other.latlon is None:
        raise DataError(f"{other.folder}: --calibrate-on needs an area with coords.csv")
    assert other.latlon is not None
    other_dense = map_around(other.latlon, osm, definition, None, cache_dir, progress)  # its own extent
    match = matched_states(other, other_dense)
    ok = match >= 0
    observed = other.observations(setup.observations).query
    # consecutive panoramas of the published routes, both matched: the bits' error runs
    routes = other.test_routes
    a, b = routes[:, :-1].ravel(), routes[:, 1:].ravel()
    both = ok[a] & ok[b]
    return LabelledBits(area=other.name, osm=str(osm), graph=other_dense.graph, states=match[ok],
                       observed=observed[ok], pair_states=np.stack([match[a[both]], match[b[both]]], axis=1),
                       pair_observed=np.stack([observed[a[both]], observed[b[both]]], axis=1))
