"""Benchmark: the memory of one dense odometry filter and its active-set twin, stage by stage, in one process.

:mod:`evaluation.benchmarks.bench_scale` measures every motion on a map in
one process, row after row; this one measures only what issue 18's memory
goal is about: the map, then the exact odometry filter (``active_threshold=0``,
the benchmark's design: BSD at q = 0.8, hard binary turns, odometry within
30 m), its steps, and the default active-set filter beside it. The kernels
are loaded first on a small city (reading its likelihood by class, as the
large map does), and the process settles before every stage
(:func:`~evaluation.benchmarks.bench_scale.settle`), so each figure is the
memory the stage itself takes, above the map:

* ``build peak`` / ``resident``: the filter's construction, its peak RSS and
  what stays resident after it;
* ``steps peak``: 40 steps of 4 routes, then ``run_batch`` of them;
* the twin's ``build peak`` / ``resident``, built while the exact filter lives;
* ``process peak``: the largest of them plus the map: the process's RSS, libraries included.

Run from the repository root::

    python -m evaluation.benchmarks.bench_memory --out /tmp/bm                       # 10⁶ states, 3 runs, ~2 min
    python -m evaluation.benchmarks.bench_memory --tree /tmp/before --out /tmp/bm_before
    python -m evaluation.benchmarks.bench_memory --before /tmp/bm_before/bench_memory.json --out /tmp/bm

Each run is a fresh process; the table gives the median of ``--runs`` of them
(default 3) and their range, since the heap keeps freed pages in an order that
differs between identical runs. ``--tree`` runs another checkout's filters (the before of a comparison) with
this tree's benchmark design. Writes ``bench_memory.json`` and ``bench_memory.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.exits import script

REPO = Path(__file__).resolve().parents[2]
STAGES = ("map", "build peak", "resident", "steps peak", "twin build peak", "twin resident", "process peak")


def _bench_scale() -> Any:
    """This tree's :mod:`~evaluation.benchmarks.bench_scale` (its design and :func:`settle`), loaded from beside
    this file: with ``--tree`` the imports resolve to the other checkout, whose benchmark may differ or predate
    them, while the filters measured must be that checkout's."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("_bench_scale_of_this_tree", Path(__file__).with_name("bench_scale.py"))
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def measure(n_states: float, seed: int) -> dict[str, Any]:
    """The stages of one run (MiB; the map's and the process peak as RSS, every other above the map's)."""
    from maps.synthetic import CityParams, params_for_states, synthetic_city

    B = _bench_scale()
    settle = B.settle

    small = synthetic_city(seed=1, params=CityParams(blocks_x=4, blocks_y=3), spacing=B.DENSE_SPACING_M)
    warm_case = B.make_cases(small, "odometry", 10)
    # load every kernel the stages below call, so that none is counted there, and no other: the small map reads
    # its likelihood by class as the large one does (not spread out over its states), so its kernels take the
    # classes' index type the large map's do (uint8 for BSD; int64 kernels beside them were 16 MiB more, measured)
    with B.likelihood_by_class():
        for exact in (True, False):
            warm = B.make_filter(small, "odometry", B.ACCURACY, exact=exact)
            B.timed_steps(warm, warm_case), B.timed_batch(warm, warm_case)
            del warm
    libraries = (settle(), B.current_mib())[1]
    t = time.perf_counter()
    graph = synthetic_city(seed=seed, params=params_for_states(n_states, B.DENSE_SPACING_M),
                           spacing=B.DENSE_SPACING_M)
    build_s = time.perf_counter() - t
    case = B.make_cases(graph, "odometry", B.STEPS)
    settle()
    base = B.current_mib()
    out: dict[str, Any] = {"n_states": graph.n_states, "libraries_mib": libraries, "map": base,
                           "map_build_s": build_s}

    def stage(name: str, peak: bool) -> None:
        out[name] = (B.peak_mib() if peak else (settle(), B.current_mib())[1]) - base

    def built(exact: bool, prefix: str) -> Any:
        """A filter built from a settled process: its setup time, build peak and resident memory."""
        settle()
        B.reset_peak()
        t = time.perf_counter()
        filt = B.make_filter(graph, "odometry", B.ACCURACY, exact=exact)
        out[f"{prefix}setup_s"] = time.perf_counter() - t
        stage(f"{prefix.replace('_', ' ')}build peak", True)
        stage(f"{prefix.replace('_', ' ')}resident", False)
        return filt

    exact = built(True, "")
    B.reset_peak()
    B.timed_steps(exact, case), B.timed_batch(exact, case)
    stage("steps peak", True)
    twin = built(False, "twin_")
    out["twin_shares_tables"] = bool(getattr(twin.setup, "road_shared", False))
    # the process's peak over the stages (each stage's peak was reset at its start), the map and libraries in
    out["process peak"] = base + max(out["build peak"], out["steps peak"], out["twin build peak"])
    out["representation"] = getattr(exact.setup, "representation", "pairs")
    out["allocator"] = B.allocator_env()
    return out


def _run(n_states: float, seed: int, tree: Path | None) -> dict[str, Any]:
    """:func:`measure` in a fresh interpreter (its own peak RSS), with this tree's filters or ``tree``'s."""
    root = REPO if tree is None else tree
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(n_states), "--seed", str(seed)]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(root), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    proc = subprocess.run(cmd, cwd=root, env=env, stdout=subprocess.PIPE, text=True, check=False)
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"bench_memory worker exit code {proc.returncode}")
    return json.loads(lines[-1])


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Several runs as one: each stage and time its median over the runs, with the runs' range (``range``) and
    the runs themselves (``runs``). The heap keeps freed pages in an order that varies from run to run, so one
    stage's RSS varies by up to tens of MiB between identical runs (measured: build peaks of 271-291 MiB, three runs of one tree)."""
    keys = [*STAGES, "setup_s", "map_build_s", "libraries_mib"]
    out = dict(runs[0])
    for k in keys:
        out[k] = float(np.median([r[k] for r in runs]))
    out["range"] = {k: [min(r[k] for r in runs), max(r[k] for r in runs)] for k in keys}
    out["runs"] = runs
    return out


def _cell(result: dict[str, Any], key: str) -> str:
    """``median (min–max)`` of a summary of several runs, else the value."""
    lo_hi = result.get("range", {}).get(key)
    value = f"{result[key]:,.0f}"
    return value if lo_hi is None or len(result.get("runs", ())) < 2 else f"{value} ({lo_hi[0]:,.0f}–{lo_hi[1]:,.0f})"


def table(now: dict[str, Any], before: dict[str, Any] | None) -> str:
    """The stages as a markdown table (``before → now`` with a before; medians and ranges of several runs)."""
    def cell(k: str) -> str:
        v = _cell(now, k)
        return v if before is None else f"{_cell(before, k)} → {v}"

    head = "| " + " | ".join(f"{s} MiB" for s in STAGES) + " | setup s | twin shares the tables |"
    setup = f"{now['setup_s']:.2f}" if before is None else f"{before['setup_s']:.2f} → {now['setup_s']:.2f}"
    row = "| " + " | ".join(cell(s) for s in STAGES) + f" | {setup} | {now['twin_shares_tables']} |"
    runs = len(now.get("runs", ())) or 1
    heap = ", ".join(f"{k}={v}" for k, v in now.get("allocator", {}).items())
    title = (f"{now['n_states']:,} states (2 m); `map` is RSS after the build (libraries {now['libraries_mib']:,.0f} "
             "MiB) and `process peak` the largest RSS, the others above the map"
             + (f"; the median of {runs} runs, each in a fresh process (their range)" if runs > 1 else "")
             + (f"; the C heap set by {heap}" if heap else ""))
    return "\n".join([title, "", head, "|" + "---|" * (len(STAGES) + 2), row])


@script("python -m evaluation.benchmarks.bench_memory")
def main(argv: list[str] | None = None) -> int:
    from evaluation.arguments import (
        CommandParser,
        existing_dir,
        existing_file,
        float_in,
        output_dir,
        positive_float,
        positive_int,
        seed,
    )
    from evaluation.outputs import OutputPlan
    from maps.errors import DataError

    p = CommandParser(prog="python -m evaluation.benchmarks.bench_memory", description=__doc__.splitlines()[0])
    p.add_argument("--states", type=float_in(1000.0, None, what="at least 1000 states"), default=1e6,
                   help="states of the 2 m synthetic city (default 10⁶)")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--tree", type=existing_dir, default=None, help="another checkout whose filters to measure")
    p.add_argument("--before", type=existing_file, default=None, help="a bench_memory.json to print as the before")
    p.add_argument("--out", type=output_dir, default=None, help="folder for bench_memory.json and .md")
    p.add_argument("--runs", type=positive_int, default=3,
                   help="runs, each in a fresh process: the table gives their median and range (default 3)")
    p.add_argument("--worker", type=positive_float, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker is not None:
        print(json.dumps(measure(args.worker, args.seed)))
        return 0
    # not in the worker: with --tree its imports resolve to the other checkout, which may predate these helpers
    from evaluation.benchmarks import planned_results, write_results

    with OutputPlan() as plan:
        plan.declare_args(args)
        # declared before the work: neither may overwrite --before
        out = planned_results(plan, args.out, "bench_memory")
        before = None
        if args.before is not None:
            try:
                before = json.loads(Path(args.before).read_text())
            except (OSError, ValueError) as exc:
                raise DataError(f"--before {args.before}: expected a bench_memory.json ({exc})") from None
            if not isinstance(before, dict) or any(k not in before for k in (*STAGES, "setup_s")):
                raise DataError(f"--before {args.before}: expected a bench_memory.json (stages {', '.join(STAGES)})")
        tree = None if args.tree is None else Path(args.tree)
        if tree is not None and not (tree / "mapfilter").is_dir():
            raise DataError(f"--tree: {tree} is not a mapfilter checkout (no mapfilter/ folder)")
        now = summarise([_run(args.states, args.seed, tree) for _ in range(args.runs)])
        text = table(now, before)
        print(text)
        write_results(out, "bench_memory", now, text)
    return 0

if __name__ == "__main__":
    sys.exit(main())
