"""``mapfilter evaluate``: accuracy of a method on the published test routes or on virtual users."""

from __future__ import annotations

import argparse
from pathlib import Path

from evaluation.arguments import (
    classifier_accuracy,
    deprecated_alias,
    existing_dir,
    existing_file,
    float_in,
    int_in,
    model_spec,
    output_figure,
    output_file,
    positive_int,
    seed,
    text,
    turn_threshold,
)
from evaluation.calibration.leakage import refuse_leakage
from evaluation.calibration.model_fit import calibrated_task
from evaluation.calibration.reliability import plot_reliability, reliability_path
from evaluation.calibration.streetlearn_fit import calibration_on
from evaluation.outputs import declare_file
from evaluation.parallel import Runner
from evaluation.routes.evaluate import dataset_task, evaluate_task, simulated_task
from evaluation.routes.methods import available_methods, method_name
from evaluation.routes.plots import plot_accuracy_curves
from maps.atomic import write_json
from maps.errors import DataError
from maps.streetlearn import StreetLearnArea
from maps.turns import TURN_MODES

NAME = "evaluate"
HELP = "Localise test routes with one method and report top-1 accuracy against route length."


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter evaluate``."""
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--dataset", type=existing_dir,
                     help="StreetLearn area folder (published test routes and observations)")
    src.add_argument("--map", type=existing_file, help="built map .npz: virtual users with simulated observations")
    p.add_argument("--observations", action="append", type=model_spec, default=None, metavar="SPEC",
                   help="with --dataset: the source, bsd:<net> | bsd:all | es:<scale> | mes:<variant> | "
                        "fused:<a>+<b> (default bsd:resnet18); with --map: the virtual users' observation model, "
                        "a registered name (bsd, compass, ...) or module:Class[:json-kwargs], repeatable "
                        "(default bsd: the map bits at accuracy --alpha)")
    p.add_argument("--transitions", action="append", type=model_spec, default=[], metavar="SPEC",
                   help="with --map: a transition model of the virtual users besides the turns (heading-change, "
                        "odometry, module:Class[:json-kwargs]), repeatable")
    p.add_argument("--method", type=method_name, default="hamming",
                   help=f"localisation method ({', '.join(available_methods())})")
    p.add_argument("--turns", default="none", choices=TURN_MODES)
    p.add_argument("--turn-threshold", type=turn_threshold, default=None,
                   help="degrees (default 30 for binary turns on the benchmark, as published; else 60)")
    p.add_argument("--routes", type=positive_int, default=None,
                   help="number of routes (default: all 500 / 200 simulated)")
    p.add_argument("--length", type=int_in(2), default=40, help="route length for virtual users")
    p.add_argument("--alpha", type=classifier_accuracy, default=0.75, help="simulated classifier accuracy (with --map)")
    p.add_argument("--particles", type=positive_int, default=None, help="particle count (particle filter)")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--q", type=float_in(0.5, 1.0, lo_open=True, what="a classifier accuracy in (0.5, 1]"), default=None,
                   help="bayes/particle/viterbi: plain BSD model with accuracy q instead of the calibrated one")
    p.add_argument("--calibrate-on", dest="calibration", type=existing_dir, default=None, metavar="DATASET",
                   help="bayes/particle/viterbi: ANOTHER area folder to fit the observation models on (default: the "
                        "fit shipped with mapfilter that saw none of the evaluated panoramas)")
    p.add_argument("--calibration", dest="calibration", type=existing_dir, action=deprecated_alias("--calibrate-on"),
                   help=argparse.SUPPRESS)
    p.add_argument("--calibration-file", type=existing_file, default=None, metavar="FILE",
                   help="bayes/particle: the fits of a calibration file (python -m evaluation.calibration fit ...): "
                        "with --dataset one that saw none of the evaluated panoramas; with --map the fitted values "
                        "of the --observations / --transitions specs")
    p.add_argument("--scheduler", type=text, default=None, metavar="ADDRESS",
                   help="dask.distributed scheduler (e.g. tcp://host:8786): the routes run on its workers, with the "
                        "same results as here")
    p.add_argument("--json", type=output_file, help="write the scores here")
    p.add_argument("--plot", type=output_figure,
                   help="write the accuracy plot here (PNG); a filter's reliability diagram goes beside it "
                        "(<plot>_reliability.png)")


def run(args: argparse.Namespace) -> int:
    """Run the evaluation and write/print the results (on ``--scheduler``'s workers when given)."""
    with Runner(scheduler=args.scheduler) as runner:  # an unreachable scheduler is refused before any work
        return _run(args, runner)


def _run(args: argparse.Namespace, runner: Runner) -> int:
    if args.plot:
        declare_file(reliability_path(args.plot), "--plot", figure=True)
    options = {"seed": args.seed}
    if args.q is not None:
        if not 0.5 < args.q <= 1.0:
            raise DataError(f"--q {args.q}: expected a classifier accuracy in (0.5, 1]")
        options["q"] = args.q
    if args.calibration and args.calibration_file:
        raise DataError("--calibration-file: give it or --calibrate-on, not both")
    if args.calibration:
        if args.dataset:  # refused before any work; the method checks again where it fits
            refuse_leakage(StreetLearnArea(args.dataset), StreetLearnArea(args.calibration), "--calibrate-on")
        options["calibration"] = args.calibration
    if args.calibration_file and args.dataset:
        options["calibration_file"] = args.calibration_file
    if args.particles is not None:
        if args.particles < 1:
            raise DataError(f"--particles {args.particles}: expected a positive count")
        options["particles"] = args.particles
    published = None
    if args.dataset:
        if args.observations and len(args.observations) > 1:
            raise DataError("--observations: give one source with --dataset (fused:<a>+<b> for several)")
        if args.transitions:
            raise DataError("--transitions: only with --map (a dataset's measurements are its own)")
        source = args.observations[0] if args.observations else "bsd:resnet18"
        task, area = dataset_task(args.dataset, source, args.turns, args.routes, args.turn_threshold, options)
        if args.calibration and args.method in ("bayes", "particle", "viterbi"):
            # fitted once here, not again on every worker the routes are spread over
            task.options["calibration_fit"] = calibration_on(args.calibration, area, source)
        ref = area.reference_for(source, args.turns) if task.turn_threshold == 30 else None
        published = None if ref is None else ref.top1_hits
        name, obs_name = area.name, source
    else:
        n_routes = 200 if args.routes is None else args.routes
        task = simulated_task(args.map, args.alpha, args.turns, n_routes, args.length, args.seed,
                              args.turn_threshold, options, args.observations or ("bsd",), args.transitions)
        if args.calibration_file:
            task = calibrated_task(task, args.calibration_file, args.map, args.observations or ("bsd",),
                                   args.transitions, args.seed)
        name, obs_name = Path(args.map).stem, task.tables[0].source
    result = evaluate_task(task, args.method, name, obs_name, published, runner=runner)
    payload = result.payload
    _print_summary(payload)
    if args.json:
        write_json(args.json, payload)
    if args.plot:
        curves = {f"{args.method}: current location": payload["top1"]}
        if "top1_last5" in payload:
            curves[f"{args.method}: last 5 locations"] = payload["top1_last5"]
        if "published_top1_last5" in payload:
            curves["published route search (last 5)"] = payload["published_top1_last5"]
        title = f"{name} · {obs_name} · turns {args.turns} · {payload['n_routes']} routes"
        plot_accuracy_curves(curves, payload["route_length"], title, args.plot,
                             dashed=("published route search (last 5)",))
        if payload.get("posterior_calibration"):
            plot_reliability({f"{args.method}: {obs_name}": payload["posterior_calibration"]},
                             f"reliability · {title}", reliability_path(args.plot))
    return 0


def _print_summary(payload: dict) -> None:
    steps = [s for s in (5, 10, 20, 30, 40) if s <= len(payload["route_length"])]
    print(f"{payload['dataset']} · {payload['observations']} · {payload['method']} · turns {payload['turns']} · "
          f"{payload['n_routes']} routes · {payload['seconds']:.2f} s "
          f"({payload['seconds_per_route'] * 1e3:.1f} ms/route)")
    print("route length       " + " ".join(f"{s:>6d}" for s in steps))
    for key, label in (("top1", "top-1 current (%) "), ("top1_last5", "top-1 last-5 (%)  "),
                       ("published_top1_last5", "published (%)     ")):
        if key in payload:
            print(label + " " + " ".join(f"{100 * payload[key][s - 1]:6.1f}" for s in steps))
    if "max_abs_diff_vs_published" in payload:
        print(f"max |ours - published| over all lengths: {payload['max_abs_diff_vs_published']:.4f}")
    cal = payload.get("posterior_calibration")
    if cal:
        hi = cal["at_0.99"]
        acc = "-" if hi["accuracy"] is None else f"{100 * hi['accuracy']:.1f} %"
        print(f"posterior of the estimate: ECE {cal['ece']:.3f}, Brier {cal['brier']:.3f}, "
              f"right at p >= 0.99: {acc} of {hi['count']}")
