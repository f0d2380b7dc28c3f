"""GeoJSON (RFC 7946) outputs: the map's states, roads and buildings; a track and its posterior.

Everything here takes plain arrays and returns plain ``dict`` FeatureCollections;
:func:`write_geojson` writes one atomically. What the standard readers need,
and what this module therefore always does:

* coordinates are ``[longitude, latitude]`` in WGS84 degrees (RFC 7946 §3.1.1;
  geojson.io, QGIS/GDAL, geopandas and Leaflet all assume it), rounded to
  7 decimals (about 1 cm);
* no ``crs`` member (removed from the standard; GDAL warns on it, geojson.io
  ignores it) and no NaN/Infinity anywhere (invalid JSON): missing numbers
  are ``null``;
* polygon rings are closed and exterior rings run counter-clockwise (the
  right-hand rule of RFC 7946 §3.1.6);
* every feature has a ``kind`` property (``state``, ``road``, ``building``,
  ``truth``, ``estimate``, ``smoothed``, ``estimate_point``, ``posterior``)
  so one file can be styled or filtered by it in QGIS.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from maps.atomic import atomic_open
from maps.basemap import Basemap
from maps.errors import DataError
from maps.geodesy import check_latlon
from maps.location_graph import BSD_BIT_NAMES, LocationGraph

_DECIMALS = 7

Feature = dict[str, Any]


# ------------------------------------------------------------------- primitives
def _coords(latlon: np.ndarray) -> list[list[float]]:
    """(P, 2) lat/lon → [[lon, lat], ...] rounded."""
    a = np.round(np.asarray(latlon, dtype=np.float64)[:, ::-1], _DECIMALS)
    return a.tolist()


def _number(value: Any) -> float | int | None:
    """A JSON-safe number: None for NaN/inf/None."""
    if value is None:
        return None
    v = float(value)
    if not math.isfinite(v):
        return None
    return int(v) if isinstance(value, (int, np.integer)) else v


def feature(geometry: dict[str, Any], **properties: Any) -> Feature:
    """A GeoJSON Feature."""
    return {"type": "Feature", "geometry": geometry, "properties": properties}


def point(latlon: Sequence[float]) -> dict[str, Any]:
    """A Point geometry from one (lat, lon)."""
    return {"type": "Point", "coordinates": [round(float(latlon[1]), _DECIMALS), round(float(latlon[0]), _DECIMALS)]}


def line_string(latlon: np.ndarray) -> dict[str, Any]:
    """A LineString geometry from (P ≥ 2, 2) lat/lon."""
    return {"type": "LineString", "coordinates": _coords(latlon)}


def polygon(ring_latlon: np.ndarray) -> dict[str, Any]:
    """A Polygon from one exterior ring (lat/lon), closed and counter-clockwise."""
    ring = np.asarray(ring_latlon, dtype=np.float64)
    if not np.array_equal(ring[0], ring[-1]):
        ring = np.vstack([ring, ring[:1]])
    lon, lat = ring[:, 1], ring[:, 0]
    if np.sum(lon[:-1] * lat[1:] - lon[1:] * lat[:-1]) < 0:  # shoelace: negative = clockwise
        ring = ring[::-1]
    return {"type": "Polygon", "coordinates": [_coords(ring)]}


def feature_collection(features: Iterable[Feature], **properties: Any) -> dict[str, Any]:
    """A FeatureCollection; extra keyword arguments become foreign members (e.g. ``name``)."""
    fc: dict[str, Any] = {"type": "FeatureCollection"}
    fc.update(properties)
    fc["features"] = list(features)
    return fc


def write_geojson(target: str | os.PathLike[str], collection: Mapping[str, Any]) -> None:
    """Write a FeatureCollection atomically (compact JSON; refuses NaN, which is not JSON)."""
    if collection.get("type") != "FeatureCollection":
        raise DataError(f"{target}: expected a GeoJSON FeatureCollection, got type {collection.get('type')!r}")
    with atomic_open(target) as fh:
        json.dump(collection, fh, allow_nan=False, separators=(",", ":"))
        fh.write("\n")


# ------------------------------------------------------------------------- map
def bsd_pattern(bits: Sequence[int]) -> str:
    """The 4 bits as text in [front junction, right gap, back junction, left gap] order, e.g. ``"1010"``."""
    return "".join(str(int(b)) for b in bits)


def state_features(graph: LocationGraph, states: Sequence[int] | np.ndarray | None = None) -> list[Feature]:
    """One Point per state: ``state``, ``heading`` (degrees), ``bsd`` (e.g. ``"1010"``) and one 0/1 per bit.

    Raises
    ------
    DataError
        If the graph has no lat/lon.
    """
    if graph.latlon is None:
        raise DataError(f"graph {graph.name!r}: no lat/lon, so its states cannot be written as GeoJSON")
    idx = np.arange(graph.n_states) if states is None else np.asarray(states, dtype=np.int64)
    coords = np.round(graph.latlon[idx][:, ::-1], _DECIMALS).tolist()
    heading = np.round(graph.heading[idx], 2).tolist()
    bits = np.asarray(graph.bsd)[idx].tolist()
    out = []
    for i, c, h, b in zip(idx.tolist(), coords, heading, bits):
        props = {"kind": "state", "state": i, "heading": h, "bsd": bsd_pattern(b)}
        props.update(zip(BSD_BIT_NAMES, b))
        out.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": c}, "properties": props})
    return out


def road_features(basemap: Basemap) -> list[Feature]:
    """One LineString per road polyline (``source``: ``osm`` or ``graph``)."""
    return [feature(line_string(r), kind="road", source=basemap.roads_from) for r in basemap.roads]


def building_features(basemap: Basemap) -> list[Feature]:
    """One Polygon per building (rings of fewer than 3 distinct vertices are skipped)."""
    out = []
    for b in basemap.buildings:
        if len(np.unique(np.asarray(b), axis=0)) >= 3:
            out.append(feature(polygon(b), kind="building"))
    return out


def map_collection(graph: LocationGraph, basemap: Basemap | None = None, states: bool = True) -> dict[str, Any]:
    """The map as one FeatureCollection: states (with heading and BSD), roads and buildings.

    Parameters
    ----------
    graph
        The location graph (needs lat/lon).
    basemap
        Roads and buildings; default :meth:`Basemap.from_graph` (roads derived from the graph, no buildings).
    states
        Include one point per state (a dense map has many).
    """
    basemap = basemap if basemap is not None else Basemap.from_graph(graph)
    features: list[Feature] = []
    if states:
        features += state_features(graph)
    features += road_features(basemap) + building_features(basemap)
    return feature_collection(features, name=graph.name)


# ------------------------------------------------------------------ tracks
def track_collection(estimate_latlon: np.ndarray, truth_latlon: np.ndarray | None = None,
                     smoothed_latlon: np.ndarray | None = None, error_m: np.ndarray | None = None,
                     posterior: Mapping[int, tuple[np.ndarray, np.ndarray]] | None = None,
                     time_s: np.ndarray | None = None, name: str = "") -> dict[str, Any]:
    """A localised route as one FeatureCollection.

    Features: the ``truth``, ``estimate`` and ``smoothed`` tracks as
    LineStrings; one ``estimate_point`` per step with ``step`` (0-based),
    ``error_m`` (null where unknown), ``time_s`` and the true position; and,
    for each chosen step, the posterior as ``posterior`` points with
    ``step`` and ``weight``.

    Parameters
    ----------
    estimate_latlon
        (L, 2) estimated position per observation.
    truth_latlon, smoothed_latlon
        Optional (L, 2) true and smoothed positions (NaN rows: unknown).
    error_m
        Optional (L,) error of the estimate in metres.
    posterior
        Optional ``{step: (latlon (K, 2), weight (K,))}``.
    time_s
        Optional (L,) time of each observation.
    name
        Route name (a foreign member of the collection).

    Raises
    ------
    DataError
        On misshaped arrays, coordinates out of range, or a posterior step out of range.
    """
    est = check_latlon(estimate_latlon, "estimate_latlon")
    n = est.shape[0]
    truth = None if truth_latlon is None else check_latlon(truth_latlon, "truth_latlon", n)
    smooth = None if smoothed_latlon is None else check_latlon(smoothed_latlon, "smoothed_latlon", n)
    for arr, what in ((error_m, "error_m"), (time_s, "time_s")):
        if arr is not None and np.asarray(arr).shape != (n,):
            raise DataError(f"{what}: expected {n} values (one per step), got shape {np.asarray(arr).shape}")
    features: list[Feature] = []
    for kind, track in (("truth", truth), ("estimate", est), ("smoothed", smooth)):
        if track is None:
            continue
        ok = np.isfinite(track).all(axis=1)
        if ok.sum() >= 2:
            features.append(feature(line_string(track[ok]), kind=kind, name=name))
    for i in range(n):
        if not np.isfinite(est[i]).all():
            continue
        props: dict[str, Any] = {"kind": "estimate_point", "step": i,
                                 "error_m": None if error_m is None else _number(np.asarray(error_m)[i])}
        if time_s is not None:
            props["time_s"] = _number(np.asarray(time_s)[i])
        if truth is not None:
            props["truth_lat"], props["truth_lon"] = _number(truth[i, 0]), _number(truth[i, 1])
        if smooth is not None:
            props["smoothed_lat"], props["smoothed_lon"] = _number(smooth[i, 0]), _number(smooth[i, 1])
        features.append(feature(point(est[i]), **props))
    for step, (ll, weight) in sorted((posterior or {}).items()):
        if not 0 <= int(step) < n:
            raise DataError(f"posterior step {step}: expected a step in [0, {n})")
        ll = check_latlon(ll, f"posterior[{step}] latlon")
        w = np.asarray(weight, dtype=np.float64)
        if w.shape != (ll.shape[0],):
            raise DataError(f"posterior[{step}] weight: expected {ll.shape[0]} values, got shape {w.shape}")
        for p, wi in zip(ll, w):
            features.append(feature(point(p), kind="posterior", step=int(step), weight=_number(wi)))
    return feature_collection(features, name=name)
