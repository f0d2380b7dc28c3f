"""The trial's report table (issue 11, item 6): the chosen design on the development and the test area.

Rows: bayes and particle, without and with a simulated compass (15°), and with
a simulated heading-change sensor (10°), plus the ORACLE (our map's bits
instead of the CNN bits) and the trial as it ran before the design study.
Columns: % of routes within 5 / 10 / 25 / 50 m at L = 40 and % ever localised.

Areas (each one's bits' model fitted on the *other*):

* the development area: unionsquare5k routes inside the midtown extract,
  calibrated on wallstreet5k (where the design was chosen);
* the test area: wallstreet5k, the first 200 routes (all rows) and all 500
  (the chosen design, bayes), calibrated on unionsquare5k.

Nothing here is fitted or chosen: every row runs
:data:`evaluation.dense.design.CHOSEN` (or the labelled variant) exactly as
``mapfilter trial`` does.

Run::

    python -m evaluation.studies.trial_report \\
        --dev ../shared/data/streetlearn/unionsquare5k ../shared/data/osm/manhattan_midtown_chelsea.osm.pbf \\
        --test ../shared/data/streetlearn/wallstreet5k ../shared/data/osm/manhattan_lower_financial_district.osm.pbf \\
        --json results/trial_report.json --markdown results/trial_report.md
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

from evaluation.arguments import CommandParser, cache_dir, existing_path, output_file, positive_int
from evaluation.dense.design import BEFORE, CHOSEN, TrialDesign, TrialSetup
from evaluation.dense.inputs import default_cache_dir, prepare
from evaluation.dense.run import run_trial
from evaluation.dense.scores import headline
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from maps.atomic import atomic_open, write_json

#: (label, method, setup changes, design) of each row
ROWS: tuple[tuple[str, str, dict[str, Any], TrialDesign], ...] = (
    ("bayes", "bayes", {}, CHOSEN),
    ("particle", "particle", {}, CHOSEN),
    ("bayes, compass 15", "bayes", {"compass_deg": 15.0}, CHOSEN),
    ("particle, compass 15", "particle", {"compass_deg": 15.0}, CHOSEN),
    ("bayes, heading change 10", "bayes", {"heading_change_deg": 10.0}, CHOSEN),
    ("particle, heading change 10", "particle", {"heading_change_deg": 10.0}, CHOSEN),
    ("ORACLE bits, bayes", "bayes", {"oracle_bits": True}, CHOSEN),
    ("ORACLE bits, bayes, compass 15", "bayes", {"oracle_bits": True, "compass_deg": 15.0}, CHOSEN),
    ("before the study, bayes", "bayes", {}, BEFORE),
)


def run_area(label: str, dataset: str, osm: str, calibrate_on: tuple[str, str], n_routes: int | None,
             rows: Sequence[tuple[str, str, dict[str, Any], TrialDesign]], particles: int, cache_dir: Any,
             progress: bool) -> list[dict[str, Any]]:
    """Every row on one area; one prepared input per distinct setup."""
    out = []
    prepared: dict[str, Any] = {}
    for name, method, changes, design in rows:
        setup = dataclasses.replace(TrialSetup(n_routes=n_routes), **changes)
        key = repr(sorted(changes.items()))
        if key not in prepared:
            prepared[key] = prepare(setup, dataset, osm, calibrate_on, cache_dir, progress=False)
        t0 = time.perf_counter()
        result = run_trial(prepared[key], design, method, particles, setup.seed, smooth=False, progress=False)
        p = result.payload
        row = {"area": label, "dataset": p["dataset"], "n_routes": p["n_routes"], "variant": name, "method": method,
               **headline(p), "recovery": p["recovery"], "calibration": p["calibration"],
               "seconds_per_route": p["seconds_per_route"], "seconds": round(time.perf_counter() - t0, 1)}
        out.append(row)
        if progress:
            print(f"{label:18s} {name:34s} " + " ".join(f"{row[k]:5.1f}" for k in
                                                      ("within_5m", "within_10m", "within_25m", "within_50m",
                                                       "ever_localised")) + f"  ({row['seconds']:.0f} s)", flush=True)
    return out


def markdown(rows: Sequence[dict[str, Any]]) -> str:
    lines = ["| area | variant | routes | ≤ 5 m | ≤ 10 m | ≤ 25 m | ≤ 50 m | ever localised |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['dataset']} ({r['area']}) | {r['variant']} | {r['n_routes']} | {r['within_5m']:.1f} | "
                     f"{r['within_10m']:.1f} | {r['within_25m']:.1f} | {r['within_50m']:.1f} | "
                     f"{r['ever_localised']:.1f} |")
    return "\n".join(lines)


@script("python -m evaluation.studies.trial_report")
def main(argv: Sequence[str] | None = None) -> int:
    p = CommandParser(prog="python -m evaluation.studies.trial_report", description=__doc__.split("\n")[0])
    p.add_argument("--dev", nargs=2, type=existing_path, required=True, metavar=("DATASET", "OSM"),
                   help="the development area")
    p.add_argument("--test", nargs=2, type=existing_path, required=True, metavar=("DATASET", "OSM"),
                   help="the test area")
    p.add_argument("--particles", type=positive_int, default=20_000)
    p.add_argument("--only", choices=("dev", "test"), default=None,
                   help="run one area's rows only (two processes can then share the cores)")
    p.add_argument("--skip-all-routes", action="store_true", help="leave out the all-routes run of the test area")
    p.add_argument("--cache-dir", type=cache_dir, default=None)
    p.add_argument("--json", type=output_file, required=True)
    p.add_argument("--markdown", type=output_file, default=None)
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)  # the outputs checked before hours of trials
        cache = args.cache_dir or plan.cache(default_cache_dir(), "--cache-dir")  # a cold cache is built here
        dev, test = tuple(args.dev), tuple(args.test)
        rows = []
        if args.only != "test":
            rows += run_area("development", dev[0], dev[1], test, None, ROWS, args.particles, cache, True)
        if args.only != "dev":
            rows += run_area("test, first 200", test[0], test[1], dev, 200, ROWS, args.particles, cache, True)
        if args.only != "dev" and not args.skip_all_routes:
            rows += run_area("test, all", test[0], test[1], dev, None, ROWS[:1], args.particles, cache, True)
        write_json(args.json, {"design": CHOSEN.as_dict(), "before": BEFORE.as_dict(), "rows": rows})
        table = markdown(rows)
        if args.markdown:
            with atomic_open(args.markdown) as f:
                f.write(table + "\n")
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
