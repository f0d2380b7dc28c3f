"""``mapfilter localise``: live localisation on a built map, JSON Lines in, one JSON line out per observation.

Every line is checked and a bad one refused with its line number; the stream
goes on (:mod:`evaluation.dense.live`). The end is one summary line: exit 0
when any observation was localised, 2 when none was (an empty stream, or
every line refused). A reader that closes the output (``localise | head -1``)
ends the stream quietly.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path
from typing import IO, Any

from evaluation.arguments import (
    existing_file,
    float_in,
    input_stream,
    model_spec,
    output_file,
    output_stream,
    positive_float,
    positive_int,
    seed,
)
from evaluation.dense.live import RecordingLocaliser, StreamCounts, run_stream
from evaluation.exits import EXIT_OK
from evaluation.sensors import load_models, warnings_named_once
from mapfilter import HistogramFilter, NoUTurn, OdometryMotion, ParticleFilter, UniformSuccessors
from maps.errors import DataError
from maps.location_graph import LocationGraph
from observation_models.base import ObservationModel, TransitionModel

NAME = "localise"
HELP = ("Localise live: observations as JSON Lines on stdin (or --input), one JSON line out per observation "
        "(estimate, state, heading, mode probability, entropy, localised, smoothed estimate). The mode probability "
        "is the posterior probability that the truth lies within 10 m of the reported state (mapfilter trial "
        "measures how well it holds: its posterior_calibration).")
PROG = "mapfilter localise"
def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter localise``."""
    p.add_argument("--map", type=existing_file, required=True, help="built map .npz (build-map; 1-2 m for odometry)")
    p.add_argument("--observations", action="append", type=model_spec, required=True, metavar="SPEC",
                   help="observation model, in the order of the input's observation list: a registered name "
                        "(bsd, compass, ...) or module:Class[:json-kwargs], repeatable")
    p.add_argument("--transitions", action="append", type=model_spec, default=[], metavar="SPEC",
                   help="transition model, in the order of the input's between list (odometry, turns, "
                        "heading-change, module:Class[:json-kwargs]), repeatable")
    p.add_argument("--motion", default=None, choices=("uniform", "no-uturn", "odometry"),
                   help="motion model (default: odometry when an odometry model is given, else no-uturn)")
    p.add_argument("--max-distance", type=positive_float, default=40.0,
                   help="odometry motion: the longest move between two observations, metres (default 40)")
    p.add_argument("--jump", type=float_in(0.0, 1.0, hi_open=True, what="a probability in [0, 1)"), default=1e-3,
                   help="jump probability per step, in [0, 1) (default 1e-3)")
    p.add_argument("--method", default="bayes", choices=("bayes", "particle"))
    p.add_argument("--particles", type=positive_int, default=20_000)
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--input", type=input_stream, default="-", help="JSON Lines file of observations (default -: stdin)")
    p.add_argument("--output", type=output_stream, default="-",
                   help="where the JSON lines go, written line by line as they come (default -: stdout)")
    p.add_argument("--geojson", type=output_file, help="after the stream ends: the estimated track (GeoJSON)")
    p.add_argument("--html", type=output_file, help="after the stream ends: the offline viewer page of the run")
    p.add_argument("--mcap", type=output_file, metavar="FILE",  # issue 19: evaluation/robots/mcap_output.py
                   help="after the stream ends: the run for Foxglove / Rerun (MCAP, JSON)")
    p.add_argument("--html-max-steps", type=positive_int, default=None, metavar="N",
                   help="the viewer page shows at most N evenly spaced observations (default all; a long run's "
                        "posterior makes a large page)")


def _motion(args: argparse.Namespace, transitions: list[Any]) -> Any:
    kind = args.motion or ("odometry" if any(m.conditional for m in transitions) else "no-uturn")
    if args.jump >= 1.0:
        raise DataError(f"--jump {args.jump}: expected a probability in [0, 1)")
    if kind == "odometry":
        return OdometryMotion(max_distance_m=args.max_distance, jump_probability=args.jump)
    return (NoUTurn if kind == "no-uturn" else UniformSuccessors)(jump_probability=args.jump)


class _LazyLines:
    """A file opened at the first line written to it: a stream that localises nothing leaves no file."""

    def __init__(self, path: str) -> None:
        self.path, self._fh = path, None  # type: ignore[var-annotated]

    def write(self, text: str) -> int:
        if self._fh is None:
            self._fh = open(self.path, "w", encoding="utf-8")  # noqa: SIM115 - closed by close()
        return self._fh.write(text)

    def flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            with contextlib.suppress(BrokenPipeError):  # a pipe whose reader went away: nothing left to say
                self._fh.close()


def _quiet_stdout() -> None:
    """After a broken pipe: point stdout at /dev/null, so the interpreter's last flush cannot fail again."""
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, sys.stdout.fileno())
        finally:
            os.close(devnull)


def _refuse_outputs_over_stdin(args: argparse.Namespace) -> None:
    """``localise --output s.jsonl < s.jsonl``: standard input is a file the outputs would overwrite."""
    if args.input != "-":
        return
    try:
        given = os.fstat(sys.stdin.fileno())
    except (AttributeError, OSError, ValueError):  # no file behind stdin (a pipe, a terminal, a test's buffer)
        return
    for flag, path in (("--output", args.output), ("--geojson", args.geojson), ("--html", args.html)):
        if path and path != "-":
            with contextlib.suppress(OSError):
                if os.path.samestat(given, os.stat(path)):
                    raise DataError(f"{flag} {path}: would overwrite the input (standard input is that file); "
                                    "write the output elsewhere")


def run(args: argparse.Namespace) -> int:
    """Read the stream, write one line per observation; a malformed line is an error line, and the stream goes on."""
    _refuse_outputs_over_stdin(args)
    obs_models = load_models(args.observations, ObservationModel)
    trans_models = load_models(args.transitions, TransitionModel)
    graph = LocationGraph.load(args.map)
    motion = _motion(args, trans_models)
    if args.method == "bayes":
        filt = HistogramFilter(graph, obs_models, trans_models, motion)
    else:
        filt = ParticleFilter(graph, obs_models, args.particles, trans_models, motion, seed=args.seed)
    odo = next((k for k, m in enumerate(trans_models) if m.conditional), None)
    keep = 300 if args.html or args.geojson or args.mcap else 0
    live = RecordingLocaliser(filt, graph, odometry_index=odo, keep_top=keep)
    source = "stdin" if args.input == "-" else str(args.input)
    with contextlib.ExitStack() as stack:
        fin = sys.stdin.buffer if args.input == "-" else stack.enter_context(open(args.input, "rb"))
        fout: IO[str] | _LazyLines = sys.stdout if args.output == "-" else _LazyLines(str(args.output))
        if isinstance(fout, _LazyLines):
            stack.callback(fout.close)
        with warnings_named_once(PROG, [*obs_models, *trans_models]):
            counts = run_stream(live, fin, fout, sys.stderr, source=source, prog=PROG)  # type: ignore[arg-type]
    if counts.closed:
        _quiet_stdout()
    return _finish(args, live, counts, source)


def _finish(args: argparse.Namespace, live: RecordingLocaliser, counts: StreamCounts, source: str) -> int:
    """The outputs written after the stream, and the one summary line; the exit code."""
    wanted = [flag for flag, value in (("--html", args.html), ("--geojson", args.geojson), ("--mcap", args.mcap))
              if value]
    if counts.localised == 0 and not counts.closed:
        what = f"every line of the stream was refused ({counts.refused})" if counts.refused else "the stream was empty"
        left = f"; nothing written to {' and '.join(wanted)}" if wanted else ""
        raise DataError(f"{source}: no observation localised: {what}{left}")
    size = live.write_outputs(geojson=args.geojson, html=args.html, observations=", ".join(args.observations),
                              html_max_steps=args.html_max_steps) if (args.html or args.geojson) and live.records \
        else None
    if args.mcap and live.records:
        from evaluation.robots.mcap_output import localise_mcap

        localise_mcap(args.mcap, live, live.graph, args.observations)
    if counts.closed:  # the reader went away: end quietly
        return EXIT_OK
    refused = f", {counts.refused} line{'s' if counts.refused != 1 else ''} refused"
    page = ""
    if size is not None:
        n = len(live.records)
        shown = f"{min(n, args.html_max_steps)} of {n}" if args.html_max_steps and args.html_max_steps < n else str(n)
        page = f"; viewer page {Path(args.html).name}: {size / 1e6:.1f} MB, {shown} observations"
        if size > 20e6 and not args.html_max_steps:
            page += " (--html-max-steps N makes it smaller)"
    meaning = (f"; mode_probability: the posterior probability that the truth lies within {live.mode_radius_m:g} m "
               "of the reported state")
    print(f"{PROG}: {counts.localised} observation{'s' if counts.localised != 1 else ''} localised{refused}{page}"
          f"{meaning}", file=sys.stderr)
    return EXIT_OK
