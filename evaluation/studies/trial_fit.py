"""Fit the dense trial's sensor parameters through its filter on the development area (issue 17), as a design file.

Three fits, each through the trial's own histogram filter by the log score of
the true state (:mod:`evaluation.dense.fit`), on the development area only:

1. the bits' temperature, the turn error rate and the odometry's relative σ,
   with the sensors every trial has (bits, odometry, turns);
2. the map's heading error against a compass (``--compass``, default 15°)
   and the compass model's outlier weight (a heading no road explains), the
   first fit's values kept;
3. the map's heading-change error, the heading-change outlier weight and the
   turn code's error beside it (``--heading-change``, default 10°; the turn
   code and the heading change read the same headings, so they are weighed
   together), the first fit's values kept.

A fourth, run only when asked (``--stages 4``), turns the bits' error runs on
(:class:`observation_models.bit_errors.BitErrorRunModel`, counted on the
calibration area) and fits the exponent of their correction with the bits'
temperature beside it (the two read the same readings, so they are weighed
together), the other values kept; its log score against the first fit's says
whether the runs are worth modelling.

``--stages 3`` refits only the third, from the chosen design (the others'
values as they are), or from the design of ``--start FILE``.

The design file it writes (``--out``) is what ``mapfilter trial --design
FILE`` reads; its ``fits`` say what was fitted, where, and how well.

Run::

    python -m evaluation.studies.trial_fit --dataset ../shared/data/streetlearn/unionsquare5k \\
        --osm ../shared/data/osm/manhattan_midtown_chelsea.osm.pbf \\
        --calibrate-on ../shared/data/streetlearn/wallstreet5k \\
            ../shared/data/osm/manhattan_lower_financial_district.osm.pbf \\
        --routes 80 --out fitted_design.json
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence
from typing import Any

from evaluation.arguments import (
    CommandParser,
    cache_dir,
    existing_dir,
    existing_file,
    existing_path,
    not_a_path,
    output_file,
    positive_float,
    positive_int,
)
from evaluation.dense.design import CHOSEN, TrialDesign, TrialSetup
from evaluation.dense.fit import fit_design
from evaluation.dense.inputs import default_cache_dir, prepare
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from maps.atomic import write_json

BASE_FIELDS = ("temperature", "turn_eps", "odometry_sigma_rel")


def fit_stages(dataset: str, osm: str, calibrate_on: tuple[str, str], routes: int | None, compass_deg: float,
               heading_change_deg: float, cache_dir: Any, max_evaluations: int, progress: bool,
               start: TrialDesign = CHOSEN, only: Sequence[int] = (1, 2, 3)
               ) -> tuple[TrialDesign, list[dict[str, Any]]]:
    """The fits in turn (``only``: which of the four); the design with every fitted value, and the fits'
    records (each with its ``stage``)."""
    records = []
    design = start
    stages: list[tuple[TrialSetup, Sequence[str]]] = [
        (TrialSetup(n_routes=routes), BASE_FIELDS),
        (TrialSetup(n_routes=routes, compass_deg=compass_deg), ("compass_map_deg", "compass_outlier")),
        (TrialSetup(n_routes=routes, heading_change_deg=heading_change_deg),
         ("heading_change_map_deg", "heading_change_outlier", "heading_change_turn_eps")),
        (TrialSetup(n_routes=routes), ("temperature", "error_runs_exponent"))]
    for k, (setup, fields) in enumerate(stages, start=1):
        if k not in only:
            continue
        if "error_runs_exponent" in fields:
            design = dataclasses.replace(design, error_runs=True)
        inputs = prepare(setup, dataset, osm, calibrate_on, cache_dir, progress=progress, map_definition=design.map)
        fitted, record = fit_design(inputs, design, fields, max_evaluations=max_evaluations, progress=progress)
        record["stage"] = k
        record["sensors"] = {"compass_deg": setup.compass_deg, "heading_change_deg": setup.heading_change_deg}
        records.append(record)
        design = fitted
        print(f"fitted {', '.join(f'{k} = {v:g}' for k, v in record['design_fields'].items())}: log score "
              f"{record['log_score_at_start']:.4f} -> {record['log_score']:.4f} "
              f"({'converged' if record['converged'] else 'did NOT converge: ' + record['message']}; "
              f"{record['evaluations']} runs; {record['floored_steps']} of {record['steps_scored']} scored steps "
              f"give the truth at most the floor)")
    return design, records


@not_a_path
def _stages(text: str) -> tuple[int, ...]:
    """``--stages``: some of 1, 2, 3, 4, comma-separated."""
    try:
        stages = tuple(sorted({int(t) for t in text.split(",") if t.strip()}))
    except ValueError:
        stages = ()
    if not stages or any(k not in (1, 2, 3, 4) for k in stages):
        raise argparse.ArgumentTypeError(f"expected some of 1,2,3,4 comma-separated, got {text!r}")
    return stages


@script("python -m evaluation.studies.trial_fit")
def main(argv: Sequence[str] | None = None) -> int:
    p = CommandParser(prog="python -m evaluation.studies.trial_fit", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", type=existing_dir, required=True, help="the development StreetLearn area")
    p.add_argument("--osm", type=existing_file, required=True, help="its OSM extract")
    p.add_argument("--calibrate-on", nargs=2, type=existing_path, metavar=("DIR", "OSM"), required=True,
                   help="the area the bits' model is counted on (never the evaluated one)")
    p.add_argument("--routes", type=positive_int, default=None, help="the first N test routes (default all)")
    p.add_argument("--compass", type=positive_float, default=15.0, help="the simulated compass σ of fit 2, degrees")
    p.add_argument("--heading-change", type=positive_float, default=10.0,
                   help="the simulated heading-change σ of fit 3, degrees")
    p.add_argument("--max-evaluations", type=positive_int, default=40, help="filter runs per fit at most")
    p.add_argument("--start", type=existing_file, default=None, metavar="FILE",
                   help="the design the fits start from (a design file or a trial's JSON; default: the chosen one)")
    p.add_argument("--stages", type=_stages, default=(1, 2, 3),
                   help="which fits to run, comma-separated (default 1,2,3; 4: the bits' error runs, turned on); "
                        "the others keep the start design's")
    p.add_argument("--cache-dir", type=cache_dir, default=None, help="dense maps' cache (default: the trial's)")
    p.add_argument("--out", type=output_file, required=True, help="the fitted design file (JSON)")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        cache = args.cache_dir or plan.cache(default_cache_dir(), "--cache-dir")  # a cold cache is built here
        start = CHOSEN if args.start is None else TrialDesign.from_file(args.start, "--start")
        design, records = fit_stages(args.dataset, args.osm, tuple(args.calibrate_on), args.routes, args.compass,
                                     args.heading_change, cache, args.max_evaluations, not args.quiet,
                                     start=start, only=args.stages)
        changed = design.differences(CHOSEN)
        write_json(args.out, {"format": "mapfilter-trial-design/1",
                              "chosen_on": (f"fitted through the trial's filter on {records[0]['area']} "
                                            f"({records[0]['routes']} routes; python -m evaluation.studies.trial_fit)"),
                              "how": {"fit": "python -m evaluation.studies.trial_fit " + " ".join(
                                  argv if argv is not None else sys.argv[1:])},
                              "design": design.as_dict(),
                              "changed_from_chosen": changed, "fits": records})
        print(f"design written to {args.out}; changed from the chosen design: {changed}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
