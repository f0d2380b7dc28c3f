"""How much of the dense trial's misses the bits' calibration area explains (issue 17): the trial's transfer gap.

The trial counts its bits' model (the CNN's confusion against our map) on a
calibration area that is never the evaluated one, and its sensors' parameters
are fitted on the development area (:mod:`evaluation.studies.trial_fit`). This
study runs the same trial (the chosen design, bayes, no smoother) twice per
set of sensors on the test area:

* **transferred**: the bits counted on the other area (the result, what
  ``mapfilter trial --calibrate-on OTHER`` gives);
* **in-area**: the bits counted on the test area itself. That count has seen
  the test area's panoramas and their map states, so it is **never a
  result**, printed and recorded as ``IN-AREA (leaks)``. The design's fitted
  parameters (temperature, turn error, odometry, the sensors' errors) stay the
  development area's, so it is not an upper bound either: those were fitted
  beside the other area's count (on the development area the in-area count
  scores lower within 5 m). It measures what carrying the CNN's confusion from
  one area to the other changes, the rest held.

Each run reports the share within 5 m, the mode probability's calibration
against the truth (``posterior_calibration``) and against the truth's map state
(``posterior_calibration_on_map``: what the map's disagreement with the world
leaves out). A goal missed in-area too is not missed because the CNN's errors
differ between the areas.

Run::

    python -m evaluation.studies.trial_transfer_gap \\
        --test ../shared/data/streetlearn/wallstreet5k ../shared/data/osm/manhattan_lower_financial_district.osm.pbf \\
        --other ../shared/data/streetlearn/unionsquare5k ../shared/data/osm/manhattan_midtown_chelsea.osm.pbf \\
        --routes 200 --json results/trial_transfer_gap.json --markdown results/trial_transfer_gap.md
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

from evaluation.arguments import (
    CommandParser,
    cache_dir,
    existing_path,
    not_a_path,
    output_file,
    positive_float,
    positive_int,
)
from evaluation.calibration.leakage import refuse_leakage
from evaluation.dense.design import CHOSEN, TrialSetup
from evaluation.dense.inputs import LabelledBits, calibration_area, default_cache_dir, prepare
from evaluation.dense.run import run_trial
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from maps.atomic import write_json, write_text
from maps.streetlearn import StreetLearnArea

IN_AREA = ("IN-AREA (leaks: the bits' confusion is counted on the test area itself, the design's other fits held; "
           "never a result)")
#: the route lengths the tables read
LENGTHS = (10, 20, 40)


@not_a_path
def _cells(text: str) -> tuple[str, ...]:
    """``--cells``: some of bits, compass, heading-change, comma-separated."""
    cells = tuple(t.strip() for t in text.split(",") if t.strip())
    if not cells or any(c not in ("bits", "compass", "heading-change") for c in cells):
        raise argparse.ArgumentTypeError(f"expected some of bits,compass,heading-change comma-separated, got {text!r}")
    return cells


def setup_of(cell: str, routes: int | None, compass_deg: float, heading_change_deg: float) -> TrialSetup:
    """The trial's sensors for one cell: the bits (and odometry, turns) alone, or with a compass or a heading
    change."""
    return TrialSetup(n_routes=routes, compass_deg=compass_deg if cell == "compass" else None,
                      heading_change_deg=heading_change_deg if cell == "heading-change" else None)


def summary(payload: dict[str, Any]) -> dict[str, Any]:
    """What the tables read from one trial's payload."""
    lengths = [n for n in LENGTHS if n <= len(payload["within_5m"])]

    def block(cal: dict[str, Any]) -> dict[str, Any]:
        if not cal.get("n"):
            return {"n": 0}
        return {k: cal[k] for k in ("n", "ece", "brier", "at_0.9", "at_0.99")} | (
            {"left_out": cal["left_out"]} if "left_out" in cal else {})

    return {"within_5m": {str(n): round(100 * payload["within_5m"][n - 1], 1) for n in lengths},
            "within_10m": {str(n): round(100 * payload["within_10m"][n - 1], 1) for n in lengths},
            "posterior_calibration": block(payload["posterior_calibration"]),
            "posterior_calibration_on_map": block(payload["posterior_calibration_on_map"]),
            "bits_model": payload["calibration"]}


def run_pair(test: tuple[str, str], other: tuple[str, str], setup: TrialSetup, own: LabelledBits, cache: Any,
             progress: bool) -> dict[str, Any]:
    """One cell, transferred and in-area (``own``: the bits labelled on the test area itself): the same routes,
    simulated sensors and design."""
    inputs = prepare(setup, test[0], test[1], other, cache, progress=progress, map_definition=CHOSEN.map)
    transferred = run_trial(inputs, CHOSEN, smooth=False, progress=progress).payload
    inputs.calibration = own
    in_area = run_trial(inputs, CHOSEN, smooth=False, progress=progress).payload
    return {"transferred": summary(transferred), "in_area": summary(in_area)}


def _at(block: dict[str, Any]) -> str:
    at = block.get("at_0.9")
    if not at or not at["count"]:
        return "–"
    return f"{100 * at['accuracy']:.1f} % ({at['count']})"


def _within(r: dict[str, Any]) -> str:
    return " / ".join(f"{v:.1f}" for v in r["within_5m"].values())


def _ece(r: dict[str, Any], key: str) -> str:
    return f"{r[key]['ece']:.3f}" if r[key].get("n") else "–"


def markdown(result: dict[str, Any]) -> str:
    """One row per cell: transferred → in-area."""
    header = ("| sensors | within 5 m % at L = 10 / 20 / 40 | ECE (truth) | ECE (its map state) | "
              "right at p ≥ 0.9, truth (count) | right at p ≥ 0.9, its map state (count) |")
    lines = [f"In-area: {IN_AREA}.", "",
             (f"{result['test']} ({result['routes']} routes), bits counted on {result['other']} → on "
              f"{result['test']}; bayes, chosen design, no smoother."), "",
             header, "| --- | --- | --- | --- | --- | --- |"]
    for cell, pair in result["cells"].items():
        t, o = pair["transferred"], pair["in_area"]
        lines.append(f"| {cell} | {_within(t)} → {_within(o)} | {_ece(t, 'posterior_calibration')} → "
                     f"{_ece(o, 'posterior_calibration')} | {_ece(t, 'posterior_calibration_on_map')} → "
                     f"{_ece(o, 'posterior_calibration_on_map')} | {_at(t['posterior_calibration'])} → "
                     f"{_at(o['posterior_calibration'])} | {_at(t['posterior_calibration_on_map'])} → "
                     f"{_at(o['posterior_calibration_on_map'])} |")
    return "\n".join(lines) + "\n"


@script("python -m evaluation.studies.trial_transfer_gap")
def main(argv: Sequence[str] | None = None) -> int:
    p = CommandParser(prog="python -m evaluation.studies.trial_transfer_gap", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--test", nargs=2, type=existing_path, metavar=("DIR", "OSM"), required=True,
                   help="the evaluated StreetLearn area and its OSM extract")
    p.add_argument("--other", nargs=2, type=existing_path, metavar=("DIR", "OSM"), required=True,
                   help="the area the bits are counted on in the transferred run (never the evaluated one)")
    p.add_argument("--routes", type=positive_int, default=None, help="the first N test routes (default all)")
    p.add_argument("--cells", type=_cells, default=("bits", "compass", "heading-change"),
                   help="which sensor sets to run, comma-separated (default bits,compass,heading-change)")
    p.add_argument("--compass", type=positive_float, default=15.0, help="the simulated compass σ, degrees")
    p.add_argument("--heading-change", type=positive_float, default=10.0,
                   help="the simulated heading-change σ, degrees")
    p.add_argument("--cache-dir", type=cache_dir, default=None, help="dense maps' cache (default: the trial's)")
    p.add_argument("--json", type=output_file, required=True)
    p.add_argument("--markdown", type=output_file, default=None)
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    test, other = (str(args.test[0]), str(args.test[1])), (str(args.other[0]), str(args.other[1]))
    with OutputPlan() as plan:
        plan.declare_args(args)
        test_area = StreetLearnArea(test[0])
        refuse_leakage(test_area, StreetLearnArea(other[0]), "--other")  # the transferred run obeys the rule
        cache = args.cache_dir or plan.cache(default_cache_dir(), "--cache-dir")
        result: dict[str, Any] = {"how": "python -m evaluation.studies.trial_transfer_gap", "method": "bayes",
                                  "design": "chosen", "smoother": False, "in_area": IN_AREA,
                                  "test": test_area.name, "other": StreetLearnArea(other[0]).name,
                                  "routes": args.routes, "cells": {}}
        setups = [setup_of(cell, args.routes, args.compass, args.heading_change) for cell in args.cells]
        # the leak this study measures: the bits counted on the test area itself (test=None: no leakage check);
        # one count for every cell, which all read the same CNN's bits
        own = calibration_area(test[0], test[1], setups[0], CHOSEN.map, cache, not args.quiet)
        for cell, setup in zip(args.cells, setups):
            pair = run_pair(test, other, setup, own, cache, not args.quiet)
            result["cells"][cell] = pair
            t, o = pair["transferred"], pair["in_area"]
            print(f"{cell:15s} within 5 m at L = {LENGTHS[-1]}: {list(t['within_5m'].values())[-1]:.1f} -> "
                  f"{list(o['within_5m'].values())[-1]:.1f} % in-area; ECE {t['posterior_calibration']['ece']:.3f} "
                  f"-> {o['posterior_calibration']['ece']:.3f}; against the map state "
                  f"{t['posterior_calibration_on_map'].get('ece', float('nan')):.3f} -> "
                  f"{o['posterior_calibration_on_map'].get('ece', float('nan')):.3f}", flush=True)
        write_json(args.json, result)
        if args.markdown:
            write_text(args.markdown, markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
