"""Benchmarks: scripts that time the kernels and commands side by side in one run and print the ratios."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

#: what a benchmark writes beside its printed table: its numbers and the table
RESULT_SUFFIXES = ("json", "md")


def planned_results(plan: Any, out: Any, stem: str, *extra: str) -> Path | None:
    """The ``--out`` folder as a Path (None without one), its ``stem.json``, ``stem.md`` and ``stem.<extra>``
    declared to the command's :class:`~evaluation.outputs.OutputPlan` before anything is written."""
    if out is None:
        return None
    folder = Path(out)
    for suffix in (*RESULT_SUFFIXES, *extra):
        plan.file(folder / f"{stem}.{suffix}", "--out")
    return folder


def write_results(folder: Path | None, stem: str, payload: dict[str, Any], text: str, *extra: str) -> None:
    """``stem.json`` (``payload``) and ``stem.md`` (``text``) written atomically under ``folder`` (nothing without
    one), and one line to stderr naming them and the ``extra`` files the caller wrote."""
    from maps.atomic import atomic_open, write_json

    if folder is None:
        return
    write_json(folder / f"{stem}.json", payload)
    with atomic_open(folder / f"{stem}.md") as fh:
        fh.write(text + "\n")
    also = "".join(f", .{s}" for s in RESULT_SUFFIXES[1:] + extra)
    print(f"wrote {folder / f'{stem}.json'}{also}", file=sys.stderr)


def add_sampled_steps(parser: Any, *, states_help: str, routes: int, reps: int, reps_help: str) -> None:
    """The options of a benchmark that times kernels at the steps of ``bench_scale``'s routes on one synthetic city:
    ``--states`` (10⁶ by default), ``--routes`` (at most the routes ``bench_scale`` simulates), ``--steps`` (40)
    and ``--reps`` (runs per step, the best kept)."""
    from evaluation.arguments import float_in, int_in, positive_int
    from evaluation.benchmarks.bench_scale import ROUTES

    parser.add_argument("--states", type=float_in(1000.0, None, what="at least 1000 states"), default=1e6,
                        help=states_help)
    parser.add_argument("--routes", type=int_in(1, ROUTES, what=f"1 to {ROUTES} routes (bench_scale's)"),
                        default=routes, help=f"the first routes of bench_scale's {ROUTES}")
    parser.add_argument("--steps", type=int_in(3, None, what="at least 3 steps"), default=40)
    parser.add_argument("--reps", type=positive_int, default=reps, help=reps_help)


def steps_from_the_third(filt: Any, case: dict[str, Any], n_routes: int, progress: bool = False
                         ) -> Iterator[tuple[int, int, Any]]:
    """(route, step, what was measured before the step) at every step of the first ``n_routes`` routes of a
    ``bench_scale`` case from the third on (the first two compile the kernels), with ``filt`` holding the belief
    before that step; ``filt`` is reset at each route and stepped after each yield (tqdm by route with
    ``progress``)."""
    from tqdm import tqdm

    from evaluation.benchmarks import bench_scale as B

    for r in tqdm(range(n_routes), desc="routes", unit="route", disable=not progress):
        filt.reset()
        for m in range(case["obs"].shape[1]):
            between = None if m == 0 else B._between(case, r, m)
            if m >= 2:
                yield r, m, between
            filt.step(case["obs"][r, m], between)


def add_tree_comparison(parser: Any, stem: str, states_help: str) -> None:
    """The options of a benchmark that times another checkout's kernel against this tree's on the same beliefs:
    ``--tree`` (required), the sampled steps (:func:`add_sampled_steps`: 4 routes, 5 runs per step), ``--out``
    (for ``stem.json``, ``.md`` and ``.png``) and ``--quiet``."""
    from evaluation.arguments import existing_dir, output_dir

    parser.add_argument("--tree", type=existing_dir, required=True, help="the other checkout (the before)")
    add_sampled_steps(parser, states_help=states_help, routes=4, reps=5,
                      reps_help="runs of each kernel per step, alternately (best kept)")
    parser.add_argument("--out", type=output_dir, default=None, help=f"folder for {stem}.json, .md and .png")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def best_of_alternately(calls: list[Any], reps: int) -> tuple[list[float], list[Any]]:
    """Each zero-argument call of ``calls`` run ``reps`` times, in order and then in reverse order in turn (so no
    call always runs first on a warm cache); (each one's best seconds, each one's last result)."""
    import time

    best, results = [float("inf")] * len(calls), [None] * len(calls)
    for rep in range(reps):
        for k in (range(len(calls)) if rep % 2 == 0 else reversed(range(len(calls)))):
            t0 = time.perf_counter()
            results[k] = calls[k]()
            best[k] = min(best[k], time.perf_counter() - t0)
    return best, results
