"""Calibrated fusion on the StreetLearn benchmark (issue 17): before and after the fits through the filter.

For each area and each source (the six ``bsd:<net>``, ``es:`` / ``mes:``,
the shipped combinations), ``mapfilter evaluate --method bayes --turns
binary`` (30°, no-U-turn, 500 published routes) runs twice, with the
calibration file *before* (the counted models alone: the landed fits) and
*after* (the fits through the filter); both pick, by the one leakage rule,
the fit of the other area. Reported per source: top-1 at L = 1 / 5 / 10 / 20
/ 40, the ECE of the estimate's posterior, the accuracy (and count) of the
estimates reported at p >= 0.99; and the checks of the issue:

* every combination at or above the better of its parts at every L, and its
  mean gain over the best part at L = 5 / 10;
* fused MES + BSD at or above the published 2D+2.5D curve
  (``reference/mes_dgcnn2to3_turns0.mat``) at every L >= 1;
* every single source at or above its published route search (with turns
  where published, else without) at every L >= 5.

Every figure comes from :func:`evaluation.routes.evaluate.evaluate_task`, as
``mapfilter evaluate ... --calibration-file FILE`` would print it.

Run::

    git show dd7d484:observation_models/calibrations/streetlearn.json > before.json
    python -m evaluation.studies.calibrated_fusion ../shared/data/streetlearn/unionsquare5k \\
        ../shared/data/streetlearn/wallstreet5k --before before.json \\
        --json results/calibrated_fusion.json --markdown results/calibrated_fusion.md --plot results/calibrated_fusion.png
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from typing import Any

import numpy as np

from evaluation.arguments import (
    CommandParser,
    existing_dir,
    existing_file,
    output_figure,
    output_file,
    positive_int,
    text,
)
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from evaluation.routes.evaluate import dataset_task, evaluate_task
from maps.atomic import write_json, write_text
from maps.streetlearn import StreetLearnArea

SINGLES = ("bsd:alexnet", "bsd:densenet161", "bsd:googlenet", "bsd:resnet18", "bsd:resnet50", "bsd:vgg", "es:s1",
           "es:s2", "mes:2d", "mes:2dsafapolar", "mes:dgcnn2to3")
#: each combination and its parts
FUSED = {"fused:es:s1+bsd:resnet18": ("es:s1", "bsd:resnet18"),
         "fused:es:s2+bsd:resnet18": ("es:s2", "bsd:resnet18"),
         "fused:mes:2d+bsd:resnet18": ("mes:2d", "bsd:resnet18"),
         "fused:mes:2dsafapolar+bsd:resnet18": ("mes:2dsafapolar", "bsd:resnet18"),
         "fused:mes:dgcnn2to3+bsd:resnet18": ("mes:dgcnn2to3", "bsd:resnet18"),
         "bsd:all": SINGLES[:6]}
LENGTHS = (1, 5, 10, 20, 40)
MES_REFERENCE = ("mes:dgcnn2to3", "none")  # the published 2D+2.5D curve (Zhou et al. 2023), without turns


def run_one(dataset: str, source: str, calibration: str, n_routes: int | None) -> dict[str, Any]:
    """One ``evaluate --method bayes --turns binary`` run with a calibration file; its scores (no per-step rows)."""
    return evaluated(dataset, source, {"calibration_file": calibration}, n_routes)


def evaluated(dataset: str, source: str, options: dict[str, Any], n_routes: int | None) -> dict[str, Any]:
    """One ``evaluate --method bayes --turns binary`` run with the task ``options`` (how its calibration is
    picked); its scores (no per-step rows)."""
    task, _ = dataset_task(dataset, source, "binary", n_routes, None, options)
    with contextlib.redirect_stdout(io.StringIO()):  # the calibration lines: recorded in the payload
        p = evaluate_task(task, "bayes", StreetLearnArea(dataset).name, source).payload
    cal = p["posterior_calibration"]
    return {"top1": p["top1"], "ece": cal["ece"], "brier": cal["brier"], "at_0.99": cal["at_0.99"],
            "at_0.9": cal["at_0.9"], "bins": cal["bins"], "calibration": p["calibration"],
            "fitted_through_filter": p.get("fitted_through_filter"), "joint_exponents": p.get("joint_exponents"),
            "turn_eps": p.get("turn_eps"), "seconds": p["seconds"]}


def _published(ref: Any, n_routes: int | None) -> np.ndarray:
    """The published top-1 (last-5 criterion) per L over the first ``n_routes`` routes."""
    return np.asarray(ref.top1_hits[: (n_routes or ref.top1_hits.shape[0])].mean(axis=0))


def checks(area: StreetLearnArea, runs: dict[str, dict[str, Any]], n_routes: int | None) -> dict[str, Any]:
    """The issue's checks on one area's runs (one calibration)."""
    out: dict[str, Any] = {"fused_vs_parts": {}, "singles_vs_published": {}}
    for spec, parts in FUSED.items():
        if spec not in runs or not all(p in runs for p in parts):
            continue
        fused = np.array(runs[spec]["top1"])
        best = np.max([runs[p]["top1"] for p in parts], axis=0)
        worse = np.flatnonzero(fused < best - 1e-9) + 1
        gain = 100 * float(np.mean([fused[4] - best[4], fused[9] - best[9]]))
        out["fused_vs_parts"][spec] = {"at_or_above_every_L": not worse.size, "below_at_L": worse.tolist(),
                                       "largest_shortfall_points": round(100 * float(np.max(best - fused)), 2),
                                       "mean_gain_points_L5_L10": round(gain, 2)}
    ref = area.reference_for(*MES_REFERENCE)
    spec = "fused:mes:dgcnn2to3+bsd:resnet18"
    if ref is not None and spec in runs:
        published = _published(ref, n_routes)
        ours = np.array(runs[spec]["top1"])
        worse = np.flatnonzero(ours < published - 1e-9) + 1
        out["mes_bsd_vs_published_2d_2_5d"] = {"at_or_above_every_L": not worse.size, "below_at_L": worse.tolist(),
                                               "published_top1": [round(float(v), 4) for v in published]}
    for source in SINGLES:
        if source not in runs:
            continue
        ref = area.reference_for(source, "binary") or area.reference_for(source, "none")
        if ref is None:
            continue
        published = _published(ref, n_routes)
        ours = np.array(runs[source]["top1"])
        worse = np.flatnonzero(ours[4:] < published[4:] - 1e-9) + 5
        out["singles_vs_published"][source] = {"turns": "binary" if area.reference_for(source, "binary") else "none",
                                               "at_or_above_every_L_from_5": not worse.size,
                                               "below_at_L": worse.tolist()}
    return out


def curve(r: dict[str, Any] | None) -> str:
    """A run's top-1 (%) at :data:`LENGTHS`, "—" for none."""
    return "—" if r is None else " / ".join(f"{100 * r['top1'][n - 1]:.1f}" for n in LENGTHS)


def high(r: dict[str, Any] | None) -> str:
    """A run's accuracy (count) among the estimates reported at p ≥ 0.99, "—" for none."""
    if r is None or r["at_0.99"]["accuracy"] is None:
        return "—"
    return f"{100 * r['at_0.99']['accuracy']:.2f} % ({r['at_0.99']['count']})"


def markdown(result: dict[str, Any]) -> str:
    """The before / after tables and the checks, as markdown."""
    lines = []
    for area, per in result["areas"].items():
        lines += [f"### {area}", "",
                  "| source | top-1 % L = 1 / 5 / 10 / 20 / 40 (before → after) | ECE before → after | "
                  "right at p ≥ 0.99 before → after (count) |", "| --- | --- | --- | --- |"]
        for source in per["after"]:
            b, a = per["before"].get(source), per["after"][source]
            ece_b = "—" if b is None else f"{b['ece']:.3f}"
            lines.append(f"| {source} | {curve(b)} → **{curve(a)}** | {ece_b} → **{a['ece']:.3f}** | "
                         f"{high(b)} → **{high(a)}** |")
        lines += ["", "| combination | at or above the better part at every L (after) | below at L | "
                      "mean gain at L = 5 / 10 (points) |", "| --- | --- | --- | --- |"]
        for spec, c in per["checks_after"]["fused_vs_parts"].items():
            lines.append(f"| {spec} | {'yes' if c['at_or_above_every_L'] else 'no'} | "
                         f"{c['below_at_L'] or '—'} | {c['mean_gain_points_L5_L10']:+.2f} |")
        mes = per["checks_after"].get("mes_bsd_vs_published_2d_2_5d")
        if mes:
            lines.append(f"\nfused MES + BSD + binary turns at or above the published 2D+2.5D curve at every L >= 1: "
                         f"{'yes' if mes['at_or_above_every_L'] else 'no, below at L = ' + str(mes['below_at_L'])}")
        sing = per["checks_after"]["singles_vs_published"]
        bad = {s: c["below_at_L"] for s, c in sing.items() if not c["at_or_above_every_L_from_5"]}
        lines.append(f"single sources at or above their published route search at every L >= 5: "
                     f"{'yes (' + ', '.join(sing) + ')' if not bad else 'no: ' + str(bad)}\n")
    return "\n".join(lines) + "\n"


def plot(result: dict[str, Any], target: str) -> None:
    """Top-1 against L, per area: each combination and its best part, after (solid) and before (dotted)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from maps.atomic import save_figure

    areas = list(result["areas"])
    fig, axes = plt.subplots(1, len(areas), figsize=(6.2 * len(areas), 4.4), squeeze=False)
    show = ("es:s1", "bsd:resnet18", "fused:es:s1+bsd:resnet18", "mes:dgcnn2to3", "fused:mes:dgcnn2to3+bsd:resnet18")
    for ax, area in zip(axes[0], areas):
        per = result["areas"][area]
        for k, source in enumerate(show):
            if source not in per["after"]:
                continue
            color = f"C{k}"
            lengths = np.arange(1, len(per["after"][source]["top1"]) + 1)
            ax.plot(lengths, 100 * np.array(per["after"][source]["top1"]), color=color, label=f"{source} (after)")
            if source in per["before"]:
                ax.plot(lengths, 100 * np.array(per["before"][source]["top1"]), color=color, linestyle=":",
                        label=f"{source} (before)")
        mes = per["checks_after"].get("mes_bsd_vs_published_2d_2_5d")
        if mes:
            ax.plot(np.arange(1, len(mes["published_top1"]) + 1), 100 * np.array(mes["published_top1"]), color="k",
                    linestyle="--", label="published 2D+2.5D (no turns)")
        ax.set_title(f"{area}: bayes, binary turns, fits from the other area", fontsize=9)
        ax.set_xlabel("route length L")
        ax.set_ylabel("top-1 current location (%)")
        ax.set_ylim(0, 100)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    save_figure(fig, target, dpi=120)
    plt.close(fig)


@script("python -m evaluation.studies.calibrated_fusion")
def main(argv: Sequence[str] | None = None) -> int:
    p = CommandParser(description=__doc__.split("\n")[0])
    p.add_argument("areas", nargs="+", type=existing_dir, help="StreetLearn area folders")
    p.add_argument("--before", type=existing_file, required=True, help="calibration file before (the landed fits)")
    p.add_argument("--after", type=existing_file, default=None,
                   help="calibration file after (default: the shipped one)")
    p.add_argument("--routes", type=positive_int, default=None, help="first N routes only")
    p.add_argument("--sources", type=text, default=None, help="comma-separated sources (default: all of the study)")
    p.add_argument("--json", type=output_file, required=True)
    p.add_argument("--markdown", type=output_file, default=None)
    p.add_argument("--plot", type=output_figure, default=None)
    args = p.parse_args(argv)
    from evaluation.calibration.command import SHIPPED_PATH

    after = args.after or str(SHIPPED_PATH)
    sources = [s.strip() for s in args.sources.split(",")] if args.sources else [*SINGLES, *FUSED]
    with OutputPlan() as plan:
        plan.declare_args(args)
        result: dict[str, Any] = {"how": "python -m evaluation.studies.calibrated_fusion", "method": "bayes",
                                  "turns": "binary (30°)", "before": args.before, "after": after, "areas": {}}
        for folder in args.areas:
            area = StreetLearnArea(folder)
            per: dict[str, Any] = {"before": {}, "after": {}}
            for source in sources:
                for when, calib in (("before", args.before), ("after", after)):
                    per[when][source] = run_one(folder, source, calib, args.routes)
                a = per["after"][source]
                print(f"{area.name:14s} {source:36s} " + " ".join(f"{100 * a['top1'][n - 1]:5.1f}" for n in LENGTHS)
                      + f"  ECE {per['before'][source]['ece']:.3f} -> {a['ece']:.3f}", flush=True)
            per["checks_before"] = checks(area, per["before"], args.routes)
            per["checks_after"] = checks(area, per["after"], args.routes)
            result["areas"][area.name] = per
        write_json(args.json, result)
        if args.markdown:
            write_text(args.markdown, markdown(result))
        if args.plot:
            plot(result, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
