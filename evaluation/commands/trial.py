"""``mapfilter trial``: real Street View CNN bits localised on a dense map built from OpenStreetMap."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from evaluation.arguments import (cache_dir, existing_dir, existing_file, existing_path, float_in, non_negative_float,
                                  output_figure, output_file, positive_float, positive_int, seed, turn_threshold)
from evaluation.evaluate import default_turn_threshold
from evaluation.model_specs import load_models
from evaluation.trial import format_scores, localise_sequence, score, score_estimates, smooth_run
from evaluation.trial_data import default_cache_dir, dense_map, labelled_bits, streetlearn_sequences
from evaluation.trial_plots import plot_trial
from mapfilter import HistogramFilter, OdometryMotion, ParticleFilter
from maps.atomic import write_json
from maps.errors import DataError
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
    p.add_argument("--dataset", type=existing_dir, required=True, help="StreetLearn area folder (needs coords.csv)")
    p.add_argument("--osm", type=existing_file, required=True, help="OpenStreetMap extract covering (part of) the area")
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
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _check_sigma(value: float | None, option: str) -> None:
    if value is not None and not (np.isfinite(value) and value > 0):
        raise DataError(f"{option} {value}: expected a noise level in degrees > 0")


def run(args: argparse.Namespace) -> int:
    """Run the trial and write the JSON (and plot)."""
    from tqdm import tqdm

    t_start = time.perf_counter()
    if args.routes is not None and args.routes < 1:
        raise DataError(f"--routes {args.routes}: expected a positive number")
    if args.q is not None and not 0.5 < args.q < 1.0:
        raise DataError(f"--q {args.q}: expected a classifier accuracy in (0.5, 1)")
    if not (np.isfinite(args.odometry_noise) and args.odometry_noise >= 0):
        raise DataError(f"--odometry-noise {args.odometry_noise}: expected a non-negative relative noise")
    _check_sigma(args.compass, "--compass")
    _check_sigma(args.heading_change, "--heading-change")
    users_obs = load_models(args.sensor, ObservationModel)
    users_between = load_models(args.between_sensor, TransitionModel)
    area = StreetLearnArea(args.dataset)
    if area.latlon is None:
        raise DataError(f"{area.folder}: the dataset has no coords.csv; the trial needs each panorama's lat/lon")
    other = None
    if args.calibrate_on and args.q is None:
        other = StreetLearnArea(args.calibrate_on[0])
        if shares_panoramas(area, other):
            raise DataError(f"--calibrate-on {other.folder}: it holds panoramas of the test area {area.name} "
                            "(the same area or a copy): fitting there leaks the answer; give another area")
        if other.latlon is None:
            raise DataError(f"{other.folder}: --calibrate-on needs an area with coords.csv")
    cache = Path(args.cache_dir) if args.cache_dir else default_cache_dir()
    dense = dense_map(area.latlon, args.osm, args.spacing, args.radius, cache, progress=not args.quiet,
                      two_way=args.two_way)
    threshold = default_turn_threshold(args.turns, True) if args.turn_threshold is None else args.turn_threshold
    # the sensors as simulated (what the user's devices measure) and as the filter models them
    sim_obs: list = [Compass(args.compass)] if args.compass else []
    sim_obs += users_obs
    sim_between: list = [OdometryModel(sigma_rel=args.odometry_noise, sigma_min_m=0.0)]
    filt_between: list = [OdometryModel(**FILTER_ODOMETRY)]
    if args.turns != "none":
        sim_between.append(TurnModel(args.turns, 0.0, threshold))
        filt_between.append(TurnModel(args.turns, FILTER_TURN_ERROR, threshold))
    if args.heading_change:
        sim_between.append(HeadingChangeModel(args.heading_change))
        filt_between.append(HeadingChangeModel(args.heading_change))
    sim_between += users_between
    filt_between += users_between
    rng = np.random.default_rng(args.seed)
    routes = streetlearn_sequences(area, args.observations, dense, sim_obs, sim_between, rng, args.routes)
    if args.q is not None:
        tpr = tnr = np.full(4, args.q)
        calibration = f"q={args.q:g} for every bit"
    elif other is not None:
        other_dense = dense_map(other.latlon, args.calibrate_on[1], args.spacing, args.radius, cache,
                                progress=not args.quiet, two_way=args.two_way)
        fitted = ConfusionBSDModel.fit(*labelled_bits(other, other_dense, args.observations))
        tpr, tnr = fitted.tpr, fitted.tnr
        calibration = f"per-bit confusion fitted on {other.name}"
    else:
        tpr = tnr = np.full(4, 0.75)
        calibration = "q=0.75 for every bit (the thesis' value; no --calibrate-on or --q given)"
    print(f"calibration of the {args.observations} bits: {calibration}")
    bits_model = ConfusionBSDModel(tpr, tnr)
    longest = max(float(s.between[0].max(initial=0.0)) for s in routes.sequences)
    motion = OdometryMotion(max_distance_m=longest * (1 + 3 * max(args.odometry_noise, 0.05)) + 6.0,
                            jump_probability=JUMP_PROBABILITY)
    models = [bits_model, *sim_obs]
    if args.method == "bayes":
        filt = HistogramFilter(dense.graph, models, filt_between, motion)
    else:
        filt = ParticleFilter(dense.graph, models, args.particles, filt_between, motion, seed=args.seed)
    t0 = time.perf_counter()
    runs = [localise_sequence(filt, s) for s in tqdm(routes.sequences, desc=f"trial ({args.method})", unit="route",
                                                      disable=args.quiet)]
    filtering = time.perf_counter() - t0
    t1 = time.perf_counter()
    compass = (1, args.compass) if args.compass else None  # the compass is the first simulated observation
    heading_change = (len(sim_between) - len(users_between) - 1, args.heading_change) if args.heading_change else None
    for run, seq in tqdm(list(zip(runs, routes.sequences)), desc="smoothing", unit="route", disable=args.quiet):
        run.smoothed_latlon = smooth_run(run, seq, dense.graph, 0, compass, heading_change)
    smoothing = time.perf_counter() - t1
    scores = score(runs, routes.sequences)
    errors, travelled = scores.pop("errors_m"), scores.pop("travelled_m")
    scores.pop("localised_at_m")
    smoothed_errors = score_estimates([r.smoothed_latlon for r in runs], routes.sequences).errors_m
    payload = {
        "dataset": area.name, "osm": str(args.osm), "method": args.method, "spacing_m": args.spacing,
        "n_routes": len(routes.sequences), **scores,
        "turns": args.turns, "turn_threshold_deg": threshold, "observations": args.observations,
        "odometry_noise": args.odometry_noise, "calibration": calibration,
        "tpr": [round(float(v), 4) for v in tpr], "tnr": [round(float(v), 4) for v in tnr],
        "simulated_sensors": {"compass_sigma_deg": args.compass, "heading_change_sigma_deg": args.heading_change,
                              "note": "simulated from the panoramas' headings, not measured",
                              "observation_models": [repr(m) for m in sim_obs],
                              "transition_models": [repr(m) for m in sim_between]},
        "filter": {"observation_models": [repr(m) for m in models], "transition_models": [repr(m) for m in filt_between],
                   "motion": repr(motion)},
        "routes_skipped_outside_extract": routes.skipped_outside,
        "panoramas_far_from_road": {"threshold_m": 15.0, "count": routes.off_road_panoramas,
                                    "of": routes.n_panoramas, "max_m": round(routes.max_off_road_m, 1)},
        "map": {"n_states": dense.graph.n_states, "n_edges": dense.graph.n_edges,
                "cache": None if dense.cache_file is None else str(dense.cache_file),
                "seconds_to_build": round(dense.seconds_to_build, 2)},
        "reinitialised": int(sum(r.reinitialised for r in runs)),
        "seconds_filtering": round(filtering, 2), "seconds_per_route": round(filtering / len(runs), 4),
        "seconds_smoothing": round(smoothing, 2),
        "smoother": "fixed-lag metric smoother (gtsam), causal estimate; on while the best mode holds >= 50 %",
        "seconds_total": round(time.perf_counter() - t_start, 2),
    }
    write_json(args.json, payload)
    if args.plot:
        plot_trial(errors, travelled, payload, args.plot, smoothed_errors=smoothed_errors)
    _print(payload)
    return 0


def _print(p: dict) -> None:
    print(f"{p['dataset']} on {Path(p['osm']).name} · {p['method']} · {p['spacing_m']:g} m map "
          f"({p['map']['n_states']} states) · turns {p['turns']} · {p['n_routes']} routes "
          f"({p['routes_skipped_outside_extract']} outside the extract skipped)")
    for line in format_scores(p):
        print(line)
    far = p["panoramas_far_from_road"]
    print(f"  panoramas > 15 m from any road: {far['count']} of {far['of']} (max {far['max_m']} m)")
    print(f"  {p['seconds_per_route']:.3f} s per route, {p['seconds_total']:.1f} s in all")
