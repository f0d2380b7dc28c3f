"""``mapfilter trial``: real Street View CNN bits localised on a dense map built from OpenStreetMap."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from evaluation.arguments import (cache_dir, existing_dir, existing_file, existing_path, float_in, non_negative_float,
                                  output_figure, output_file, positive_float, positive_int, seed, turn_threshold)
from evaluation.evaluate import default_turn_threshold
from evaluation.trial import score
from evaluation.trial_data import default_cache_dir, dense_map, labelled_bits, streetlearn_sequences
from evaluation.trial_plots import plot_trial
from mapfilter.dense import DenseHistogramFilter, DenseParticleFilter
from mapfilter.odometry import OdometryMotion
from maps.atomic import write_json
from maps.errors import DataError
from maps.streetlearn import StreetLearnArea
from observation_models.bsd import ConfusionBSDModel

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
    p.add_argument("--particles", type=positive_int, default=20_000)
    p.add_argument("--routes", type=positive_int, default=None, help="first N published test routes (default all)")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--cache-dir", type=cache_dir, default=str(default_cache_dir()),
                   help=f"dense-map cache (default {default_cache_dir()})")
    p.add_argument("--json", type=output_file, required=True, help="write the scores here")
    p.add_argument("--plot", type=output_figure, help="error against distance travelled (PNG)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    """Run the trial and write the JSON (and plot)."""
    from tqdm import tqdm

    t_start = time.perf_counter()
    if args.routes is not None and args.routes < 1:
        raise DataError(f"--routes {args.routes}: expected a positive number")
    if args.q is not None and not 0.5 < args.q < 1.0:
        raise DataError(f"--q {args.q}: expected a classifier accuracy in (0.5, 1)")
    area = StreetLearnArea(args.dataset)
    if area.latlon is None:
        raise DataError(f"{area.folder}: the dataset has no coords.csv; the trial needs each panorama's lat/lon")
    cache = Path(args.cache_dir) if args.cache_dir else default_cache_dir()
    dense = dense_map(area.latlon, args.osm, args.spacing, args.radius, cache, progress=not args.quiet,
                      two_way=args.two_way)
    threshold = default_turn_threshold(args.turns, True) if args.turn_threshold is None else args.turn_threshold
    rng = np.random.default_rng(args.seed)
    routes = streetlearn_sequences(area, args.observations, dense, args.turns, threshold, args.odometry_noise, rng,
                                   args.routes)
    if args.q is not None:
        tpr = tnr = np.full(4, args.q)
        calibration = f"q={args.q:g} for every bit"
    elif args.calibrate_on:
        other = StreetLearnArea(args.calibrate_on[0])
        if other.folder.resolve() == area.folder.resolve():
            raise DataError("--calibrate-on: fitting on the test area itself leaks the answer; give another area")
        if other.latlon is None:
            raise DataError(f"{other.folder}: --calibrate-on needs an area with coords.csv")
        other_dense = dense_map(other.latlon, args.calibrate_on[1], args.spacing, args.radius, cache,
                                progress=not args.quiet, two_way=args.two_way)
        fitted = ConfusionBSDModel.fit(*labelled_bits(other, other_dense, args.observations))
        tpr, tnr = fitted.tpr, fitted.tnr
        calibration = f"per-bit confusion fitted on {other.name}"
    else:
        tpr = tnr = np.full(4, 0.75)
        calibration = "q=0.75 for every bit (the thesis' value)"
    model = ConfusionBSDModel(tpr, tnr)
    longest = max(float(s.odometry_m.max(initial=0.0)) for s in routes.sequences)
    motion = OdometryMotion(dense.graph, max_distance_m=longest * (1 + 3 * max(args.odometry_noise, 0.05)) + 6.0)
    if args.method == "bayes":
        filt = DenseHistogramFilter(dense.graph, motion, model, args.turns, threshold)
        runner = lambda s: filt.run(s.bits, s.odometry_m, s.turns)  # noqa: E731
    else:
        pf = DenseParticleFilter(dense.graph, motion, model, args.particles, args.turns, threshold)
        runner = lambda s: pf.run(s.bits, s.odometry_m, s.turns, rng)  # noqa: E731
    t0 = time.perf_counter()
    runs = [runner(s) for s in tqdm(routes.sequences, desc=f"trial ({args.method})", unit="route",
                                     disable=args.quiet)]
    filtering = time.perf_counter() - t0
    scores = score(runs, routes.sequences)
    errors, travelled = scores.pop("errors_m"), scores.pop("travelled_m")
    scores.pop("localised_at_m")
    payload = {
        "dataset": area.name, "osm": str(args.osm), "method": args.method, "spacing_m": args.spacing,
        "n_routes": len(routes.sequences), **scores,
        "turns": args.turns, "turn_threshold_deg": threshold, "observations": args.observations,
        "odometry_noise": args.odometry_noise, "calibration": calibration,
        "tpr": [round(float(v), 4) for v in tpr], "tnr": [round(float(v), 4) for v in tnr],
        "routes_skipped_outside_extract": routes.skipped_outside,
        "panoramas_far_from_road": {"threshold_m": 15.0, "count": routes.off_road_panoramas,
                                    "of": routes.n_panoramas, "max_m": round(routes.max_off_road_m, 1)},
        "map": {"n_states": dense.graph.n_states, "n_edges": dense.graph.n_edges,
                "cache": None if dense.cache_file is None else str(dense.cache_file),
                "seconds_to_build": round(dense.seconds_to_build, 2)},
        "reinitialised": int(sum(r.reinitialised for r in runs)),
        "seconds_filtering": round(filtering, 2), "seconds_per_route": round(filtering / len(runs), 4),
        "seconds_total": round(time.perf_counter() - t_start, 2),
    }
    write_json(args.json, payload)
    if args.plot:
        plot_trial(errors, travelled, payload, args.plot)
    _print(payload)
    return 0


def _print(p: dict) -> None:
    steps = [s for s in (10, 20, 40) if s <= len(p["route_length"])]
    print(f"{p['dataset']} on {Path(p['osm']).name} · {p['method']} · {p['spacing_m']:g} m map "
          f"({p['map']['n_states']} states) · turns {p['turns']} · {p['n_routes']} routes "
          f"({p['routes_skipped_outside_extract']} outside the extract skipped)")
    print("  within 5 m (%) at L=" + ", ".join(f"{s}: {100 * p['within_5m'][s - 1]:.1f}" for s in steps))
    print("  median error (m) at L=" + ", ".join(f"{s}: {p['median_error_m'][s - 1]:.1f}" for s in steps))
    d = p["distance_to_localise_m"]
    print(f"  distance travelled to localise: p50 {d['p50']} m, p80 {d['p80']} m "
          f"({100 * d['localised_share']:.1f} % of routes ever localised)")
    far = p["panoramas_far_from_road"]
    print(f"  panoramas > 15 m from any road: {far['count']} of {far['of']} (max {far['max_m']} m)")
    print(f"  {p['seconds_per_route']:.3f} s per route, {p['seconds_total']:.1f} s in all")
