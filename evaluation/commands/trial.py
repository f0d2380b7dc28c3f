"""``mapfilter trial``: real observations localised on a dense map built from OpenStreetMap, scored by distance.

Two inputs: a StreetLearn area (``--dataset``: the published test routes'
real CNN bits, other sensors simulated at the panoramas' true poses), or a
user's own recorded routes (``--sequence FILE``, repeatable: everything from
the recording, :mod:`evaluation.recorded`). Both run the same filter design
(:mod:`evaluation.trial_pipeline`; its defaults are
:data:`~evaluation.trial_pipeline.CHOSEN`, chosen on another area than the
one reported) and give the same scores, JSON, plots, GeoJSON and viewer page.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.arguments import (
    cache_dir,
    existing_dir,
    existing_file,
    existing_path,
    float_in,
    int_in,
    non_negative_float,
    output_figure,
    output_file,
    positive_float,
    positive_int,
    seed,
    turn_threshold,
)
from evaluation.commands.map_options import add_map_definition_arguments, map_definition, radius_m, spacing_m
from evaluation.model_specs import load_models
from evaluation.trial import format_scores
from evaluation.trial_data import CALIBRATED_MAP_OPTIONS, default_cache_dir
from evaluation.trial_pipeline import (
    BITS_MODELS,
    CHOSEN,
    METHODS,
    TrialDesign,
    TrialSetup,
    build_filter,
    calibration_area,
    filter_record,
    localise_routes,
    map_around,
    prepare,
    run_trial,
    score_runs,
    with_error_runs,
)
from evaluation.trial_plots import plot_trial
from maps.atomic import write_json
from maps.errors import DataError
from maps.osm import parse_bbox
from observation_models.base import ObservationModel, TransitionModel
from observation_models.example_compass import Compass

NAME = "trial"
HELP = "Dense-map trial: a StreetLearn area's CNN bits, in route order, localised on a 1-2 m OSM map (scored <= 5 m)."

_unit = float_in(0.0, 1.0, hi_open=True, what="a value in [0, 1)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter trial``; the filter's defaults are :data:`evaluation.trial_pipeline.CHOSEN`."""
    d = CHOSEN
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--dataset", type=existing_dir, help="StreetLearn area folder (needs coords.csv)")
    src.add_argument("--sequence", type=existing_file, nargs="+", action="extend", metavar="FILE",
                     help="recorded routes (CSV or JSON Lines, docs/sequences.md): several after one flag (a shell "
                          "glob), or the flag repeated")
    p.add_argument("--osm", type=existing_file, required=True, help="OpenStreetMap extract covering (part of) the area")
    p.add_argument("--bbox", default=None, metavar="W,S,E,N",
                   help="the dense map's extent (default: the dataset's panoramas or the sequences' GPS fixes)")
    p.add_argument("--bsd-model", type=existing_file, default=None,
                   help="--sequence rows with images: the trained BSD model (train-bsd) that turns views into bits")
    p.add_argument("--distance-from-gps", type=non_negative_float, default=None, metavar="NOISE",
                   help="--sequence without a distance column: the distance between GPS fixes x (1 + NOISE N(0,1))")
    p.add_argument("--observations", default="bsd:resnet18", help="bsd:<net>")
    p.add_argument("--oracle-bits", action="store_true",
                   help="ORACLE upper bound: replace the CNN bits by our map's bits at each panorama's matched state")
    p.add_argument("--spacing", type=spacing_m, default=2.0, help="metres between dense map locations")
    p.add_argument("--radius", type=radius_m, default=30.0, help="BSD radius in metres")
    add_map_definition_arguments(p)
    # the map definition chosen on unionsquare5k by evaluation.studies.bit_agreement (CALIBRATED_MAP_OPTIONS)
    p.set_defaults(extra_highways=",".join(CALIBRATED_MAP_OPTIONS["extra_highways"]),
                   junction_radius=CALIBRATED_MAP_OPTIONS["junction_radius_m"])
    p.add_argument("--method", default="bayes", choices=METHODS)
    p.add_argument("--turns", default="lr", choices=("none", "binary", "lr"))
    p.add_argument("--turn-threshold", type=turn_threshold, default=None, help="degrees (default 30 binary, 60 lr)")
    p.add_argument("--odometry-noise", type=non_negative_float, default=0.1,
                   help="relative std of the SIMULATED odometry sensor (default 0.1; --dataset only)")
    p.add_argument("--bits", default=d.bits, choices=tuple(BITS_MODELS),
                   help=f"observation model of the bits (default {d.bits}: {BITS_MODELS[d.bits]})")
    p.add_argument("--q", type=float_in(0.5, 1.0, lo_open=True, hi_open=True, what="a classifier accuracy in (0.5, 1)"),
                   default=d.q,
                   help=f"accuracy of --bits q, and the mean accuracy the *-scaled models are set to (default {d.q:g})")
    p.add_argument("--calibrate-on", nargs=2, type=existing_path, metavar=("DATASET", "OSM"), default=None,
                   help="fit the bits' model on ANOTHER area and its extract (never the test area)")
    p.add_argument("--temperature", type=float_in(0.0, 1.0, lo_open=True, what="a power in (0, 1]"),
                   default=d.temperature, help="power of the bits' likelihood (0, 1]")
    p.add_argument("--uninformative", type=_unit, default=d.uninformative,
                   help="weight of an uninformative component in the bits' likelihood (off-map panoramas)")
    p.add_argument("--junction-area", type=non_negative_float, default=d.junction_area_m, metavar="M",
                   help=f"radius of a junction's area in which the walker may turn (default {d.junction_area_m:g} m; "
                        "0: only at the road node)")
    p.add_argument("--jump", type=_unit, default=d.jump_probability, metavar="P",
                   help=f"per-step probability of a jump anywhere on the map (default {d.jump_probability:g})")
    p.add_argument("--filter-odometry", type=non_negative_float, nargs=2,
                   default=(d.odometry_sigma_rel, d.odometry_sigma_min_m), metavar=("SIGMA_REL", "SIGMA_MIN_M"),
                   help=f"the filter's odometry error (default {d.odometry_sigma_rel:g} {d.odometry_sigma_min_m:g})")
    p.add_argument("--turn-eps", type=_unit, default=d.turn_eps,
                   help=f"the filter's turn-code error rate (default {d.turn_eps:g})")
    p.add_argument("--heading-change-outlier", type=_unit, default=d.heading_change_outlier, metavar="W",
                   help="weight of the uniform component of the filter's heading-change model "
                        f"(default {d.heading_change_outlier:g})")
    p.add_argument("--error-runs", action=argparse.BooleanOptionalAction, default=d.error_runs,
                   help="model the bits' errors as a per-bit Markov chain fitted on --calibrate-on "
                        f"(default {'on' if d.error_runs else 'off'})")
    p.add_argument("--mode-radius", type=non_negative_float, default=d.mode_radius_m, metavar="M",
                   help=f"the estimate: mean of the best mode within this radius (default {d.mode_radius_m:g} m)")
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
    p.add_argument("--no-smoothing", action="store_true", help="skip the gtsam metric smoother (faster)")
    p.add_argument("--routes", type=positive_int, default=None, help="first N published test routes (default all)")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--cache-dir", type=cache_dir, default=str(default_cache_dir()),
                   help=f"dense-map cache (default {default_cache_dir()})")
    p.add_argument("--json", type=output_file, required=True, help="write the scores here")
    p.add_argument("--plot", type=output_figure, help="error against distance travelled (PNG)")
    p.add_argument("--geojson", type=output_file, help="tracks (truth, estimate, smoothed, per-step error) of every "
                                                         "route and the posterior of the --html route (GeoJSON)")
    p.add_argument("--html", type=output_file, help="offline viewer page of one route (slider, posterior, bits)")
    p.add_argument("--mcap", type=output_file, metavar="FILE",  # issue 19: evaluation/robots/mcap_output.py
                   help="the --html-route route for Foxglove / Rerun: truth, estimate, smoothed, posterior, map, bits "
                        "(MCAP, JSON)")
    p.add_argument("--html-route", type=int_in(0), default=0, metavar="INDEX",
                   help="which route the viewer page and the GeoJSON posterior show (default the first)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="dask.distributed scheduler (e.g. tcp://host:8786): the routes run on its workers")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def design_from_args(args: argparse.Namespace) -> TrialDesign:
    """The filter design the flags give (checked)."""
    design = TrialDesign(bits=args.bits, q=args.q, temperature=args.temperature, uninformative=args.uninformative,
                         junction_area_m=args.junction_area, jump_probability=args.jump,
                         odometry_sigma_rel=args.filter_odometry[0], odometry_sigma_min_m=args.filter_odometry[1],
                         turn_eps=args.turn_eps, heading_change_outlier=args.heading_change_outlier,
                         mode_radius_m=args.mode_radius, error_runs=args.error_runs)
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
                       user_transition_models=tuple(users_between),
                       bbox=parse_bbox(args.bbox) if args.bbox else None)
    setup.check()
    return setup


def run(args: argparse.Namespace) -> int:
    """Run the trial and write the JSON (and plot, GeoJSON, viewer page)."""
    from evaluation.experiments.runner import Runner

    t_start = time.perf_counter()
    design = design_from_args(args)
    setup = setup_from_args(args)
    _check_source_flags(args, setup)
    runner = Runner(scheduler=args.scheduler)  # an unreachable scheduler is refused before the map is built
    cache = Path(args.cache_dir) if args.cache_dir else default_cache_dir()
    calibrate_on = tuple(args.calibrate_on) if args.calibrate_on else None  # checked for leakage even when unused
    if args.calibrate_on and not design.needs_calibration:
        print(f"note: --bits {design.bits} is not fitted; --calibrate-on {args.calibrate_on[0]} is not used")
    keep = 300 if (args.html or args.geojson or args.mcap) else 0
    with runner:
        if args.dataset:
            inputs = prepare(setup, args.dataset, args.osm, calibrate_on, cache, progress=not args.quiet)
            if args.html_route >= len(inputs.routes.sequences):
                n = len(inputs.routes.sequences)
                raise DataError(f"--html-route {args.html_route}: expected 0 … {n - 1} ({n} routes)")
            result = run_trial(inputs, design, args.method, args.particles, args.seed, smooth=not args.no_smoothing,
                               progress=not args.quiet, runner=runner, keep_top=keep, keep_index=args.html_route)
            payload, runs, dense, sequences = result.payload, result.runs, inputs.dense, inputs.routes.sequences
            errors, travelled, smoothed = result.errors_m, result.travelled_m, result.smoothed_errors_m
        else:
            payload, runs, dense, sequences, (errors, travelled, smoothed) = _recorded_trial(
                args, setup, design, calibrate_on, cache, runner, keep)
    payload["seconds_total"] = round(time.perf_counter() - t_start, 2)
    write_json(args.json, payload)
    if args.plot and errors is not None:
        plot_trial(errors, travelled, payload, args.plot, smoothed_errors=smoothed)
    if args.geojson or args.html:
        _write_views(args, dense, runs, sequences, payload)
    if args.mcap:
        from evaluation.robots.mcap_output import trial_mcap

        trial_mcap(args, dense, runs, sequences, payload)
    _print(payload)
    return 0


def _check_source_flags(args: argparse.Namespace, setup: TrialSetup) -> None:
    """Refuse the flags that only one input kind (--dataset or --sequence) can use."""
    if args.dataset:
        if args.bsd_model or args.distance_from_gps is not None:
            flag = "--bsd-model" if args.bsd_model else "--distance-from-gps"
            raise DataError(f"{flag}: only with --sequence (a dataset has its bits and distances)")
        return
    if setup.user_observation_models or setup.user_transition_models:
        raise DataError("--sensor / --between-sensor: simulated sensors need a --dataset (a recording has only "
                        "what was recorded)")
    if args.odometry_noise != 0.1:
        raise DataError("--odometry-noise: only with --dataset (a recording's distances are measured)")
    if setup.oracle_bits:
        raise DataError("--oracle-bits: only with --dataset (the oracle needs the panoramas' true positions)")
    if args.routes is not None:
        raise DataError("--routes: only with --dataset (give the --sequence files to run)")


def _recorded_trial(args: argparse.Namespace, setup: TrialSetup, design: TrialDesign, calibrate_on: Any,
                    cache: Path, runner: Any, keep: int) -> tuple[dict[str, Any], list, Any, list, tuple]:
    """The user's recorded routes: bits (or views through --bsd-model), heading and distance columns."""
    from evaluation.recorded import RecordedSensors, recorded_extent, recorded_to_trial
    from evaluation.sequence_files import read_sequences

    recs = read_sequences(args.sequence)
    sensors = RecordedSensors(setup.turns, setup.threshold, compass=bool(setup.compass_deg),
                              heading_change=bool(setup.heading_change_deg),
                              gps_odometry_noise=args.distance_from_gps)
    rng = np.random.default_rng(setup.seed)
    sequences, notes = [], []
    for rec in recs:
        seq, note = recorded_to_trial(rec, sensors, rng, args.bsd_model)
        sequences.append(seq)
        notes += [f"{rec.name}: {n}" for n in note]
    if args.html_route >= len(sequences):
        raise DataError(f"--html-route {args.html_route}: expected 0 … {len(sequences) - 1} ({len(sequences)} routes)")
    calibration = (None if calibrate_on is None
                   else calibration_area(calibrate_on[0], calibrate_on[1], setup, cache, not args.quiet))
    dense = map_around(recorded_extent(recs), args.osm, setup, cache, not args.quiet)
    other = [Compass(setup.compass_deg)] if setup.compass_deg else []
    filt, models = build_filter(dense.graph, sequences, setup, design, calibration, other, args.method,
                                args.particles, setup.seed)
    n_trans = len(sequences[0].between) if sequences else 0
    sequences = with_error_runs(sequences, models)
    runs, filtering, smoothing = localise_routes(filt, sequences, dense.graph, setup, design, n_trans,
                                                 not args.no_smoothing, runner, keep, args.html_route,
                                                 not args.quiet, f"trial ({args.method})")
    payload: dict[str, Any] = {"dataset": f"{len(recs)} recorded route(s)", "osm": str(args.osm),
                               "method": args.method, "spacing_m": setup.spacing, "n_routes": len(sequences)}
    arrays: tuple = (None, None, None)
    if bool(np.isfinite(np.concatenate([s.truth_latlon for s in sequences])).all()):
        scores, errors, travelled, smoothed = score_runs(runs, sequences, not args.no_smoothing)
        payload.update(scores)
        arrays = (errors, travelled, smoothed)
    else:
        payload["scored"] = "no: some sequence has no ground truth (lat/lon)"
        payload["estimates_latlon"] = [np.round(r.estimate_latlon, 7).tolist() for r in runs]
    payload.update({
        "observations": "recorded bits",
        **filter_record(setup, design, models, dense, runs, filtering, smoothing, not args.no_smoothing),
        "oracle_bits": {"on": False},
        "sensors": {"compass": "the recorded heading column" if setup.compass_deg else None,
                    "heading_change": "the change of the recorded heading between rows" if setup.heading_change_deg
                    else None, "odometry": "the recorded distance column" if args.distance_from_gps is None
                    else "distance column, or GPS fixes where it is missing", "derived": notes},
        "sequence_files": [str(p) for p in args.sequence],
    })
    return payload, runs, dense, sequences, arrays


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


def _print(p: dict) -> None:
    if p["oracle_bits"]["on"]:
        print("ORACLE BITS: our map's bits at the matched states replace the CNN bits (an upper bound, not a result)")
    bits = p["bits_model"]
    if bits["fallback"]:
        print(f"FALLBACK: {bits['fallback']}")
    if isinstance(bits.get("error_runs"), str):
        print(bits["error_runs"])
    where = f" fitted on {bits['fitted_on']['area']}" if bits["fitted_on"] else ""
    print(f"bits model: {bits['repr']}{where}; map: {p['map_definition']['options']}"
          f"{' two-way' if p['map_definition']['two_way'] else ''}; motion: {p['filter']['motion']}")
    print(f"design: {p['design_chosen_on']}")
    skipped = p.get("routes_skipped_outside_extract")
    print(f"{p['dataset']} on {Path(p['osm']).name} · {p['method']} · {p['spacing_m']:g} m map "
          f"({p['map']['n_states']} states) · turns {p['turns']} · {p['n_routes']} routes"
          + (f" ({skipped} outside the extract skipped)" if skipped is not None else ""))
    if "within_5m" in p:
        for line in format_scores(p):
            print(line)
        rec = p["recovery"]
        print(f"  routes that lost a held track: {rec['lost']}, of which found it again: {rec['recovered']}")
    else:
        print(f"  not scored: {p['scored']}")
    far = p.get("panoramas_far_from_road")
    if far:
        print(f"  panoramas > 15 m from any road: {far['count']} of {far['of']} (max {far['max_m']} m)")
    print(f"  {p['seconds_per_route']:.3f} s per route, {p['seconds_total']:.1f} s in all")
