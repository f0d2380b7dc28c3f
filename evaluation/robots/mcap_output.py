"""Results the robotics viewers open: one localised route as an MCAP file, for Foxglove (and Rerun).

Written with the ``mcap`` library, JSON message encoding, each channel with
its JSON Schema (Foxglove's schema names where one exists, so Foxglove's Map
panel draws them). Every message is stamped — MCAP log and publish time, and
the ``timestamp`` field — with its observation's time:

===============  ======================  ================================================================
topic            schema                  one message per observation (``/map``: once)
===============  ======================  ================================================================
``/truth``       ``foxglove.LocationFix``  the true position (observations that have one)
``/estimate``    ``foxglove.LocationFix``  the filter's estimate (the best mode's mean)
``/smoothed``    ``foxglove.LocationFix``  the metric smoother's estimate (when it ran)
``/posterior``   ``foxglove.GeoJSON``      the ``POSTERIOR_POINTS`` most probable states as Points, with
                                           ``probability`` and ``state``
``/map``         ``foxglove.GeoJSON``      the roads (and buildings where the map has them), at the first
                                           observation's time
``/bits``        ``mapfilter.Bits``        the observed bits and the map's bits at the estimate's state
``/error``       ``mapfilter.Error``       the estimate's (and the smoothed estimate's) distance to the truth
===============  ======================  ================================================================

A metadata record ``mapfilter`` says what ran and where the times came from.
The times of a sequence file are its ``time`` column (the bag's clock for a
file from ``import-bag``, so the results line up with the robot's own bag);
a StreetLearn route has no clock and gets the sequence converter's
(distance travelled at 1.4 m/s); a live stream without times gets one
second per observation — the last two are printed and recorded.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from maps.atomic import atomic_path
from maps.errors import DataError
from maps.geodesy import haversine_m

POSTERIOR_POINTS = 100  # the heaviest states per observation on /posterior
COLORS = {"truth": (0.13, 0.63, 0.27, 1.0), "estimate": (0.84, 0.15, 0.16, 1.0), "smoothed": (1.0, 0.5, 0.05, 1.0)}
BIT_NAMES = ("front_junction", "right_gap", "back_junction", "left_gap")

_TIME = {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                           "nsec": {"type": "integer", "minimum": 0,
                                                                    "maximum": 999_999_999}}}
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.LocationFix": {
        "title": "foxglove.LocationFix", "description": "A navigation satellite fix", "type": "object",
        "properties": {
            "timestamp": _TIME, "frame_id": {"type": "string"}, "latitude": {"type": "number"},
            "longitude": {"type": "number"}, "altitude": {"type": "number"},
            "position_covariance": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9},
            "position_covariance_type": {"type": "integer", "minimum": 0, "maximum": 3},
            "color": {"type": "object", "title": "foxglove.Color",
                      "properties": {c: {"type": "number"} for c in "rgba"}}}},
    "foxglove.GeoJSON": {
        "title": "foxglove.GeoJSON", "description": "GeoJSON data for annotating maps", "type": "object",
        "properties": {"geojson": {"type": "string", "description": "GeoJSON data encoded as a UTF-8 string"}}},
    "mapfilter.Bits": {
        "title": "mapfilter.Bits", "type": "object",
        "description": "BSD bits [front junction, right gap, back junction, left gap]: observed and the map's at "
                       "the estimate's state",
        "properties": {"timestamp": _TIME, "step": {"type": "integer"}, "state": {"type": "integer"},
                       "observed": {"type": ["array", "null"], "items": {"type": "integer"}},
                       "map": {"type": "array", "items": {"type": "integer"}},
                       "agree": {"type": ["integer", "null"]},
                       **{n: {"type": "integer"} for n in BIT_NAMES},
                       **{f"observed_{n}": {"type": ["integer", "null"]} for n in BIT_NAMES}}},
    "mapfilter.Error": {
        "title": "mapfilter.Error", "type": "object", "description": "Distance of the estimates to the truth, metres",
        "properties": {"timestamp": _TIME, "step": {"type": "integer"}, "error_m": {"type": "number"},
                       "smoothed_error_m": {"type": ["number", "null"]}}},
}


def _ns(seconds: float) -> int:
    return round(float(seconds) * 1e9)


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def location_fix(ns: int, latlon: Sequence[float], kind: str) -> dict[str, Any]:
    """A ``foxglove.LocationFix`` message (covariance unknown)."""
    r, g, b, a = COLORS[kind]
    return {"timestamp": _stamp(ns), "frame_id": kind, "latitude": round(float(latlon[0]), 9),
            "longitude": round(float(latlon[1]), 9), "altitude": 0.0, "position_covariance": [0.0] * 9,
            "position_covariance_type": 0, "color": {"r": r, "g": g, "b": b, "a": a}}


def check_times(time_s: np.ndarray, n: int) -> np.ndarray:
    """(n,) finite times ≥ 0 in seconds (MCAP stamps are unsigned nanoseconds); DataError otherwise."""
    t = np.asarray(time_s, dtype=np.float64)
    if t.shape != (n,) or not np.isfinite(t).all():
        raise DataError(f"MCAP: expected {n} finite observation times, got shape {t.shape}")
    if (t < 0).any():
        raise DataError(f"MCAP: observation time {t.min():g} s is before 1970; MCAP stamps are nanoseconds >= 0 "
                        "(shift the sequence's time column)")
    return t


def write_route_mcap(target: str | os.PathLike[str], estimate_latlon: np.ndarray, time_s: np.ndarray, *,
                     truth_latlon: np.ndarray | None = None, smoothed_latlon: np.ndarray | None = None,
                     posterior: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
                     map_collection: Mapping[str, Any] | None = None, states: np.ndarray | None = None,
                     map_bits: np.ndarray | None = None, observed_bits: np.ndarray | None = None,
                     metadata: Mapping[str, str] | None = None) -> Path:
    """Write one route (module docstring) atomically; returns the target.

    Parameters
    ----------
    estimate_latlon
        (L, 2) the estimate after each observation.
    time_s
        (L,) the observations' times, seconds ≥ 0 (the stamps).
    truth_latlon, smoothed_latlon
        Optional (L, 2); rows with NaN are left out.
    posterior
        Optional per observation (lat/lon (K, 2), probability (K,)) of the most probable states.
    map_collection
        Optional GeoJSON FeatureCollection of the map (roads, buildings).
    states, map_bits, observed_bits
        Optional (L,) estimate state, (L, 4) the map's bits there, (L, 4) the observed bits: ``/bits``.
    metadata
        The ``mapfilter`` metadata record (strings).
    """
    from mcap.writer import Writer

    from mapfilter import __version__

    est = np.asarray(estimate_latlon, dtype=np.float64)
    n = len(est)
    t = check_times(time_s, n)
    ns = [_ns(v) for v in t]
    with atomic_path(target, suffix=".mcap") as tmp, open(tmp, "wb") as fh:
        writer = Writer(fh)
        writer.start(profile="", library=f"mapfilter {__version__}")
        schema_ids = {name: writer.register_schema(name, "jsonschema", json.dumps(s).encode())
                      for name, s in SCHEMAS.items()}
        channels: dict[str, int] = {}

        def put(topic: str, schema: str, stamp: int, message: Mapping[str, Any]) -> None:
            if topic not in channels:
                channels[topic] = writer.register_channel(topic, "json", schema_ids[schema])
            writer.add_message(channels[topic], log_time=stamp, publish_time=stamp,
                               data=json.dumps(message, allow_nan=False, separators=(",", ":")).encode())

        if map_collection is not None:
            put("/map", "foxglove.GeoJSON", ns[0], {"geojson": json.dumps(map_collection, allow_nan=False)})
        truth = None if truth_latlon is None else np.asarray(truth_latlon, dtype=np.float64)
        smooth = None if smoothed_latlon is None else np.asarray(smoothed_latlon, dtype=np.float64)
        for m in range(n):
            if truth is not None and np.isfinite(truth[m]).all():
                put("/truth", "foxglove.LocationFix", ns[m], location_fix(ns[m], truth[m], "truth"))
            if np.isfinite(est[m]).all():
                put("/estimate", "foxglove.LocationFix", ns[m], location_fix(ns[m], est[m], "estimate"))
            if smooth is not None and np.isfinite(smooth[m]).all():
                put("/smoothed", "foxglove.LocationFix", ns[m], location_fix(ns[m], smooth[m], "smoothed"))
            if posterior is not None:
                put("/posterior", "foxglove.GeoJSON", ns[m], {"geojson": _posterior_geojson(m, *posterior[m])})
            if map_bits is not None and states is not None:
                put("/bits", "mapfilter.Bits", ns[m], _bits_message(ns[m], m, int(states[m]), map_bits[m],
                                                                      None if observed_bits is None
                                                                      else observed_bits[m]))
            if truth is not None and np.isfinite(truth[m]).all() and np.isfinite(est[m]).all():
                s_err = (None if smooth is None or not np.isfinite(smooth[m]).all()
                         else round(float(haversine_m(smooth[m], truth[m])), 4))
                put("/error", "mapfilter.Error", ns[m], {"timestamp": _stamp(ns[m]), "step": m,
                                                         "error_m": round(float(haversine_m(est[m], truth[m])), 4),
                                                         "smoothed_error_m": s_err})
        writer.add_metadata("mapfilter", {str(k): str(v) for k, v in (metadata or {}).items()})
        writer.finish()
    return Path(target)


def _posterior_geojson(step: int, latlon: np.ndarray, probability: np.ndarray) -> str:
    from maps.geojson import feature, feature_collection, point

    p = np.asarray(probability, dtype=np.float64)
    order = np.argsort(-p, kind="stable")[:POSTERIOR_POINTS]
    feats = [feature(point(latlon[i]), kind="posterior", step=step, probability=round(float(p[i]), 6))
             for i in order if np.isfinite(p[i])]
    return json.dumps(feature_collection(feats), allow_nan=False, separators=(",", ":"))


def _bits_message(ns: int, step: int, state: int, map_bits: np.ndarray, observed: np.ndarray | None
                  ) -> dict[str, Any]:
    mb = [int(b) for b in np.asarray(map_bits).reshape(4)]
    ob = None if observed is None else [int(b) for b in np.asarray(observed).reshape(4)]
    msg: dict[str, Any] = {"timestamp": _stamp(ns), "step": step, "state": state, "map": mb, "observed": ob,
                           "agree": None if ob is None else int(sum(a == b for a, b in zip(mb, ob)))}
    msg.update(zip(BIT_NAMES, mb))
    msg.update({f"observed_{k}": (None if ob is None else v) for k, v in zip(BIT_NAMES, ob or [None] * 4)})
    return msg


def _map_collection(basemap: Any) -> dict[str, Any]:
    from maps.geojson import building_features, feature_collection, road_features

    return feature_collection(road_features(basemap) + building_features(basemap), name=basemap.name)


def _posterior(run: Any, graph: Any) -> list[tuple[np.ndarray, np.ndarray]] | None:
    if run.posterior_top is None:
        return None
    return [(graph.latlon[s], np.asarray(w, dtype=np.float64)) for s, w in run.posterior_top]


# --------------------------------------------------------------------- the commands' calls
def trial_mcap(args: Any, dense: Any, runs: Sequence[Any], sequences: Sequence[Any], payload: Mapping[str, Any],
               definition: Any) -> None:
    """``trial --mcap FILE``: the route of ``--html-route`` (its posterior kept), as :func:`write_route_mcap`."""
    from evaluation.dense.sequence_files import WALKING_SPEED_M_S, read_sequence
    from maps.basemap import Basemap
    from maps.osm import read_osm

    k = args.html_route
    run, seq, graph = runs[k], sequences[k], dense.graph
    if args.sequence:
        time_s = read_sequence(args.sequence[k]).time_s
        clock = f"the time column of {args.sequence[k]}"
    else:
        time_s = np.asarray(seq.travelled_m, dtype=np.float64) / WALKING_SPEED_M_S
        clock = (f"distance travelled at {WALKING_SPEED_M_S:g} m/s (a StreetLearn route has no clock; the sequence "
                 "converter's)")
        print(f"MCAP times: {clock}")
    lat, lon = graph.latlon[:, 0], graph.latlon[:, 1]
    bbox = (float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max()))
    basemap = Basemap.from_osm(read_osm(args.osm, bbox=bbox, **definition.osm_options()))  # the trial's roads
    truth = np.asarray(seq.truth_latlon, dtype=np.float64)
    write_route_mcap(args.mcap, run.estimate_latlon, time_s, truth_latlon=truth if np.isfinite(truth).any() else None,
                     smoothed_latlon=run.smoothed_latlon, posterior=_posterior(run, graph),
                     map_collection=_map_collection(basemap), states=run.estimate_state,
                     map_bits=graph.bsd[run.estimate_state], observed_bits=np.asarray(seq.observations[0]),
                     metadata={"command": "trial", "route": seq.name or str(k), "method": args.method,
                               "dataset": str(payload.get("dataset", "")), "map": f"{graph.n_states} states",
                               "times": clock})
    print(f"mcap -> {args.mcap} (route {seq.name or k}: {seq.length} observations)")


def localise_mcap(target: str, live: Any, graph: Any, observations: Sequence[str]) -> None:
    """``localise --mcap FILE``: the live run (estimates, smoothed estimates, kept posterior, bits), after the stream."""
    from maps.basemap import Basemap

    recs = live.records
    times = [r["time"] for r in recs]
    if None in times:
        time_s = np.arange(len(recs), dtype=np.float64)
        clock = "one second per observation (the stream gave no time)"
        print(f"mapfilter localise: MCAP times: {clock}", file=sys.stderr)
    else:
        time_s = np.array(times, dtype=np.float64)
        clock = "the stream's time values"
    est = np.array([[r["lat"], r["lon"]] for r in recs])
    smoothed = (np.array([[r.get("smoothed_lat", np.nan), r.get("smoothed_lon", np.nan)] for r in recs])
                if any("smoothed_lat" in r for r in recs) else None)
    states = np.array([r["state"] for r in recs], dtype=np.int64)
    post = [(graph.latlon[s], np.asarray(w, dtype=np.float64)) for s, w in live.top] if live.top else None
    write_route_mcap(target, est, time_s, smoothed_latlon=smoothed, posterior=post,
                     map_collection=_map_collection(Basemap.from_graph(graph)), states=states,
                     map_bits=graph.bsd[states], observed_bits=_observed_bits(live, len(recs)),
                     metadata={"command": "localise", "observations": ", ".join(observations),
                               "map": f"{graph.name}: {graph.n_states} states", "times": clock})


def _observed_bits(live: Any, n: int) -> np.ndarray | None:
    """The first observation model's observations when they are BSD bits (as the viewer page shows them)."""
    single = len(live.filt.observation_models) == 1
    try:
        first = [o if single else o[0] for o in live.observed]
        arr = np.asarray(first, dtype=np.float64)
    except (TypeError, ValueError, IndexError):
        return None
    return arr.astype(np.uint8) if arr.shape == (n, 4) and np.isin(arr, (0, 1)).all() else None
