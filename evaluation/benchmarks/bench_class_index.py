"""Benchmark: the dense steps with each state's likelihood class held as int64 against uint8, in one process.

A model held by classes of states (a 16-pattern BSD model) gives the filters
one class per state, ``lik_at``, which every dense step reads beside the
belief. :func:`mapfilter._setup.check_class_table` holds the classes in the
narrowest index type. This benchmark steps the exact filters of
:mod:`~evaluation.benchmarks.bench_scale` (BSD at q = 0.8, hard binary turns,
``active_threshold=0``; 10⁶ states by default) and, at every step, runs the
threaded kernel of a dense step twice on the same belief, once with the
classes as int64 and once as uint8, alternately, keeping each one's best of
``--reps``: the along-road odometry step on the 2 m city
(:data:`~mapfilter._road_kernel.predict_dense_threaded`) and the no-U-turn
pull on the 10 m city (:data:`~mapfilter._histogram_kernel.pull_threaded`).
Both results are compared (they must be identical). The filters read the
likelihood by class at any size (a small map's would otherwise be spread out
over its states). Run from the repository
root::

    python -m evaluation.benchmarks.bench_class_index --out /tmp/bci   # ~2 min

Writes ``bench_class_index.json`` and ``.md`` under ``--out``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from evaluation.exits import script

#: the two rows: (motion of bench_scale, metres between locations)
CASES = (("odometry", 2.0), ("no-uturn", 10.0))


def _kernel_of(filt: Any, kind: str, between: Any, lik: tuple) -> Any:
    """The step's threaded kernel with its inputs bound but for the classes and the output: ``fn(at, out)``."""
    from mapfilter import _histogram_kernel as HK
    from mapfilter import _road_kernel as RK

    s, b = filt.setup, filt._b
    ev, cond, _ = filt._step_tables(between)
    if kind == "odometry":
        floor, cond_limit, scratch = s.prune * b.max(), HK._last_nonzero(cond), np.zeros(len(b))
        return lambda at, out: RK.predict_dense_threaded(s.road_tables, b, 1.0, floor, True, ev, cond, cond_limit,
                                                         scratch, out, True, False, lik[0], at, lik[6], lik[1],
                                                         0.0, 0.0)
    w_pull, has_ev = filt._pull_weights(ev)
    return lambda at, out: HK.pull_threaded(s.pred_indptr, s.pred_src, w_pull, s.trans.pull["evidence"], ev, has_ev,
                                            b, lik[0], at, lik[6], lik[1], 0.0, filt._b_scale, out, 0.001)


def measure(kind: str, spacing: float, n_states: float, n_routes: int, n_steps: int, reps: int) -> dict[str, Any]:
    """One row: the map's states, the median best times (ms) with each index type, the median of their ratio per
    step, and whether every step's results were identical."""
    from evaluation.benchmarks import bench_scale as B

    graph = B.build_map({"kind": "synthetic", "states": n_states, "spacing": spacing, "seed": 0})
    with B.likelihood_by_class():
        return _timed(B, graph, kind, spacing, n_routes, n_steps, reps)


def _timed(B: Any, graph: Any, kind: str, spacing: float, n_routes: int, n_steps: int, reps: int) -> dict[str, Any]:
    from evaluation.benchmarks import steps_from_the_third

    filt = B.make_filter(graph, kind, B.ACCURACY, exact=True)
    case = B.make_cases(graph, kind, n_steps)
    times: dict[str, list[float]] = {"int64": [], "uint8": []}
    identical = True
    for r, m, between in steps_from_the_third(filt, case, n_routes):
        lik = filt._step_likelihood(case["obs"][r, m], False)
        if lik[6] or int(lik[5].max()) > np.iinfo(np.uint8).max:
            raise RuntimeError("the filter does not read its likelihood by the model's 16 classes")
        ats = {"int64": np.asarray(lik[5], dtype=np.int64), "uint8": np.asarray(lik[5], dtype=np.uint8)}
        outs = {k: np.zeros_like(filt._b) for k in ats}
        kernel = _kernel_of(filt, kind, between, lik)  # the tables and the scratch before the clock
        best, sums = {k: np.inf for k in ats}, {}
        for rep in range(reps):
            for k in (("int64", "uint8") if rep % 2 == 0 else ("uint8", "int64")):
                t0 = time.perf_counter()
                sums[k] = kernel(ats[k], outs[k])
                best[k] = min(best[k], time.perf_counter() - t0)
        identical &= bool(np.array_equal(outs["int64"], outs["uint8"]) and sums["int64"] == sums["uint8"])
        for k in ats:
            times[k].append(best[k] * 1e3)
    wide, narrow = np.array(times["int64"]), np.array(times["uint8"])
    return {"motion": kind, "spacing_m": spacing, "states": graph.n_states, "steps": int(wide.size),
            "int64_ms": float(np.median(wide)), "uint8_ms": float(np.median(narrow)),
            "ratio": float(np.median(narrow / wide)), "identical": identical}


def table(rows: list[dict[str, Any]]) -> str:
    lines = [("The threaded dense steps with the likelihood's classes as int64 → uint8 (read by class at any map size),"
              " the same beliefs in one process (ms, median over the steps of each step's best run; ratio: the median"
              " of uint8 / int64):"), "",
             "| motion | states | steps | int64 | uint8 | ratio | results |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['motion']} ({r['spacing_m']:g} m) | {r['states']:,} | {r['steps']} | {r['int64_ms']:.2f} |"
                     f" {r['uint8_ms']:.2f} | {r['ratio']:.3f} | {'identical' if r['identical'] else 'DIFFER'} |")
    return "\n".join(lines)


@script("python -m evaluation.benchmarks.bench_class_index")
def main(argv: Sequence[str] | None = None) -> int:
    from evaluation.arguments import CommandParser, output_dir
    from evaluation.benchmarks import add_sampled_steps, planned_results, write_results
    from evaluation.outputs import OutputPlan

    p = CommandParser(prog="python -m evaluation.benchmarks.bench_class_index", description=__doc__.splitlines()[0])
    add_sampled_steps(p, states_help="states of each synthetic city (default 10⁶)", routes=2, reps=4,
                      reps_help="runs of each index type per step (best kept)")
    p.add_argument("--out", type=output_dir, default=None, help="folder for bench_class_index.json and .md")
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        out = planned_results(plan, args.out, "bench_class_index")
        rows = [measure(kind, spacing, args.states, args.routes, args.steps, args.reps) for kind, spacing in CASES]
        text = table(rows)
        print(text)
        write_results(out, "bench_class_index", {"rows": rows}, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
