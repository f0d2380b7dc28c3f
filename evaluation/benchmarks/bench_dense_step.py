"""Benchmark: the dense odometry step's kernel of another checkout against this tree's, on the same beliefs, in one process.

:mod:`evaluation.benchmarks.bench_scale` ``--tree`` times each tree in a
process of its own, one after the other; on a shared machine the same code
then varies by up to 2× between the runs, more than most changes to the step
make. This benchmark times only the along-road step
(:func:`~mapfilter._road_kernel.predict_dense` and its threaded build) of both
trees in turn, on the same inputs at every step of the same routes: the exact
odometry filter of :mod:`~evaluation.benchmarks.bench_scale` (BSD at q = 0.8,
hard binary turns, odometry within 30 m, ``active_threshold=0``) on its 2 m
synthetic city. At each step both kernels move the filter's belief ``--reps``
times, alternately, and each keeps its best time; both moved beliefs and their
sums are compared (``identical``, else the L1 between them).

Each tree's whole ``mapfilter`` package is loaded under a name of its own
(:func:`trees_as_packages`), and each builds its own along-road tables on the
same map, so two trees whose tables differ compare as well. Steps are grouped
by the share of states above the prune floor (sources that move mass): a
converged belief holds few. Run from the repository root::

    git archive <commit> | tar -x -C /tmp/before
    python -m evaluation.benchmarks.bench_dense_step --tree /tmp/before --out /tmp/bds   # 10⁶ states, ~4 min

Writes ``bench_dense_step.json``, ``.md`` and ``.png`` (each step's time against its share of live states).
"""

from __future__ import annotations

import importlib
import itertools
import re
import shutil
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.exits import script

REPO = Path(__file__).resolve().parents[2]
#: groups of steps by the share of states above the prune floor
LIVE_BINS = (0.0, 0.2, 0.5, 0.9, 1.01)


#: what the package copies import instead of ``mapfilter``
_IMPORT = re.compile(r"\bfrom mapfilter(?=[. ])")


@contextmanager
def trees_as_packages(trees: dict[str, Path]) -> Iterator[dict[str, Any]]:
    """Each ``trees[name]``'s ``mapfilter`` package imported as the package ``name``, from a copy (in a temporary
    folder, removed afterwards with the packages) whose imports of ``mapfilter`` name ``name``.

    Both trees are loaded so, this one too: the same kind of module on both
    sides (a kernel loaded from its file ran 3-6 % slower at 10⁶ states than
    the same file imported as a package module, measured). Their kernels
    compile without a cache while the packages load: numba keeps a file's
    kernels in one cache, and the copies go when the benchmark ends."""
    import numba

    cached = numba.njit

    def uncached(*args: Any, **flags: Any) -> Any:
        flags["cache"] = False
        return cached(*args, **flags)

    folder = Path(tempfile.mkdtemp(prefix="bench_dense_step_"))
    sys.path.insert(0, str(folder))
    try:
        for name, tree in trees.items():
            copy = folder / name
            shutil.copytree(tree / "mapfilter", copy, ignore=shutil.ignore_patterns("__pycache__", "*.nb[ic]"))
            for f in copy.rglob("*.py"):
                f.write_text(_IMPORT.sub(f"from {name}", f.read_text()))
        numba.njit = uncached
        try:
            packages = {name: importlib.import_module(name) for name in trees}
            for pkg in packages.values():
                for module in ("_road_kernel", "_histogram_kernel", "histogram", "odometry"):
                    importlib.import_module(f"{pkg.__name__}.{module}")
        finally:
            numba.njit = cached
        yield packages
    finally:
        sys.path.remove(str(folder))
        for name in list(sys.modules):
            if name.split(".")[0] in trees:
                del sys.modules[name]
        shutil.rmtree(folder, ignore_errors=True)


def measure(trees: dict[str, Any], n_states: float, n_routes: int, n_steps: int, reps: int, progress: bool
            ) -> tuple[int, list[dict[str, Any]]]:
    """(the map's states, one record per step from the third on: the share of live states, both trees' best ms
    (serial and threaded), whether their results are identical and the L1 between the moved beliefs).

    ``trees``: the ``before`` and ``after`` packages (:func:`trees_as_packages`); each steps the beliefs of this
    tree's filter with its own filter's tables and kernels."""
    from evaluation.benchmarks import bench_scale as B
    from evaluation.benchmarks import best_of_alternately, steps_from_the_third
    from mapfilter import _histogram_kernel as HK
    from maps.errors import DataError
    from observation_models import BSDModel

    graph = B.build_map({"kind": "synthetic", "states": n_states, "spacing": B.DENSE_SPACING_M, "seed": 0})
    filt = B.make_filter(graph, "odometry", B.ACCURACY, exact=True)
    case = B.make_cases(graph, "odometry", n_steps)
    sides = []
    for name in ("before", "after"):
        pkg = trees[name]
        own = pkg.HistogramFilter(graph, BSDModel(B.ACCURACY), B._transitions("odometry"),
                                  pkg.OdometryMotion(max_distance_m=B.ODOMETRY_REACH_M), active_threshold=0.0)
        if own.setup.road is None:
            raise DataError(f"--tree: the {name} tree does not step this motion along the roads")
        sides.append((pkg._road_kernel, own.setup.road_tables, own._scale))
    records = []
    for r, m, between in steps_from_the_third(filt, case, n_routes, progress):
        ev, cond, _ = filt._step_tables(between)
        lik = filt._step_likelihood(case["obs"][r, m], False)
        b = filt._b
        floor = filt.setup.prune * b.max()
        cond_limit = HK._last_nonzero(cond)
        rec: dict[str, Any] = {"route": r, "step": m, "live": float((b > floor).mean())}
        for kernel in ("predict_dense", "predict_dense_threaded"):
            name = "threaded" if kernel.endswith("threaded") else "serial"
            # each tree's output and scratch made before the clock starts, the scratch as large as its own
            # filter's (each kernel writes every entry of both)
            outs = [np.zeros_like(b) for _ in sides]
            calls = [partial(getattr(k, kernel), t, b, 1.0, floor, True, ev, cond, cond_limit, np.zeros_like(scale),
                             out, True, False, lik[0], lik[5], lik[6], lik[1], 0.0, 0.0)
                     for (k, t, scale), out in zip(sides, outs, strict=True)]
            if not records:  # the kernels compile (no cache: trees_as_packages) before the clock starts
                for call in calls:
                    call()
            best, sums = best_of_alternately(calls, reps)
            before, after = outs
            rec[f"{name}_before_ms"], rec[f"{name}_after_ms"] = best[0] * 1e3, best[1] * 1e3
            rec[f"{name}_identical"] = bool(np.array_equal(before, after) and sums[0] == sums[1])
            rec[f"{name}_l1"] = float(np.abs(before - after).sum())
        records.append(rec)
    return graph.n_states, records


def summary(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per group of steps (by live share, then all): medians of each tree's ms and of the after / before ratio."""
    rows = []
    live = np.array([r["live"] for r in records])
    groups = [(f"{lo:.0%}–{min(hi, 1.0):.0%}", (live >= lo) & (live < hi)) for lo, hi in itertools.pairwise(LIVE_BINS)]
    for label, sel in [*groups, ("all steps", np.ones(live.size, dtype=bool))]:
        if not sel.any():
            continue
        row: dict[str, Any] = {"live": label, "steps": int(sel.sum())}
        for name in ("serial", "threaded"):
            before = np.array([r[f"{name}_before_ms"] for r in records])[sel]
            after = np.array([r[f"{name}_after_ms"] for r in records])[sel]
            row[name] = {"before_ms": float(np.median(before)), "after_ms": float(np.median(after)),
                         "ratio": float(np.median(after / before))}
        rows.append(row)
    return rows


def table(rows: list[dict[str, Any]], records: list[dict[str, Any]], n_states: int) -> str:
    same = all(r["serial_identical"] and r["threaded_identical"] for r in records)
    worst = max(max(r["serial_l1"], r["threaded_l1"]) for r in records)
    caption = (f"The along-road step at {n_states:,} states, the other tree → this one, the same beliefs in one process "
               f"(ms, median over the steps of each group of each step's best run; ratio: the median of after / before); "
               f"results {'identical at every step' if same else f'differ: L1 up to {worst:.1e}'}")
    lines = [caption, "", "| states above the floor | steps | serial | ratio | threaded | ratio |", "|---|---|---|---|---|---|"]
    for row in rows:
        s, t = row["serial"], row["threaded"]
        lines.append(f"| {row['live']} | {row['steps']} | {s['before_ms']:.2f} → {s['after_ms']:.2f} | "
                     f"{s['ratio']:.3f} | {t['before_ms']:.2f} → {t['after_ms']:.2f} | {t['ratio']:.3f} |")
    return "\n".join(lines)


def plot(records: list[dict[str, Any]], target: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from maps.atomic import save_figure

    live = [r["live"] for r in records]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, name in zip(axes, ("serial", "threaded")):
        ax.scatter(live, [r[f"{name}_before_ms"] for r in records], s=10, label="other tree")
        ax.scatter(live, [r[f"{name}_after_ms"] for r in records], s=10, label="this tree")
        ax.set(title=f"{name} step", xlabel="share of states above the prune floor", ylabel="ms (best of the reps)")
        ax.legend()
    fig.tight_layout()
    save_figure(fig, target)
    plt.close(fig)


@script("python -m evaluation.benchmarks.bench_dense_step")
def main(argv: list[str] | None = None) -> int:
    from evaluation.arguments import CommandParser
    from evaluation.benchmarks import add_tree_comparison, planned_results, write_results
    from evaluation.outputs import OutputPlan
    from maps.errors import DataError

    p = CommandParser(prog="python -m evaluation.benchmarks.bench_dense_step", description=__doc__.splitlines()[0])
    add_tree_comparison(p, "bench_dense_step", "states of the 2 m synthetic city (default 10⁶)")
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        out = planned_results(plan, args.out, "bench_dense_step", "png")
        tree = Path(args.tree)
        if not (tree / "mapfilter" / "_road_kernel.py").is_file():
            raise DataError(f"--tree: {tree} has no mapfilter/_road_kernel.py (expected a mapfilter checkout)")
        with trees_as_packages({"mapfilter_before": tree, "mapfilter_after": REPO}) as loaded:
            n_states, records = measure({"before": loaded["mapfilter_before"], "after": loaded["mapfilter_after"]},
                                        args.states, args.routes, args.steps, args.reps, not args.quiet)
        rows = summary(records)
        text = table(rows, records, n_states)
        print(text)
        if out is not None:
            plot(records, out / "bench_dense_step.png")
        write_results(out, "bench_dense_step", {"tree": str(tree), "states": n_states, "summary": rows,
                                                "steps": records}, text, "png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
