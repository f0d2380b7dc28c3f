"""How much of a calibration goal a fit misses by being made on another area (issue 17): the transfer gap.

Every StreetLearn evaluation uses, by the one leakage rule, the fit made on
the *other* area. Where a goal of issue 17 is missed (ECE ≤ 0.03, ≥ 99 % of
the estimates reported at p ≥ 0.99 right, fused at or above its parts, fused
MES + BSD at or above the published curve), this study runs the same
``mapfilter evaluate --method bayes --turns binary`` twice per area and
source:

* **transferred**: the shipped fit the leakage rule picks (the result);
* **in-area**: the shipped fit made on the evaluated area itself. That fit
  has seen the area's panoramas, so it is **never a result**: it is an upper
  bound of what the model family and the fit can do there, printed and
  recorded as ``IN-AREA (leaks)``.

A goal met in-area and missed transferred is missed because the two areas'
sensors differ (what a fit on one area learns of the other's is the
difference), not because the model or the fit cannot reach it; a goal missed
in-area too is a limit of the model or of the score the fit maximises.

Run::

    python -m evaluation.studies.transfer_gap ../shared/data/streetlearn/unionsquare5k \\
        ../shared/data/streetlearn/wallstreet5k --sources es:s1,es:s2,bsd:alexnet \\
        --json results/transfer_gap.json --markdown results/transfer_gap.md
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

from evaluation.arguments import CommandParser, existing_dir, output_file, positive_int, text
from evaluation.calibration.shipped import Calibration, shipped_calibrations
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from evaluation.routes.sources import resolve_sources
from evaluation.studies.calibrated_fusion import FUSED, SINGLES, checks, curve, evaluated, high
from maps.atomic import write_json, write_text
from maps.errors import DataError
from maps.streetlearn import StreetLearnArea

#: the goals of issue 17 this study reads off each run
ECE_GOAL, HIGH_GOAL = 0.03, 0.99
IN_AREA = "IN-AREA (leaks: the fit has seen this area; an upper bound, never a result)"


def in_area_fit(area: StreetLearnArea, fits: Sequence[Calibration]) -> Calibration:
    """The fit made on ``area``'s panoramas alone: a one-area fit that saw them (by the leakage rule's test,
    so a copy of the area under another name finds it too); never the pooled fit, which also saw another."""
    own = [c for c in fits if len(c.areas) == 1 and c.leaks_into(area)]
    if not own:
        raise DataError(f"{area.folder}: no shipped calibration was fitted on {area.name}'s panoramas alone "
                        f"(fits: {', '.join(c.name for c in fits)}); the in-area bound needs one")
    return own[0]


def run(dataset: str, source: str, fit: Calibration | None, n_routes: int | None) -> dict[str, Any]:
    """``evaluate --method bayes --turns binary`` of one source: with ``fit`` (the in-area bound), else the fit
    the leakage rule picks; its scores."""
    return evaluated(dataset, source, {} if fit is None else {"calibration_fit": fit}, n_routes)


def goals(r: dict[str, Any]) -> dict[str, Any]:
    """Whether one run meets the two calibration goals of issue 17."""
    high = r["at_0.99"]["accuracy"]
    return {"ece_at_most_0.03": r["ece"] <= ECE_GOAL, "right_at_p_0.99_at_least_99": high is None or high >= HIGH_GOAL}


def markdown(result: dict[str, Any]) -> str:
    """Per area: each source transferred → in-area, and the fused checks of both."""
    lines = [f"In-area: {IN_AREA}.", ""]
    for area, per in result["areas"].items():
        lines += [f"### {area}", "", ("| source | top-1 % L = 1 / 5 / 10 / 20 / 40, transferred → in-area | "
                                      "ECE | Brier | right at p ≥ 0.99 (count) |"), "| --- | --- | --- | --- | --- |"]
        for source, pair in per["runs"].items():
            t, o = pair["transferred"], pair["in_area"]
            lines.append(f"| {source} | {curve(t)} → {curve(o)} | {t['ece']:.3f} → {o['ece']:.3f} | "
                         f"{t['brier']:.4f} → {o['brier']:.4f} | {high(t)} → {high(o)} |")
        for when in ("transferred", "in_area"):
            c = per["checks"][when]
            below = {s: v["below_at_L"] for s, v in c["fused_vs_parts"].items() if not v["at_or_above_every_L"]}
            mes = c.get("mes_bsd_vs_published_2d_2_5d")
            lines.append(f"\n{when}: combinations below their better part at L = {below or 'none'}"
                         + ("" if mes is None else
                            f"; fused MES + BSD below the published 2D+2.5D curve at L = {mes['below_at_L'] or 'none'}"))
        lines.append("")
    return "\n".join(lines) + "\n"


@script("python -m evaluation.studies.transfer_gap")
def main(argv: Sequence[str] | None = None) -> int:
    p = CommandParser(prog="python -m evaluation.studies.transfer_gap", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("areas", nargs="+", type=existing_dir, help="StreetLearn area folders")
    p.add_argument("--sources", type=text, default=None, help="comma-separated sources (default: every single and "
                   "fused one of python -m evaluation.studies.calibrated_fusion)")
    p.add_argument("--routes", type=positive_int, default=None, help="first N routes only")
    p.add_argument("--json", type=output_file, required=True)
    p.add_argument("--markdown", type=output_file, default=None)
    args = p.parse_args(argv)
    sources = [s.strip() for s in args.sources.split(",")] if args.sources else [*SINGLES, *FUSED]
    with OutputPlan() as plan:
        plan.declare_args(args)
        fits = shipped_calibrations()
        areas = [StreetLearnArea(folder) for folder in args.areas]
        own = {a.name: in_area_fit(a, fits) for a in areas}  # every area and source checked before the first run
        for a in areas:
            for source in sources:
                resolve_sources(a, source)  # a malformed spec, or a source the area lacks: one line
        result: dict[str, Any] = {"how": "python -m evaluation.studies.transfer_gap", "method": "bayes",
                                  "turns": "binary (30°)", "in_area": IN_AREA, "areas": {}}
        for area in areas:
            per: dict[str, Any] = {"runs": {}}
            for source in sources:
                pair = {"transferred": run(area.folder, source, None, args.routes),
                        "in_area": run(area.folder, source, own[area.name], args.routes)}
                pair["goals"] = {k: goals(v) for k, v in pair.items()}
                per["runs"][source] = pair
                t, o = pair["transferred"], pair["in_area"]
                print(f"{area.name:14s} {source:36s} ECE {t['ece']:.3f} -> {o['ece']:.3f} in-area; right at "
                      f"p >= 0.99 {high(t)} -> {high(o)} in-area", flush=True)
            per["checks"] = {when: checks(area, {s: v[when] for s, v in per["runs"].items()}, args.routes)
                             for when in ("transferred", "in_area")}
            result["areas"][area.name] = per
        write_json(args.json, result)
        if args.markdown:
            write_text(args.markdown, markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
