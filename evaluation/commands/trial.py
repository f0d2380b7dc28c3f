"""``mapfilter trial``: real observations localised on a dense map built from OpenStreetMap, scored by distance.

Two inputs: a StreetLearn area (``--dataset``: the published test routes'
real CNN bits, other sensors simulated at the panoramas' true poses), or a
user's own recorded routes (``--sequence FILE``, repeatable: everything from
the recording, :mod:`evaluation.recorded`). The same filters, scores, JSON,
plots, GeoJSON and viewer page for both.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.arguments import (cache_dir, existing_dir, existing_file, existing_path, float_in, int_in, non_negative_float,
                                  output_figure, output_file, positive_float, positive_int, seed, turn_threshold)
from evaluation.evaluate import default_turn_threshold
from evaluation.model_specs import load_models
from evaluation.trial import format_scores, odometry_reach, score, score_estimates, smooth_run
from evaluation.trial_data import default_cache_dir, dense_map, labelled_bits, streetlearn_sequences
from evaluation.trial_plots import plot_trial
from mapfilter import HistogramFilter, OdometryMotion, ParticleFilter
from maps.atomic import write_json
from maps.errors import DataError
from maps.osm import parse_bbox
from maps.streetlearn import StreetLearnArea, shares_panoramas
from observation_models.base import ObservationModel, TransitionModel
from observation_models.bsd import ConfusionBSDModel
from observation_models.example_compass import Compass
from observation_models.heading_change import HeadingChangeModel
from observation_models.odometry import OdometryModel
from observation_models.turns import TurnModel

#: the filter's odometry model: more tolerant than the simulated sensor (10 %), with a 2 m floor
FILTER_ODOMETRY = {"sigma_rel": 0.15, "sigma_min_m": 2.0}
FILTER_TURN_ERROR = 0.05
JUMP_PROBABILITY = 1e-3

NAME = "trial"
HELP = "Dense-map trial: a StreetLearn area's CNN bits, in route order, localised on a 1-2 m OSM map (scored <= 5 m)."


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter trial``."""
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--dataset", type=existing_dir, help="StreetLearn area folder (needs coords.csv)")
    src.add_argument("--sequence", type=existing_file, action="append", metavar="FILE",
                     help="a recorded route (CSV or JSON Lines, docs/sequences.md), repeatable")
    p.add_argument("--osm", type=existing_file, required=True, help="OpenStreetMap extract covering (part of) the area")
    p.add_argument("--bbox", default=None, metavar="W,S,E,N",
                   help="the dense map's extent (default: the dataset's panoramas or the sequences' GPS fixes)")
    p.add_argument("--bsd-model", type=existing_file, default=None,
                   help="--sequence rows with images: the trained BSD model (train-bsd) that turns views into bits")
    p.add_argument("--distance-from-gps", type=non_negative_float, default=None, metavar="NOISE",
                   help="--sequence without a distance column: the distance between GPS fixes × (1 + NOISE·N(0,1))")
    p.add_argument("--observations", default="bsd:resnet18", help="bsd:<net>")
    p.add_argument("--spacing", type=positive_float, default=2.0, help="metres between dense map locations")
    p.add_argument("--radius", type=positive_float, default=30.0, help="BSD radius in metres")
    p.add_argument("--method", default="bayes", choices=("bayes", "particle"))
    p.add_argument("--turns", default="lr", choices=("none", "binary", "lr"))
    p.add_argument("--turn-threshold", type=turn_threshold, default=None, help="degrees (default 30 binary, 60 lr)")
    p.add_argument("--odometry-noise", type=non_negative_float, default=0.1,
                   help="relative std of the measured distance")
    p.add_argument("--q", type=float_in(0.5, 1.0, lo_open=True, hi_open=True, what="a classifier accuracy in (0.5, 1)"),
                   default=None,
                   help="BSD accuracy q for every bit (default: per-bit confusion fitted on --calibrate-on)")
    p.add_argument("--calibrate-on", nargs=2, type=existing_path, metavar=("DATASET", "OSM"), default=None,
                   help="fit the per-bit confusion on ANOTHER area and its extract (never the test area)")
    p.add_argument("--two-way", action="store_true", help="let every road be travelled both ways")
    p.add_argument("--compass", type=positive_float, default=None, metavar="SIGMA_DEG",
                   help="add a SIMULATED compass: each panorama's heading plus von Mises noise of SIGMA degrees")
    p.add_argument("--heading-change", type=positive_float, default=None, metavar="SIGMA_DEG",
                   help="add a SIMULATED heading-change sensor: the change of the panoramas' headings between "
                        "observations plus noise of SIGMA degrees")
    p.add_argument("--sensor", action="append", default=[], metavar="SPEC",
                   help="add a simulated observation model (registered name or module:Class[:json]), repeatable")
    p.add_argument("--between-sensor", action="append", default=[], metavar="SPEC",
                   help="add a simulated transition model (registered name or module:Class[:json]), repeatable")
    p.add_argument("--particles", type=positive_int, default=20_000)
    p.add_argument("--routes", type=positive_int, default=None, help="first N published test routes (default all)")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--cache-dir", type=cache_dir, default=str(default_cache_dir()),
                   help=f"dense-map cache (default {default_cache_dir()})")
    p.add_argument("--json", type=output_file, required=True, help="write the scores here")
    p.add_argument("--plot", type=output_figure, help="error against distance travelled (PNG)")
    p.add_argument("--geojson", type=output_file, help="tracks (truth, estimate, smoothed, per-step error) of every "
                                                         "route and the posterior of the --html route (GeoJSON)")
    p.add_argument("--html", type=output_file, help="offline viewer page of one route (slider, posterior, bits)")
    p.add_argument("--html-route", type=int_in(0), default=0, metavar="INDEX",
                   help="which route the viewer page and the GeoJSON posterior show (default the first)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="dask.distributed scheduler (e.g. tcp://host:8786): the routes run on its workers")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    """Run the trial and write the JSON (and plot, GeoJSON, viewer page)."""
    from tqdm import tqdm

    from evaluation.experiments.runner import Runner
    from evaluation.fanout import localise_all

    runner = Runner(scheduler=args.scheduler)  # an unreachable scheduler is refused before the map is built
    t_start = time.perf_counter()
    users_obs = load_models(args.sensor, ObservationModel)
    users_between = load_models(args.between_sensor, TransitionModel)
    box = parse_bbox(args.bbox) if args.bbox else None
    cache = Path(args.cache_dir) if args.cache_dir else default_cache_dir()
    threshold = default_turn_threshold(args.turns, True) if args.turn_threshold is None else args.turn_threshold
    if args.dataset:
        inputs = _dataset_inputs(args, box, cache, threshold, users_obs, users_between)
    else:
        inputs = _recorded_inputs(args, box, cache, threshold, users_obs, users_between)
    dense, sequences = inputs["dense"], inputs["sequences"]
    if args.html_route >= len(sequences):
        raise DataError(f"--html-route {args.html_route}: expected 0 … {len(sequences) - 1} ({len(sequences)} routes)")
    # the filter: the calibrated bits, the other observation models, odometry, turns, heading change
    filt_between: list = [OdometryModel(**FILTER_ODOMETRY)]
    if args.turns != "none":
        filt_between.append(TurnModel(args.turns, FILTER_TURN_ERROR, threshold))
    if args.heading_change:
        filt_between.append(HeadingChangeModel(args.heading_change))
    filt_between += users_between
    print(f"calibration of the {inputs['observations']} bits: {inputs['calibration']}")
    motion = OdometryMotion(max_distance_m=odometry_reach(sequences, filt_between[0], args.spacing),
                            jump_probability=JUMP_PROBABILITY)
    models = [inputs["bits_model"], *inputs["other_models"]]
    if args.method == "bayes":
        filt = HistogramFilter(dense.graph, models, filt_between, motion)
    else:
        filt = ParticleFilter(dense.graph, models, args.particles, filt_between, motion, seed=args.seed)
    keep = 300 if (args.html or args.geojson) else 0
    t0 = time.perf_counter()
    with runner:
        runs = localise_all(filt, sequences, runner, keep, args.html_route, progress=not args.quiet,
                            desc=f"trial ({args.method})")
    filtering = time.perf_counter() - t0
    t1 = time.perf_counter()
    compass = (1, args.compass) if args.compass else None  # the compass is the first observation after the bits
    heading_change = (len(filt_between) - len(users_between) - 1, args.heading_change) if args.heading_change else None
    for run_, seq in tqdm(list(zip(runs, sequences)), desc="smoothing", unit="route", disable=args.quiet):
        run_.smoothed_latlon = smooth_run(run_, seq, dense.graph, 0, compass, heading_change)
    smoothing = time.perf_counter() - t1
    scored = bool(np.isfinite(np.concatenate([s.truth_latlon for s in sequences])).all())
    payload: dict[str, Any] = {"dataset": inputs["name"], "osm": str(args.osm), "method": args.method,
                               "spacing_m": args.spacing, "n_routes": len(sequences)}
    errors = travelled = smoothed_errors = None
    if scored:
        scores = score(runs, sequences)
        errors, travelled = scores.pop("errors_m"), scores.pop("travelled_m")
        scores.pop("localised_at_m")
        smoothed_errors = score_estimates([r.smoothed_latlon for r in runs], sequences).errors_m
        payload.update(scores)
    else:
        payload["scored"] = "no: some sequence has no ground truth (lat/lon)"
        payload["estimates_latlon"] = [np.round(r.estimate_latlon, 7).tolist() for r in runs]
    payload.update({
        "turns": args.turns, "turn_threshold_deg": threshold, "observations": inputs["observations"],
        "odometry_noise": args.odometry_noise, "calibration": inputs["calibration"],
        "tpr": [round(float(v), 4) for v in inputs["tpr"]], "tnr": [round(float(v), 4) for v in inputs["tnr"]],
        "sensors": inputs["sensors"],
        "filter": {"observation_models": [repr(m) for m in models], "transition_models": [repr(m) for m in filt_between],
                   "motion": repr(motion)},
        **inputs["extra"],
        "map": {"n_states": dense.graph.n_states, "n_edges": dense.graph.n_edges,
                "cache": None if dense.cache_file is None else str(dense.cache_file),
                "seconds_to_build": round(dense.seconds_to_build, 2)},
        "reinitialised": int(sum(r.reinitialised for r in runs)),
        "seconds_filtering": round(filtering, 2), "seconds_per_route": round(filtering / len(runs), 4),
        "seconds_smoothing": round(smoothing, 2),
        "smoother": "fixed-lag metric smoother (gtsam), causal estimate; on while the best mode holds >= 50 %",
        "seconds_total": round(time.perf_counter() - t_start, 2),
    })
    write_json(args.json, payload)
    if args.plot and errors is not None:
        plot_trial(errors, travelled, payload, args.plot, smoothed_errors=smoothed_errors)
    if args.geojson or args.html:
        _write_views(args, dense, runs, sequences, payload)
    _print(payload)
    return 0


def _write_views(args: argparse.Namespace, dense: Any, runs: list, sequences: list, payload: dict) -> None:
    from evaluation.trial_outputs import track_features, write_route_outputs
    from maps.basemap import Basemap
    from maps.geojson import write_geojson

    k = args.html_route
    if args.geojson:
        steps = list(range(0, sequences[k].length, max(1, sequences[k].length // 8)))
        write_geojson(args.geojson, track_features(runs, sequences, {k: steps}, dense.graph))
    if args.html:
        info = {"method": args.method, "observations": payload["observations"],
                "calibration": payload["calibration"], "map": f"{dense.graph.n_states} states"}
        write_route_outputs(args.html, runs[k], sequences[k], dense.graph, Basemap.from_graph(dense.graph),
                            f"{payload['dataset']} · route {sequences[k].name or k}", info,
                            observed_bits=np.asarray(sequences[k].observations[0]))


def _bits_calibration(args: argparse.Namespace, area: StreetLearnArea | None, cache: Path,
                      box: Any) -> tuple[np.ndarray, np.ndarray, str]:
    """(tpr, tnr, description) of the bits' per-bit confusion: --q, --calibrate-on, or q = 0.75 (said so)."""
    if args.q is not None:
        return np.full(4, args.q), np.full(4, args.q), f"q={args.q:g} for every bit"
    if args.calibrate_on:
        other = StreetLearnArea(args.calibrate_on[0])
        if area is not None and shares_panoramas(area, other):
            raise DataError(f"--calibrate-on {other.folder}: it holds panoramas of the test area {area.name} "
                            "(the same area or a copy): fitting there leaks the answer; give another area")
        if other.latlon is None:
            raise DataError(f"{other.folder}: --calibrate-on needs an area with coords.csv")
        other_dense = dense_map(other.latlon, args.calibrate_on[1], args.spacing, args.radius, cache,
                                progress=not args.quiet, two_way=args.two_way)
        fitted = ConfusionBSDModel.fit(*labelled_bits(other, other_dense, args.observations))
        return fitted.tpr, fitted.tnr, f"per-bit confusion fitted on {other.name}"
    return np.full(4, 0.75), np.full(4, 0.75), "q=0.75 for every bit (the thesis' value; no --calibrate-on or --q given)"


def _map_around(latlon: np.ndarray | None, box: Any, osm: str, args: argparse.Namespace, cache: Path) -> Any:
    if box is not None:  # the two corners, no margin: exactly the box given
        latlon, margin = np.array([[box[1], box[0]], [box[3], box[2]]]), 0.0
    else:
        margin = 150.0
    if latlon is None:
        raise DataError("--sequence: no file has lat/lon to place the map: give --bbox W,S,E,N")
    return dense_map(latlon, osm, args.spacing, args.radius, cache, margin_m=margin, progress=not args.quiet,
                     two_way=args.two_way)


def _dataset_inputs(args: argparse.Namespace, box: Any, cache: Path, threshold: float, users_obs: list,
                    users_between: list) -> dict[str, Any]:
    """A StreetLearn area's test routes: real CNN bits, the other sensors simulated at the true poses."""
    area = StreetLearnArea(args.dataset)
    if area.latlon is None:
        raise DataError(f"{area.folder}: the dataset has no coords.csv; the trial needs each panorama's lat/lon")
    if args.calibrate_on and args.q is None:  # refuse leakage before the (long) map build
        other = StreetLearnArea(args.calibrate_on[0])
        if shares_panoramas(area, other):
            raise DataError(f"--calibrate-on {other.folder}: it holds panoramas of the test area {area.name} "
                            "(the same area or a copy): fitting there leaks the answer; give another area")
    dense = _map_around(area.latlon, box, args.osm, args, cache)
    sim_obs: list = [Compass(args.compass)] if args.compass else []
    sim_obs += users_obs
    sim_between: list = [OdometryModel(sigma_rel=args.odometry_noise, sigma_min_m=0.0)]
    if args.turns != "none":
        sim_between.append(TurnModel(args.turns, 0.0, threshold))
    if args.heading_change:
        sim_between.append(HeadingChangeModel(args.heading_change))
    sim_between += users_between
    rng = np.random.default_rng(args.seed)
    routes = streetlearn_sequences(area, args.observations, dense, sim_obs, sim_between, rng, args.routes)
    tpr_tnr = _bits_calibration(args, area, cache, box)
    return {"name": area.name, "dense": dense, "sequences": routes.sequences, "observations": args.observations,
            "bits_model": ConfusionBSDModel(tpr_tnr[0], tpr_tnr[1]), "other_models": sim_obs,
            "tpr": tpr_tnr[0], "tnr": tpr_tnr[1], "calibration": tpr_tnr[2],
            "sensors": {"compass_sigma_deg": args.compass, "heading_change_sigma_deg": args.heading_change,
                        "note": "simulated from the panoramas' headings and positions, not measured",
                        "observation_models": [repr(m) for m in sim_obs],
                        "transition_models": [repr(m) for m in sim_between]},
            "extra": {"routes_skipped_outside_extract": routes.skipped_outside,
                      "panoramas_far_from_road": {"threshold_m": 15.0, "count": routes.off_road_panoramas,
                                                  "of": routes.n_panoramas, "max_m": round(routes.max_off_road_m, 1)}}}


def _recorded_inputs(args: argparse.Namespace, box: Any, cache: Path, threshold: float, users_obs: list,
                     users_between: list) -> dict[str, Any]:
    """The user's recorded routes: bits (or views through --bsd-model), heading and distance columns."""
    from evaluation.recorded import RecordedSensors, recorded_extent, recorded_to_trial
    from evaluation.sequence_files import read_sequences

    if users_obs or users_between:
        raise DataError("--sensor / --between-sensor: simulated sensors need a --dataset (a recording has only "
                        "what was recorded)")
    if args.odometry_noise != 0.1:
        raise DataError("--odometry-noise: only with --dataset (a recording's distances are measured)")
    recs = read_sequences(args.sequence)
    sensors = RecordedSensors(args.turns, threshold, compass=bool(args.compass),
                              heading_change=bool(args.heading_change), gps_odometry_noise=args.distance_from_gps)
    rng = np.random.default_rng(args.seed)
    sequences, notes = [], []
    for rec in recs:
        seq, note = recorded_to_trial(rec, sensors, rng, args.bsd_model)
        sequences.append(seq)
        notes += [f"{rec.name}: {n}" for n in note]
    tpr, tnr, calibration = _bits_calibration(args, None, cache, box)
    dense = _map_around(recorded_extent(recs), box, args.osm, args, cache)
    other = [Compass(args.compass)] if args.compass else []
    return {"name": f"{len(recs)} recorded route(s)", "dense": dense, "sequences": sequences,
            "observations": "recorded bits", "bits_model": ConfusionBSDModel(tpr, tnr), "other_models": other,
            "tpr": tpr, "tnr": tnr, "calibration": calibration,
            "sensors": {"compass": "the recorded heading column" if args.compass else None,
                        "heading_change": "the change of the recorded heading between rows" if args.heading_change
                        else None, "odometry": "the recorded distance column" if args.distance_from_gps is None
                        else "distance column, or GPS fixes where it is missing", "derived": notes},
            "extra": {"sequence_files": [str(p) for p in args.sequence]}}


def _print(p: dict) -> None:
    skipped = p.get("routes_skipped_outside_extract")
    print(f"{p['dataset']} on {Path(p['osm']).name} · {p['method']} · {p['spacing_m']:g} m map "
          f"({p['map']['n_states']} states) · turns {p['turns']} · {p['n_routes']} routes"
          + (f" ({skipped} outside the extract skipped)" if skipped is not None else ""))
    if "within_5m" in p:
        for line in format_scores(p):
            print(line)
    else:
        print(f"  not scored: {p['scored']}")
    far = p.get("panoramas_far_from_road")
    if far:
        print(f"  panoramas > 15 m from any road: {far['count']} of {far['of']} (max {far['max_m']} m)")
    print(f"  {p['seconds_per_route']:.3f} s per route, {p['seconds_total']:.1f} s in all")
