"""``mapfilter trial``: real observations localised on a dense map built from OpenStreetMap, scored by distance.

Two inputs: a StreetLearn area (``--dataset``: the published test routes'
real CNN bits, other sensors simulated at the panoramas' true poses), or a
user's own recorded routes (``--sequence FILE``, repeatable: everything from
the recording, :mod:`evaluation.dense.recorded`). Both run the same filter design
(:mod:`evaluation.dense.design`; its defaults are
:data:`~evaluation.dense.design.CHOSEN`, chosen on another area than the
one reported) and give the same scores, JSON, plots, GeoJSON and viewer page.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from evaluation.arguments import (
    add_setting_arguments,
    cache_dir,
    existing_dir,
    existing_file,
    existing_path,
    int_in,
    model_spec,
    non_negative_float,
    output_figure,
    output_file,
    positive_float,
    positive_int,
    seed,
    settings_from_args,
    text,
    turn_threshold,
)
from evaluation.calibration.reliability import plot_reliability, reliability_path
from evaluation.dense.design import CHOSEN, METHODS, TrialDesign, TrialSetup, design_origin
from evaluation.dense.inputs import default_cache_dir, prepare
from evaluation.dense.plots import plot_trial
from evaluation.dense.recorded import RecordedTrial
from evaluation.dense.run import run_trial
from evaluation.dense.scores import format_scores
from evaluation.dense.views import write_trial_views
from evaluation.outputs import declare_file
from evaluation.sensors import load_models
from maps.atomic import write_json
from maps.errors import DataError
from maps.fields import with_overrides
from maps.osm import parse_bbox
from maps.turns import TURN_MODES
from observation_models.base import ObservationModel, TransitionModel

NAME = "trial"
HELP = "Dense-map trial: a StreetLearn area's CNN bits, in route order, localised on a 1-2 m OSM map (scored <= 5 m)."

def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter trial``: the inputs, the design (:class:`~evaluation.dense.design.TrialDesign`,
    one flag per declared field, defaults :data:`~evaluation.dense.design.CHOSEN`), the simulated sensors,
    the outputs."""
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--dataset", type=existing_dir, help="StreetLearn area folder (needs coords.csv)")
    src.add_argument("--sequence", type=existing_file, nargs="+", action="extend", metavar="FILE",
                     help="recorded routes (CSV or JSON Lines, docs/sequences.md): several after one flag (a shell "
                          "glob), or the flag repeated")
    p.add_argument("--osm", type=existing_file, required=True, help="OpenStreetMap extract covering (part of) the area")
    p.add_argument("--bbox", type=text, default=None, metavar="W,S,E,N",
                   help="the dense map's extent (default: the dataset's panoramas or the sequences' GPS fixes)")
    p.add_argument("--bsd-model", type=existing_file, default=None,
                   help="--sequence rows with images: the trained BSD model (train-bsd) that turns views into bits")
    p.add_argument("--distance-from-gps", type=non_negative_float, default=None, metavar="NOISE",
                   help="--sequence without a distance column: the distance between GPS fixes x (1 + NOISE N(0,1))")
    p.add_argument("--observations", type=text, default="bsd:resnet18", help="bsd:<net>")
    p.add_argument("--oracle-bits", action="store_true",
                   help="ORACLE upper bound: replace the CNN bits by our map's bits at each panorama's matched state")
    p.add_argument("--method", default="bayes", choices=METHODS)
    p.add_argument("--turns", default="lr", choices=TURN_MODES)
    p.add_argument("--turn-threshold", type=turn_threshold, default=None, help="degrees (default 30 binary, 60 lr)")
    p.add_argument("--odometry-noise", type=non_negative_float, default=None,
                   help=f"relative std of the SIMULATED odometry sensor (default {TrialSetup().odometry_noise:g}; "
                        "--dataset only)")
    p.add_argument("--calibrate-on", nargs=2, type=existing_path, metavar=("DATASET", "OSM"), default=None,
                   help="fit the bits' model on ANOTHER area and its extract (never the test area)")
    design = p.add_argument_group("design", "what the filter assumes and the map it runs on (each also a key of "
                                            "--design / --set; defaults: the chosen design, docs/trials.md)")
    design.add_argument("--design", type=existing_file, default=None, metavar="FILE.json",
                        help="start from the design block of a trial's JSON (or a file holding only that block)")
    design.add_argument("--set", action="append", type=text, default=[], metavar="KEY=VALUE", dest="set_design",
                        help="change one design field (dotted for the map: map.spacing_m=4), repeatable; recorded")
    add_setting_arguments(design, TrialDesign, CHOSEN)
    design.add_argument("--filter-odometry", nargs=2, type=non_negative_float, metavar=("SIGMA_REL", "SIGMA_MIN_M"),
                        action=_FilterOdometry, help=argparse.SUPPRESS)
    p.add_argument("--compass", type=positive_float, default=None, metavar="SIGMA_DEG",
                   help="add a SIMULATED compass: each panorama's heading plus von Mises noise of SIGMA degrees")
    p.add_argument("--heading-change", type=positive_float, default=None, metavar="SIGMA_DEG",
                   help="add a SIMULATED heading-change sensor: the change of the panoramas' headings between "
                        "observations plus noise of SIGMA degrees")
    p.add_argument("--sensor", action="append", type=model_spec, default=[], metavar="SPEC",
                   help="add a simulated observation model (registered name or module:Class[:json]), repeatable")
    p.add_argument("--between-sensor", action="append", type=model_spec, default=[], metavar="SPEC",
                   help="add a simulated transition model (registered name or module:Class[:json]), repeatable")
    p.add_argument("--max-distance", type=positive_float, default=None, metavar="M",
                   help="the longest move between two observations, metres: the motion's reach, and a longer "
                        "measured step is refused (default: the longest measured step decides)")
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
    p.add_argument("--html-max-steps", type=positive_int, default=None, metavar="N",
                   help="the viewer page shows at most N evenly spaced observations (default all; a long "
                        "recording's posterior makes a large page)")
    p.add_argument("--scheduler", type=text, default=None, metavar="ADDRESS",
                   help="dask.distributed scheduler (e.g. tcp://host:8786): the routes run on its workers")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


class _FilterOdometry(argparse.Action):
    """``--filter-odometry SIGMA_REL SIGMA_MIN_M``: the two declared fields at once (deprecated spelling)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        import sys

        print(f"{parser.prog}: note: --filter-odometry is deprecated; use --filter-odometry-rel and "
              "--filter-odometry-min", file=sys.stderr)
        namespace.odometry_sigma_rel, namespace.odometry_sigma_min_m = float(values[0]), float(values[1])


def design_from_args(args: argparse.Namespace) -> tuple[TrialDesign, dict[str, Any]]:
    """The filter design the flags give (checked): the chosen design or ``--design``, the flags, then ``--set``;
    and the record of where it came from."""
    base = CHOSEN if args.design is None else TrialDesign.from_file(args.design)
    design, flags = settings_from_args(args, base)
    design, sets = with_overrides(design, args.set_design)
    return design.check(), {"file": None if args.design is None else str(args.design), "flags": flags, "set": sets}


def setup_from_args(args: argparse.Namespace) -> TrialSetup:
    """The trial setup the flags give (checked)."""
    users_obs = load_models(args.sensor, ObservationModel)
    users_between = load_models(args.between_sensor, TransitionModel)
    default = TrialSetup()
    setup = TrialSetup(observations=args.observations, turns=args.turns, turn_threshold_deg=args.turn_threshold,
                       odometry_noise=default.odometry_noise if args.odometry_noise is None else args.odometry_noise,
                       compass_deg=args.compass, heading_change_deg=args.heading_change, oracle_bits=args.oracle_bits,
                       n_routes=args.routes, seed=args.seed, user_observation_models=tuple(users_obs),
                       user_transition_models=tuple(users_between),
                       bbox=parse_bbox(args.bbox) if args.bbox else None, max_distance_m=args.max_distance)
    setup.check()
    return setup


def run(args: argparse.Namespace) -> int:
    """Run the trial and write the JSON (and plot, GeoJSON, viewer page)."""
    from evaluation.parallel import Runner

    t_start = time.perf_counter()
    if args.plot:
        declare_file(reliability_path(args.plot), "--plot", figure=True)
    design, design_source = design_from_args(args)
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
            inputs = prepare(setup, args.dataset, args.osm, calibrate_on, cache, progress=not args.quiet,
                             map_definition=design.map)
            if args.html_route >= len(inputs.routes.sequences):
                n = len(inputs.routes.sequences)
                raise DataError(f"--html-route {args.html_route}: expected 0 … {n - 1} ({n} routes)")
            if setup.max_distance_m is not None:
                _check_route_steps(inputs.routes.sequences, inputs.routes.route_ids, setup.max_distance_m)
            result = run_trial(inputs, design, args.method, args.particles, args.seed, smooth=not args.no_smoothing,
                               progress=not args.quiet, runner=runner, keep_top=keep, keep_index=args.html_route)
            payload, runs, dense, sequences = result.payload, result.runs, inputs.dense, inputs.routes.sequences
            errors, travelled, smoothed = result.errors_m, result.travelled_m, result.smoothed_errors_m
        else:
            recorded = RecordedTrial(paths=tuple(args.sequence), osm=args.osm, bsd_model=args.bsd_model,
                                     gps_odometry_noise=args.distance_from_gps)
            payload, runs, dense, sequences, (errors, travelled, smoothed) = recorded.run(
                setup, design, calibrate_on, cache, runner, method=args.method, particles=args.particles,
                smooth=not args.no_smoothing, keep_top=keep, keep_index=args.html_route, progress=not args.quiet)
    payload["design_source"] = design_source
    if design_source["file"] is not None:
        payload["design_chosen_on"] = design_origin(design, design_source["file"],
                                                    area=payload["dataset"] if args.dataset else None)
    payload["seconds_total"] = round(time.perf_counter() - t_start, 2)
    write_json(args.json, payload)
    if args.plot and errors is not None:
        plot_trial(errors, travelled, payload, args.plot, smoothed_errors=smoothed)
        if payload.get("posterior_calibration"):
            label = f"{args.method}: mode within {design.mode_radius_m:g} m"
            curves = {f"{label} of the truth": payload["posterior_calibration"]}
            if payload.get("posterior_calibration_on_map", {}).get("n"):
                curves[f"{label} of the truth's map state"] = payload["posterior_calibration_on_map"]
            plot_reliability(curves,
                             f"reliability · {payload['dataset']} · {payload['n_routes']} routes",
                             reliability_path(args.plot))
    size = None
    if args.geojson or args.html:
        size = write_trial_views(dense.graph, runs, sequences, payload, args.html_route, geojson=args.geojson,
                                 html=args.html, html_max_steps=args.html_max_steps)
    if args.mcap:
        from evaluation.robots.mcap_output import trial_mcap

        trial_mcap(args, dense, runs, sequences, payload, design.map)
    _print(payload)
    if size is not None:
        n = sequences[args.html_route].length
        m = args.html_max_steps
        shown = f"{m} of {n}" if m is not None and m < n else str(n)
        hint = " (--html-max-steps N makes it smaller)" if size > 20e6 and m is None else ""
        print(f"  viewer page {args.html}: {size / 1e6:.1f} MB, {shown} observations{hint}")
    return 0


def _check_route_steps(sequences: Any, route_ids: Any, limit: float) -> None:
    """Refuse a published route whose measured step is longer than ``--max-distance``."""
    for seq, rid in zip(sequences, route_ids):
        steps = [float(v) for v in seq.between[0]]
        far = [k for k, v in enumerate(steps) if v > limit]
        if far:
            k = far[0]
            raise DataError(f"route {rid}, observation {k + 2}: a measured step of {steps[k]:.1f} m is longer than "
                            f"--max-distance {limit:g} m")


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
    if args.odometry_noise is not None:
        raise DataError("--odometry-noise: only with --dataset (a recording's distances are measured)")
    if setup.oracle_bits:
        raise DataError("--oracle-bits: only with --dataset (the oracle needs the panoramas' true positions)")
    if args.routes is not None:
        raise DataError("--routes: only with --dataset (give the --sequence files to run)")


def _right_at(at: dict) -> str:
    """A calibration block's accuracy at a threshold, with its count."""
    return f"{100 * at['accuracy']:.1f} % of {at['count']}" if at["count"] else "(none)"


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
    for note in p.get("notes", []):
        print(f"note: {note}")
    skipped = p.get("routes_skipped_outside_extract")
    print(f"{p['dataset']} on {Path(p['osm']).name} · {p['method']} · {p['spacing_m']:g} m map "
          f"({p['map']['n_states']} states) · turns {p['turns']} · {p['n_routes']} routes"
          + (f" ({skipped} outside the extract skipped)" if skipped is not None else ""))
    if "within_5m" in p:
        for line in format_scores(p):
            print(line)
        rec = p["recovery"]
        print(f"  routes that lost a held track: {rec['lost']}, of which found it again: {rec['recovered']}")
        cal, flag = p["posterior_calibration"], p["localised_flag"]
        print(f"  mode probability: ECE {cal['ece']:.3f}, Brier {cal['brier']:.3f}; at p >= 0.9 right "
              + _right_at(cal["at_0.9"])
              + f"; localised flag: {flag['flagged']} of {flag['observations']} observations, within 5 m "
              + (f"{100 * flag['precision_within_5m']:.1f} %" if flag["flagged"] else "-"))
        on_map = p.get("posterior_calibration_on_map")
        if on_map and on_map["n"]:
            print(f"  against the truth's map state ({on_map['n']} observations; {on_map['left_out']} off the map "
                  f"left out): ECE {on_map['ece']:.3f}; at p >= 0.9 right " + _right_at(on_map["at_0.9"]))
    else:
        print(f"  not scored: {p['scored']}")
    far = p.get("panoramas_far_from_road")
    if far:
        print(f"  panoramas > 15 m from any road: {far['count']} of {far['of']} (max {far['max_m']} m)")
    print(f"  {p['seconds_per_route']:.3f} s per route, {p['seconds_total']:.1f} s in all")
