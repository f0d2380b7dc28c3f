"""``python -m evaluation.calibration``: fit models through the filter and write calibration files.

Sub-commands::

    python -m evaluation.calibration streetlearn AREA [AREA ...] [--out FILE] [--embedding-distance relative]
            [--sources S,S,...] [--no-pooled]
        the shipped StreetLearn fits: one per area and one pooled over all
        (default --out: observation_models/calibrations/streetlearn.json);
        ``python -m evaluation.calibration AREA AREA`` is the same

    python -m evaluation.calibration fit --dataset AREA --observations SPEC [--embedding-distance relative] --out FILE
        the StreetLearn models of one source (or fused:<a>+<b>, bsd:all) fitted on
        AREA: ``mapfilter evaluate --dataset OTHER --calibration-file FILE``

    python -m evaluation.calibration fit --map MAP.npz --observations SPEC [...] [--transitions SPEC ...]
            [--turns binary] [--alpha 0.75] [--q Q] [--routes 200] [--length 40] [--seed 1]
            [--method bayes|particle] [--only KEY ...] [--joint] --out FILE
        a user's model specs fitted on virtual users of MAP:
        ``mapfilter evaluate --map OTHER.npz --observations SPEC --calibration-file FILE``

Every fit maximises the log posterior probability of the true state at every
step, through the filter (:mod:`evaluation.calibration.through_filter`); the
file records what was fitted, where, by which score, the values and whether
each fit converged.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

from evaluation.arguments import (
    CommandParser,
    classifier_accuracy,
    existing_dir,
    existing_file,
    float_in,
    int_in,
    model_spec,
    output_file,
    positive_int,
    seed,
    text,
    turn_threshold,
)
from evaluation.calibration.shipped import DISTANCES, EMBEDDING_DISTANCE, SHIPPED
from evaluation.exits import script
from evaluation.outputs import OutputFile, OutputPlan
from maps.atomic import atomic_open, write_json

SHIPPED_PATH = Path(__file__).resolve().parents[2] / "observation_models" / "calibrations" / SHIPPED
PROG = "python -m evaluation.calibration"


def _parser() -> argparse.ArgumentParser:
    p = CommandParser(prog=PROG, description="Fit models through the filter; write calibration files.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=CommandParser)
    s = sub.add_parser("streetlearn", help="the shipped StreetLearn fits (one per area, one pooled)")
    s.add_argument("areas", nargs="+", type=existing_dir, help="StreetLearn area folders")
    s.add_argument("--out", type=output_file, default=OutputFile(str(SHIPPED_PATH)),
                   help=f"the calibration file (default: the shipped {SHIPPED})")
    s.add_argument("--embedding-distance", choices=DISTANCES, default=EMBEDDING_DISTANCE,
                   help="the embeddings' kernel: on distances as measured (default, shipped) or relative to each "
                        "panorama's nearest tile")
    s.add_argument("--sources", type=text, default=None, metavar="S,S,...",
                   help="fit only these sources and the shipped combinations of them (default: all)")
    s.add_argument("--no-pooled", dest="pooled", action="store_false",
                   help="leave out the fit pooled over the areas (the one areas outside the benchmark get)")
    f = sub.add_parser("fit", help="fit one source's models on an area, or a user's model specs on a map")
    src = f.add_mutually_exclusive_group(required=True)
    src.add_argument("--dataset", type=existing_dir, help="StreetLearn area folder to fit on")
    src.add_argument("--map", type=existing_file, help="built map .npz: virtual users observe through the specs")
    f.add_argument("--observations", action="append", type=model_spec, required=True, metavar="SPEC",
                   help="with --dataset: one source (bsd:<net>, es:<s>, mes:<v>, fused:<a>+<b>, bsd:all); with "
                        "--map: the observation model specs (repeatable), as mapfilter evaluate takes them")
    f.add_argument("--transitions", action="append", type=model_spec, default=[], metavar="SPEC",
                   help="with --map: transition model specs besides the turns (repeatable)")
    f.add_argument("--turns", default="binary", choices=("none", "binary", "lr"), help="with --map (default binary)")
    f.add_argument("--turn-threshold", type=turn_threshold, default=None, help="with --map: degrees")
    f.add_argument("--alpha", type=classifier_accuracy, default=0.75, help="with --map: the users' bit accuracy")
    f.add_argument("--q", type=float_in(0.5, 1.0, lo_open=True, what="a classifier accuracy in (0.5, 1]"),
                   default=None, help="with --map: the filter's starting q (models taking q)")
    f.add_argument("--routes", type=positive_int, default=200, help="with --map: virtual users (default 200)")
    f.add_argument("--length", type=int_in(2), default=40, help="with --map: route length (default 40)")
    f.add_argument("--seed", type=seed, default=1, help="with --map: the users' seed (default 1; evaluate's is 0)")
    f.add_argument("--method", default="bayes", choices=("bayes", "particle"), help="the filter fitted through")
    f.add_argument("--only", action="append", type=text, default=None, metavar="KEY",
                   help="with --map: fit only this parameter (<spec>.<name>, turns.eps, <spec>.exponent), repeatable")
    f.add_argument("--joint", action="store_true", help="with --map: one exponent per observation model too")
    f.add_argument("--embedding-distance", choices=DISTANCES, default=EMBEDDING_DISTANCE,
                   help="with --dataset: the embeddings' kernel, on distances as measured (default) or relative to "
                        "each panorama's nearest tile")
    f.add_argument("--out", type=output_file, required=True, help="the calibration file to write")
    return p


def _write_compact(path: str, content: dict) -> None:
    """JSON without indentation: the areas' fingerprints are long lists of integers."""
    with atomic_open(path) as fh:
        json.dump(content, fh, separators=(",", ":"))


@script(PROG)
def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(argv or [])
    if args_list and args_list[0] not in ("streetlearn", "fit", "-h", "--help"):
        args_list = ["streetlearn", *args_list]  # the former form: python -m evaluation.calibration AREA AREA
    args = _parser().parse_args(args_list)
    with OutputPlan() as plan:
        plan.declare_args(args)  # the output is checked before hours of fitting
        if args.command == "streetlearn":
            from evaluation.calibration.streetlearn_fit import fit_calibrations

            sources = None if args.sources is None else [x.strip() for x in args.sources.split(",") if x.strip()]
            content = fit_calibrations(args.areas, distance=args.embedding_distance, sources=sources,
                                       pooled=args.pooled)
            _write_compact(args.out, content)
            print(f"wrote {len(content['fits'])} fits ({', '.join(f['name'] for f in content['fits'])}) to {args.out}")
            return 0
        if args.dataset:
            from evaluation.calibration.streetlearn_fit import fit_file_content
            from maps.errors import DataError

            if len(args.observations) != 1:
                raise DataError("--observations: give one source with --dataset (fused:<a>+<b> for several)")
            content = fit_file_content(args.dataset, args.observations[0], distance=args.embedding_distance)
            _write_compact(args.out, content)
        else:
            from evaluation.calibration.model_fit import fit_specs

            content = fit_specs(args.map, args.observations, args.transitions, args.turns, args.alpha, args.routes,
                                args.length, args.seed, args.method, args.turn_threshold, args.q, args.only,
                                args.joint)
            write_json(args.out, content)
        print(f"wrote the fit to {args.out}")
    return 0
