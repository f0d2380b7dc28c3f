"""Benchmark: the sparse step's pull of another checkout against this tree's, on the same beliefs, in one process.

The exact histogram step of a large map without a conditional motion model
(uniform or no-U-turn motion) is one pull over the predecessor lists
(:data:`~mapfilter._histogram_kernel.pull_threaded`, every thread, as
``HistogramFilter.step`` runs it on a large map). This benchmark times that
pull of both trees in turn on the same inputs, at every step from the third on
of :mod:`~evaluation.benchmarks.bench_scale`'s routes on its 10 m synthetic
city (BSD at q = 0.8, hard binary turns, ``active_threshold=0``), with
``--reps`` runs of each, alternately, each keeping its best; their outputs and
sums are compared (``identical``, else the L1). Each tree builds its own
filter on the same map (:func:`~evaluation.benchmarks.bench_dense_step.trees_as_packages`
loads each tree's ``mapfilter`` as a package of its own), and the table puts
this tree's time beside :func:`~evaluation.benchmarks.bench_scale.stream_seconds`
of the arrays the step reads, measured in the same run (the bound
``bench_scale`` divides by). Run from the repository root::

    git archive <commit> | tar -x -C /tmp/before
    python -m evaluation.benchmarks.bench_pull_step --tree /tmp/before --out /tmp/bps   # 10⁶ states, ~3 min

Writes ``bench_pull_step.json``, ``.md`` and ``.png`` (each step's time, both trees, per motion).
"""

from __future__ import annotations

import importlib
import sys
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.exits import script

#: the motions whose exact step is the pull alone (no conditional model)
MOTIONS = ("uniform", "no-uturn")


def _pull_inputs(own: Any, ev: np.ndarray, has_ev: bool) -> tuple[Any, ...]:
    """The predecessor lists and pull weights of a tree's own filter, as its ``step`` hands them to the pull."""
    s = own.setup
    w_pull, pull_has_ev = own._pull_weights(ev) if has_ev else (s.w_pull, False)
    return s.pred_indptr, s.pred_src, w_pull, s.trans.pull["evidence"], ev, pull_has_ev


def measure(trees: dict[str, Any], n_states: float, motions: tuple[str, ...], n_routes: int, n_steps: int,
            reps: int, progress: bool) -> dict[str, Any]:
    """Per motion: the map's states, this tree's bound (ms) and one record per step (both trees' best ms, whether
    their results are identical, the L1 between them)."""
    from evaluation.benchmarks import bench_scale as B
    from evaluation.benchmarks import best_of_alternately, steps_from_the_third
    from observation_models import BSDModel

    graph = B.build_map({"kind": "synthetic", "states": n_states, "spacing": 10.0, "seed": 0})
    out: dict[str, Any] = {}
    for motion in motions:
        filt = B.make_filter(graph, motion, B.ACCURACY, exact=True)
        case = B.make_cases(graph, motion, n_steps)
        sides = []
        for name in ("before", "after"):
            pkg = trees[name]
            own = pkg.HistogramFilter(graph, BSDModel(B.ACCURACY), B._transitions(motion),
                                      importlib.import_module(f"{pkg.__name__}.motion").motion_by_name(motion),
                                      active_threshold=0.0)
            sides.append((pkg._histogram_kernel.pull_threaded, own))
        records = []
        for r, m, between in steps_from_the_third(filt, case, n_routes, progress):
            ev, _, _ = filt._step_tables(between)
            lik = filt._step_likelihood(case["obs"][r, m], False)
            has_ev = bool(filt.setup.trans.groups["evidence"]) and between is not None
            src = filt._b
            outs = [np.zeros_like(src) for _ in sides]
            calls = [partial(fn, *_pull_inputs(own, ev, has_ev), src, lik[0], lik[5], lik[6], lik[1], 0.0, 1.0, nb, 0.0)
                     for (fn, own), nb in zip(sides, outs, strict=True)]
            if not records:  # the kernels compile (no cache: trees_as_packages) before the clock starts
                for call in calls:
                    call()
            best, sums = best_of_alternately(calls, reps)
            before, after = outs
            records.append({"route": r, "step": m, "before_ms": best[0] * 1e3, "after_ms": best[1] * 1e3,
                            "identical": bool(np.array_equal(before, after) and sums[0] == sums[1]),
                            "l1": float(np.abs(before - after).sum())})
        out[motion] = {"states": int(filt.setup.chain.n_states), "records": records,
                       "bound_ms": B.stream_seconds(B.streamed_arrays(filt, graph))[0] * 1e3}
    return out


def summary(measured: dict[str, Any]) -> list[dict[str, Any]]:
    """Per motion: the medians of both trees' ms and of the after / before ratio, and this tree's × the bound."""
    rows = []
    for motion, m in measured.items():
        before = np.array([r["before_ms"] for r in m["records"]])
        after = np.array([r["after_ms"] for r in m["records"]])
        rows.append({"motion": motion, "states": m["states"], "steps": len(m["records"]),
                     "before_ms": float(np.median(before)), "after_ms": float(np.median(after)),
                     "ratio": float(np.median(after / before)), "bound_ms": m["bound_ms"],
                     "after_over_bound": float(np.median(after)) / m["bound_ms"],
                     "identical": all(r["identical"] for r in m["records"]),
                     "l1_max": max(r["l1"] for r in m["records"])})
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    caption = ("The exact sparse step's pull (threaded), the other tree → this one, the same beliefs in one process "
               "(ms, median over the steps of each step's best run; ratio: the median of after / before; bound: "
               "bench_scale's, measured in this run):")
    lines = [caption, "",
             "| motion | states | steps | ms | ratio | bound ms | this tree × bound | results |",
             "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        same = "identical" if row["identical"] else f"L1 up to {row['l1_max']:.1e}"
        lines.append(f"| {row['motion']} | {row['states']:,} | {row['steps']} | {row['before_ms']:.2f} → "
                     f"{row['after_ms']:.2f} | {row['ratio']:.3f} | {row['bound_ms']:.2f} | "
                     f"{row['after_over_bound']:.2f} | {same} |")
    return "\n".join(lines)


def plot(measured: dict[str, Any], target: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from maps.atomic import save_figure

    fig, axes = plt.subplots(1, len(measured), figsize=(5 * len(measured), 4), squeeze=False)
    for ax, (motion, m) in zip(axes[0], measured.items()):
        x = np.arange(len(m["records"]))
        ax.plot(x, [r["before_ms"] for r in m["records"]], ".", label="other tree")
        ax.plot(x, [r["after_ms"] for r in m["records"]], ".", label="this tree")
        ax.axhline(m["bound_ms"], color="grey", ls=":", label="bound")
        ax.set(title=f"{motion} pull", xlabel="step (routes one after the other)", ylabel="ms (best of the reps)")
        ax.legend()
    fig.tight_layout()
    save_figure(fig, target)
    plt.close(fig)


@script("python -m evaluation.benchmarks.bench_pull_step")
def main(argv: list[str] | None = None) -> int:
    from evaluation.arguments import CommandParser
    from evaluation.benchmarks import add_tree_comparison, planned_results, write_results
    from evaluation.benchmarks.bench_dense_step import REPO, trees_as_packages
    from evaluation.outputs import OutputPlan
    from maps.errors import DataError

    p = CommandParser(prog="python -m evaluation.benchmarks.bench_pull_step", description=__doc__.splitlines()[0])
    add_tree_comparison(p, "bench_pull_step", "states of the 10 m synthetic city (default 10⁶)")
    p.add_argument("--motions", nargs="+", choices=MOTIONS, default=list(MOTIONS), help="motions to time")
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        out = planned_results(plan, args.out, "bench_pull_step", "png")
        tree = Path(args.tree)
        if not (tree / "mapfilter" / "_histogram_kernel.py").is_file():
            raise DataError(f"--tree: {tree} has no mapfilter/_histogram_kernel.py (expected a mapfilter checkout)")
        with trees_as_packages({"mapfilter_before": tree, "mapfilter_after": REPO}) as loaded:
            measured = measure({"before": loaded["mapfilter_before"], "after": loaded["mapfilter_after"]},
                               args.states, tuple(dict.fromkeys(args.motions)), args.routes, args.steps, args.reps,
                               not args.quiet)
        rows = summary(measured)
        text = table(rows)
        print(text)
        if out is not None:
            plot(measured, out / "bench_pull_step.png")
        write_results(out, "bench_pull_step", {"tree": str(tree), "summary": rows, "motions": measured}, text, "png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
