"""``mapfilter localise``: live localisation on a built map, JSON Lines in, one JSON line out per observation."""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path
from typing import IO, Any

from evaluation.arguments import existing_file, output_file, positive_float, positive_int, probability, seed
from evaluation.dense.live import RecordingLocaliser, run_stream
from evaluation.sensors import load_models
from mapfilter import HistogramFilter, NoUTurn, OdometryMotion, ParticleFilter, UniformSuccessors
from maps.errors import DataError
from maps.location_graph import LocationGraph
from observation_models.base import ObservationModel, TransitionModel

NAME = "localise"
HELP = ("Localise live: observations as JSON Lines on stdin (or --input), one JSON line out per observation "
        "(estimate, state, heading, mode probability, entropy, localised, smoothed estimate).")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter localise``."""
    p.add_argument("--map", type=existing_file, required=True, help="built map .npz (build-map; 1-2 m for odometry)")
    p.add_argument("--observations", action="append", required=True, metavar="SPEC",
                   help="observation model, in the order of the input's observation list: a registered name "
                        "(bsd, compass, ...) or module:Class[:json-kwargs], repeatable")
    p.add_argument("--transitions", action="append", default=[], metavar="SPEC",
                   help="transition model, in the order of the input's between list (odometry, turns, "
                        "heading-change, module:Class[:json-kwargs]), repeatable")
    p.add_argument("--motion", default=None, choices=("uniform", "no-uturn", "odometry"),
                   help="motion model (default: odometry when an odometry model is given, else no-uturn)")
    p.add_argument("--max-distance", type=positive_float, default=40.0,
                   help="odometry motion: the longest move between two observations, metres (default 40)")
    p.add_argument("--jump", type=probability, default=1e-3, help="jump probability per step (default 1e-3)")
    p.add_argument("--method", default="bayes", choices=("bayes", "particle"))
    p.add_argument("--particles", type=positive_int, default=20_000)
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--input", default="-", help="JSON Lines file of observations (default -: stdin)")
    p.add_argument("--output", default="-", help="where the JSON lines go (default -: stdout)")
    p.add_argument("--geojson", type=output_file, help="after the stream ends: the estimated track (GeoJSON)")
    p.add_argument("--html", type=output_file, help="after the stream ends: the offline viewer page of the run")
    p.add_argument("--mcap", type=output_file, metavar="FILE",  # issue 19: evaluation/robots/mcap_output.py
                   help="after the stream ends: the run for Foxglove / Rerun (MCAP, JSON)")


def _motion(args: argparse.Namespace, transitions: list[Any]) -> Any:
    kind = args.motion or ("odometry" if any(m.conditional for m in transitions) else "no-uturn")
    if args.jump >= 1.0:
        raise DataError(f"--jump {args.jump}: expected a probability in [0, 1)")
    if kind == "odometry":
        return OdometryMotion(max_distance_m=args.max_distance, jump_probability=args.jump)
    return (NoUTurn if kind == "no-uturn" else UniformSuccessors)(jump_probability=args.jump)


def run(args: argparse.Namespace) -> int:
    """Read the stream, write one line per observation; a malformed line is an error line, and the stream goes on."""
    obs_models = load_models(args.observations, ObservationModel)
    trans_models = load_models(args.transitions, TransitionModel)
    if args.input != "-" and not Path(args.input).is_file():
        raise DataError(f"--input {args.input}: file not found")
    if args.output != "-" and (Path(args.output).is_dir() or not Path(args.output).resolve().parent.is_dir()):
        raise DataError(f"--output {args.output}: expected a file in an existing folder (the lines are streamed)")
    graph = LocationGraph.load(args.map)
    motion = _motion(args, trans_models)
    if args.method == "bayes":
        filt = HistogramFilter(graph, obs_models, trans_models, motion)
    else:
        filt = ParticleFilter(graph, obs_models, args.particles, trans_models, motion, seed=args.seed)
    odo = next((k for k, m in enumerate(trans_models) if m.conditional), None)
    keep = 300 if args.html or args.geojson or args.mcap else 0
    live = RecordingLocaliser(filt, graph, odometry_index=odo, keep_top=keep)
    with contextlib.ExitStack() as stack:
        fin: IO[str] = sys.stdin if args.input == "-" else stack.enter_context(open(args.input))
        fout: IO[str] = sys.stdout if args.output == "-" else stack.enter_context(open(args.output, "w"))
        done, refused = run_stream(live, fin, fout, sys.stderr, len(obs_models), len(trans_models),
                                   source="stdin" if args.input == "-" else args.input)
    print(f"mapfilter localise: {done} observations, {refused} lines refused", file=sys.stderr)
    if (args.geojson or args.html) and live.records:
        live.write_outputs(geojson=args.geojson, html=args.html, observations=", ".join(args.observations))
    if args.mcap and live.records:
        from evaluation.robots.mcap_output import localise_mcap

        localise_mcap(args.mcap, live, graph, args.observations)
    return 0
