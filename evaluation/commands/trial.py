"""``mapfilter trial``: real Street View CNN bits localised on a dense map built from OpenStreetMap."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from evaluation.commands.map_options import add_map_definition_arguments, map_definition
from evaluation.model_specs import load_models
from evaluation.trial import format_scores
from evaluation.trial_data import CALIBRATED_MAP_OPTIONS, default_cache_dir
from evaluation.trial_pipeline import (BITS_MODELS, CHOSEN, METHODS, TrialDesign, TrialSetup, prepare,
                                       run_trial)
from evaluation.trial_plots import plot_trial
from maps.atomic import write_json
from maps.errors import DataError
from observation_models.base import ObservationModel, TransitionModel

NAME = "trial"
HELP = "Dense-map trial: a StreetLearn area's CNN bits, in route order, localised on a 1-2 m OSM map (scored <= 5 m)."


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter trial``; the filter's defaults are :data:`evaluation.trial_pipeline.CHOSEN`."""
    d = CHOSEN
    p.add_argument("--dataset", required=True, help="StreetLearn area folder (needs coords.csv)")
    p.add_argument("--osm", required=True, help="OpenStreetMap extract covering (part of) the area")
    p.add_argument("--observations", default="bsd:resnet18", help="bsd:<net>")
    p.add_argument("--oracle-bits", action="store_true",
                   help="ORACLE upper bound: replace the CNN bits by our map's bits at each panorama's matched state")
    p.add_argument("--spacing", type=float, default=2.0, help="metres between dense map locations")
    p.add_argument("--radius", type=float, default=30.0, help="BSD radius in metres")
    add_map_definition_arguments(p)
    # the map definition chosen on unionsquare5k by evaluation.studies.bit_agreement (CALIBRATED_MAP_OPTIONS)
    p.set_defaults(extra_highways=",".join(CALIBRATED_MAP_OPTIONS["extra_highways"]),
                   junction_radius=CALIBRATED_MAP_OPTIONS["junction_radius_m"])
    p.add_argument("--method", default="bayes", choices=METHODS)
    p.add_argument("--turns", default="lr", choices=("none", "binary", "lr"))
    p.add_argument("--turn-threshold", type=float, default=None, help="degrees (default 30 binary, 60 lr)")
    p.add_argument("--odometry-noise", type=float, default=0.1,
                   help="relative std of the SIMULATED odometry sensor (default 0.1)")
    p.add_argument("--bits", default=d.bits, choices=tuple(BITS_MODELS),
                   help=f"observation model of the bits (default {d.bits}: {BITS_MODELS[d.bits]})")
    p.add_argument("--q", type=float, default=d.q,
                   help=f"accuracy of --bits q, and the mean accuracy the *-scaled models are set to (default {d.q:g})")
    p.add_argument("--calibrate-on", nargs=2, metavar=("DATASET", "OSM"), default=None,
                   help="fit the bits' model on ANOTHER area and its extract (never the test area)")
    p.add_argument("--temperature", type=float, default=d.temperature, help="power of the bits' likelihood (0, 1]")
    p.add_argument("--uninformative", type=float, default=d.uninformative,
                   help="weight of an uninformative component in the bits' likelihood (off-map panoramas)")
    p.add_argument("--junction-area", type=float, default=d.junction_area_m, metavar="M",
                   help=f"radius of a junction's area in which the walker may turn (default {d.junction_area_m:g} m; "
                        "0: only at the road node)")
    p.add_argument("--jump", type=float, default=d.jump_probability, metavar="P",
                   help=f"per-step probability of a jump anywhere on the map (default {d.jump_probability:g})")
    p.add_argument("--filter-odometry", type=float, nargs=2, default=(d.odometry_sigma_rel, d.odometry_sigma_min_m),
                   metavar=("SIGMA_REL", "SIGMA_MIN_M"),
                   help=f"the filter's odometry error (default {d.odometry_sigma_rel:g} {d.odometry_sigma_min_m:g})")
    p.add_argument("--turn-eps", type=float, default=d.turn_eps,
                   help=f"the filter's turn-code error rate (default {d.turn_eps:g})")
    p.add_argument("--heading-change-outlier", type=float, default=d.heading_change_outlier, metavar="W",
                   help="weight of the uniform component of the filter's heading-change model "
                        f"(default {d.heading_change_outlier:g})")
    p.add_argument("--mode-radius", type=float, default=d.mode_radius_m, metavar="M",
                   help=f"the estimate: mean of the best mode within this radius (default {d.mode_radius_m:g} m)")
    p.add_argument("--two-way", action="store_true", help="let every road be travelled both ways")
    p.add_argument("--compass", type=float, default=None, metavar="SIGMA_DEG",
                   help="add a SIMULATED compass: each panorama's heading plus von Mises noise of SIGMA degrees")
    p.add_argument("--heading-change", type=float, default=None, metavar="SIGMA_DEG",
                   help="add a SIMULATED heading-change sensor: the change of the panoramas' headings between "
                        "observations plus noise of SIGMA degrees")
    p.add_argument("--sensor", action="append", default=[], metavar="SPEC",
                   help="add a simulated observation model (registered name or module:Class[:json]), repeatable")
    p.add_argument("--between-sensor", action="append", default=[], metavar="SPEC",
                   help="add a simulated transition model (registered name or module:Class[:json]), repeatable")
    p.add_argument("--particles", type=int, default=20_000)
    p.add_argument("--no-smoothing", action="store_true", help="skip the gtsam metric smoother (faster)")
    p.add_argument("--routes", type=int, default=None, help="first N published test routes (default all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cache-dir", default=None, help=f"dense-map cache (default {default_cache_dir()})")
    p.add_argument("--json", required=True, help="write the scores here")
    p.add_argument("--plot", help="error against distance travelled (PNG)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def design_from_args(args: argparse.Namespace) -> TrialDesign:
    """The filter design the flags give (checked)."""
    design = TrialDesign(bits=args.bits, q=args.q, temperature=args.temperature, uninformative=args.uninformative,
                         junction_area_m=args.junction_area, jump_probability=args.jump,
                         odometry_sigma_rel=args.filter_odometry[0], odometry_sigma_min_m=args.filter_odometry[1],
                         turn_eps=args.turn_eps, heading_change_outlier=args.heading_change_outlier,
                         mode_radius_m=args.mode_radius)
    design.check()
    return design


def setup_from_args(args: argparse.Namespace) -> TrialSetup:
    """The trial setup the flags give (checked)."""
    osm_kwargs, build = map_definition(args)
    options: dict[str, Any] = {**osm_kwargs, **build}
    # dense_map's defaults need not be spelled out: keep the cache key of a plain definition
    for key, default in (("network", "drive"), ("extra_highways", ()), ("sidewalks", True), ("junctions", "degree")):
        if options.get(key) == default:
            options.pop(key)
    users_obs = load_models(args.sensor, ObservationModel)
    users_between = load_models(args.between_sensor, TransitionModel)
    setup = TrialSetup(observations=args.observations, spacing=args.spacing, radius=args.radius, map_options=options,
                       two_way=args.two_way, turns=args.turns, turn_threshold_deg=args.turn_threshold,
                       odometry_noise=args.odometry_noise, compass_deg=args.compass,
                       heading_change_deg=args.heading_change, oracle_bits=args.oracle_bits, n_routes=args.routes,
                       seed=args.seed, user_observation_models=tuple(users_obs),
                       user_transition_models=tuple(users_between))
    setup.check()
    return setup


def run(args: argparse.Namespace) -> int:
    """Run the trial and write the JSON (and plot)."""
    t_start = time.perf_counter()
    if not (args.particles >= 1):
        raise DataError(f"--particles {args.particles}: expected a positive count")
    design = design_from_args(args)
    setup = setup_from_args(args)
    cache = Path(args.cache_dir) if args.cache_dir else default_cache_dir()
    calibrate_on = tuple(args.calibrate_on) if args.calibrate_on else None  # checked for leakage even when unused
    if args.calibrate_on and not design.needs_calibration:
        print(f"note: --bits {design.bits} is not fitted; --calibrate-on {args.calibrate_on[0]} is not used")
    inputs = prepare(setup, args.dataset, args.osm, calibrate_on, cache, progress=not args.quiet)
    result = run_trial(inputs, design, args.method, args.particles, args.seed, smooth=not args.no_smoothing,
                       progress=not args.quiet)
    payload = result.payload
    payload["seconds_total"] = round(time.perf_counter() - t_start, 2)
    write_json(args.json, payload)
    if args.plot:
        plot_trial(result.errors_m, result.travelled_m, payload, args.plot, smoothed_errors=result.smoothed_errors_m)
    _print(payload)
    return 0


def _print(p: dict) -> None:
    if p["oracle_bits"]["on"]:
        print("ORACLE BITS: our map's bits at the matched states replace the CNN bits (an upper bound, not a result)")
    bits = p["bits_model"]
    if bits["fallback"]:
        print(f"FALLBACK: {bits['fallback']}")
    where = f" fitted on {bits['fitted_on']['area']}" if bits["fitted_on"] else ""
    print(f"bits model: {bits['repr']}{where}; map: {p['map_definition']['options']}"
          f"{' two-way' if p['map_definition']['two_way'] else ''}; motion: {p['filter']['motion']}")
    print(f"design: {p['design_chosen_on']}")
    print(f"{p['dataset']} on {Path(p['osm']).name} · {p['method']} · {p['spacing_m']:g} m map "
          f"({p['map']['n_states']} states) · turns {p['turns']} · {p['n_routes']} routes "
          f"({p['routes_skipped_outside_extract']} outside the extract skipped)")
    for line in format_scores(p):
        print(line)
    far = p["panoramas_far_from_road"]
    print(f"  panoramas > 15 m from any road: {far['count']} of {far['of']} (max {far['max_m']} m)")
    rec = p["recovery"]
    print(f"  routes that lost a held track: {rec['lost']}, of which found it again: {rec['recovered']}")
    print(f"  {p['seconds_per_route']:.3f} s per route, {p['seconds_total']:.1f} s in all")
