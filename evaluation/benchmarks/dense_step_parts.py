"""Benchmark: where the exact dense odometry step's time goes, part by part, against the memory it must move.

The along-road step (:func:`~mapfilter._road_kernel.predict_dense`) makes
two passes over the runs: pass 1 gives every source its weight (its exit row:
one conditional code per crossing, summed into its normaliser), pass 2 moves
the weights (the run's kernel as a 1-D convolution, then each state's entry
row, then the update). This benchmark times, at every step of
:mod:`~evaluation.benchmarks.bench_scale`'s exact odometry filter on its 2 m
synthetic city (10⁶ states by default), on the filter's own belief:

* ``pass 1``: the library's pass-1 kernel over every run, serially;
* ``kernel``: the convolution of every run that moves mass (the library's
  :func:`~mapfilter._road_kernel._kernel_run`), with the zeroing before it;
* ``entries``: pass 2 with the kernels left out (the zeroing, the entry rows
  and the update);
* the whole step, serially and threaded (:data:`~mapfilter._road_kernel.predict_dense_threaded`);
* ``traffic``: the step's compulsory memory traffic alone, serially and
  threaded: the belief read and the weights written in pass 1, the weights
  and the likelihood's classes read and the prediction written in pass 2, in
  the same chunks of runs, with no crossing and no kernel; what any two-pass
  step must move at the least. Its result is checked against numpy's;
* ``bound``: :func:`~evaluation.benchmarks.bench_scale.stream_seconds` of the
  arrays the step reads (the belief, a likelihood, the rows), the bound
  ``bench_scale`` divides by.

It also counts the crossing terms each pass sums at that step (the codes
within the odometry's cut-off in the exit rows of the sources that move, and
in the entry rows of runs whose entry tree holds a moving source) and the
kernel's terms, and prints the nanoseconds per term. Steps are grouped by
their share of states above the prune floor. Run from the repository root::

    python -m evaluation.benchmarks.dense_step_parts --out /tmp/dsp   # 10⁶ states, ~3 min

Writes ``dense_step_parts.json`` and ``.md`` under ``--out``.
"""

from __future__ import annotations

import itertools
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numba import njit, prange

from evaluation.exits import script
from mapfilter._road_kernel import _kernel_run

#: groups of steps by the share of states above the prune floor
LIVE_BINS = (0.0, 0.2, 0.5, 0.9, 1.01)
#: the timed parts, in the table's order
PARTS = ("pass1", "kernel", "entries", "serial", "threaded", "traffic_serial", "traffic_threaded", "bound")


# not cached: a cached kernel keeps the code of the library kernels it calls when only their file changes
@njit
def _kernel_sweep(run_start, run_kernel, kern_ptr, kc_u, kw, g, live, nb):
    """Pass 2's zeroing and convolutions alone, over every run (the library's kernel per run)."""
    for r in range(run_start.shape[0] - 1):
        lo, hi = run_start[r], run_start[r + 1]
        for j in range(lo, hi):
            nb[j] = 0.0
        if live[r]:
            u = run_kernel[r]
            _kernel_run(g, nb, lo, hi, kw, kern_ptr[u], kc_u[u])


def _traffic(run_start, b, scale, lik, lik_at, g, nb, n_chunks):
    """The step's compulsory traffic in its chunks of runs: ``g = b · scale``, then ``nb = g · lik[lik_at]``;
    returns the sum of ``nb`` (chunk by chunk, so the serial and threaded builds agree)."""
    n_runs = run_start.shape[0] - 1
    for ch in prange(n_chunks):
        for s in range(run_start[ch * n_runs // n_chunks], run_start[(ch + 1) * n_runs // n_chunks]):
            g[s] = b[s] * scale
    sums = np.zeros(n_chunks)
    for ch in prange(n_chunks):
        t = 0.0
        for j in range(run_start[ch * n_runs // n_chunks], run_start[(ch + 1) * n_runs // n_chunks]):
            v = g[j] * lik[lik_at[j]]
            nb[j] = v
            t += v
        sums[ch] = t
    return sums.sum()


_traffic_serial = njit(_traffic)
_traffic_threaded = njit(parallel=True)(_traffic)


@njit
def _row_terms(own_lo, own_hi, row_base, row_ptr, codes, cond_limit, moving, by_run):
    """The codes within the cut-off in the rows of the owners that count: an owner ``s`` with ``moving[s]``
    (``by_run`` False: the exits, by source) or every owner of a run ``r`` with ``moving[r]`` (the entries)."""
    n = 0
    for r in range(own_lo.shape[0]):
        if by_run and not moving[r]:
            continue
        for s in range(own_lo[r], own_hi[r]):
            if not by_run and not moving[s]:
                continue
            i = row_base[r] + s - own_lo[r]
            for t in range(row_ptr.shape[0]):
                for c in range(row_ptr[t, i], row_ptr[t, i + 1]):
                    n += codes[c] <= cond_limit
    return n


def term_counts(t: Any, g: np.ndarray, live: np.ndarray, kc_u: np.ndarray, cond_limit: int) -> dict[str, int]:
    """The terms one step sums: kernel terms of the runs that move mass, and crossing terms in each view."""
    run_len = np.diff(t.run_start)
    k = kc_u[t.run_kernel]
    # a run of n states with k offsets: Σ_j min(k, j + 1) terms
    kernel = int(np.sum(np.where(live, np.minimum(k, run_len) * (np.minimum(k, run_len) + 1) // 2
                                 + np.maximum(run_len - k, 0) * k, 0)))
    moving = g != 0.0
    # a run's entry tree holds a moving source (the tree lists states of other runs)
    fed = np.zeros(len(run_len), dtype=np.bool_)
    tree_run = np.repeat(np.arange(len(run_len)), np.diff(t.e_tree_ptr))
    np.logical_or.at(fed, tree_run, moving[t.e_other])
    return {"kernel": kernel,
            "exits": int(_row_terms(t.x_own_lo, t.x_own_hi, t.x_row_base, t.x_row_ptr, t.x_codes, cond_limit,
                                    moving, False)),
            "entries": int(_row_terms(t.e_own_lo, t.e_own_hi, t.e_row_base, t.e_row_ptr, t.e_codes, cond_limit,
                                      fed, True))}


def _best(fn: Callable[[], Any], reps: int) -> tuple[float, Any]:
    """(best seconds of ``reps`` calls, the last call's result)."""
    best, out = np.inf, None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def step_parts(filt: Any, graph: Any, between: Any, observation: Any, reps: int) -> dict[str, Any]:
    """One step's record: the share of live states, each part's best ms, the terms summed, the checks."""
    from evaluation.benchmarks import bench_scale as B
    from mapfilter import _histogram_kernel as HK
    from mapfilter import _road_kernel as RK

    t = filt.setup.road_tables
    ev, cond, _ = filt._step_tables(between)
    lik = filt._step_likelihood(observation, False)
    b = filt._b
    floor, cond_limit = filt.setup.prune * b.max(), HK._last_nonzero(cond)
    kc_u, kw, zp = RK._kernel_tables(t, ev, cond, cond_limit)
    n_runs = len(t.run_start) - 1
    n_chunks = min(RK.STEP_CHUNKS, n_runs)
    g, nb, live = np.zeros(len(b)), np.zeros(len(b)), np.zeros(n_runs, dtype=np.bool_)
    no_live = np.zeros(n_runs, dtype=np.bool_)
    lik_at = np.arange(len(b)) if lik[6] else lik[5]
    ms: dict[str, float] = {}

    def pass1() -> None:
        RK._weights(t.run_start, t.run_kernel, t.kern_ptr, t.inv_count, t.tier_lo, t.x_own_lo, t.x_own_hi,
                    t.x_row_base, t.x_row_ptr, t.x_codes, t.x_exc_owner, t.x_exc_ptr, t.x_exc, kc_u, zp, b, 1.0,
                    floor, True, cond, cond_limit, g, live, 0, n_runs)

    def entries() -> None:
        RK._moved(t.run_start, t.run_kernel, t.kern_ptr, t.tier_lo, t.e_tree_ptr, t.e_other, t.e_ev, t.e_own_lo,
                  t.e_own_hi, t.e_row_base, t.e_row_ptr, t.e_codes, t.e_exc_owner, t.e_exc_ptr, t.e_exc, kc_u, kw, g,
                  no_live, nb, 1.0, ev, cond, cond_limit, True, lik[0], lik[5], lik[6], lik[1], 0.0, 0.0, 0, n_runs)

    def whole(fn: Any) -> Callable[[], Any]:
        return lambda: fn(t, b, 1.0, floor, True, ev, cond, cond_limit, g, nb, True, False, lik[0], lik[5], lik[6],
                          lik[1], 0.0, 0.0)

    ms["pass1"] = _best(pass1, reps)[0] * 1e3
    ms["kernel"] = _best(lambda: _kernel_sweep(t.run_start, t.run_kernel, t.kern_ptr, kc_u, kw, g, live, nb),
                         reps)[0] * 1e3
    ms["entries"] = _best(entries, reps)[0] * 1e3
    terms = term_counts(t, g, live, kc_u, cond_limit)
    ms["serial"], serial = _best(whole(RK.predict_dense), reps)
    serial_nb = nb.copy()
    ms["threaded"], threaded = _best(whole(RK.predict_dense_threaded), reps)
    same = bool(np.array_equal(serial_nb, nb) and serial == threaded)
    ms["serial"], ms["threaded"] = ms["serial"] * 1e3, ms["threaded"] * 1e3
    for name, fn in (("traffic_serial", _traffic_serial), ("traffic_threaded", _traffic_threaded)):
        sec, total = _best(lambda fn=fn: fn(t.run_start, b, 0.5, lik[0], lik_at, g, nb, n_chunks), reps)
        ms[name] = sec * 1e3
        if not np.isclose(total, float(np.sum(0.5 * b * lik[0][lik_at])), rtol=1e-9, atol=0.0):
            raise RuntimeError(f"{name}: the traffic kernel's sum differs from numpy's")
    ms["bound"] = B.stream_seconds(B.streamed_arrays(filt, graph))[0] * 1e3
    return {"live": float((b > floor).mean()), "ms": ms, "terms": terms, "serial_equals_threaded": same}


def measure(n_states: float, n_routes: int, n_steps: int, reps: int, progress: bool
            ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(the map and its tables' sizes, one record per step from the third on)."""
    from evaluation.benchmarks import bench_scale as B
    from evaluation.benchmarks import steps_from_the_third

    graph = B.build_map({"kind": "synthetic", "states": n_states, "spacing": B.DENSE_SPACING_M, "seed": 0})
    filt = B.make_filter(graph, "odometry", B.ACCURACY, exact=True)
    case = B.make_cases(graph, "odometry", n_steps)
    t = filt.setup.road_tables
    info = {"states": int(graph.n_states), "runs": len(t.run_start) - 1, "crossings": len(t.x_codes),
            "bound_mib": sum(a.nbytes for a in B.streamed_arrays(filt, graph)) / 2**20}
    records = []
    for r, m, between in steps_from_the_third(filt, case, n_routes, progress):
        records.append({"route": r, "step": m,
                        **step_parts(filt, graph, between, case["obs"][r, m], reps)})
    return info, records


def summary(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per group of steps (by live share, then all): the median of each part's ms, and of the terms per step."""
    live = np.array([r["live"] for r in records])
    groups = [(f"{lo:.0%}–{min(hi, 1.0):.0%}", (live >= lo) & (live < hi)) for lo, hi in itertools.pairwise(LIVE_BINS)]
    rows = []
    for label, sel in [*groups, ("all steps", np.ones(live.size, dtype=bool))]:
        if not sel.any():
            continue
        picked = [r for r, keep in zip(records, sel, strict=True) if keep]
        ms = {p: float(np.median([r["ms"][p] for r in picked])) for p in PARTS}
        terms = {k: float(np.median([r["terms"][k] for r in picked])) for k in picked[0]["terms"]}
        rows.append({"live": label, "steps": len(picked), "ms": ms, "terms": terms,
                     "step_over_bound": float(np.median([r["ms"]["threaded"] / r["ms"]["bound"] for r in picked])),
                     "traffic_over_bound": float(np.median([r["ms"]["traffic_threaded"] / r["ms"]["bound"]
                                                            for r in picked]))})
    return rows


def _ns(ms: float, n: float) -> str:
    return f"{ms * 1e6 / n:.2f}" if n else "–"


def table(info: dict[str, Any], rows: list[dict[str, Any]], records: list[dict[str, Any]]) -> str:
    same = all(r["serial_equals_threaded"] for r in records)
    lines = [(f"The exact dense odometry step at {info['states']:,} states ({info['runs']:,} runs, "
              f"{info['crossings']:,} crossings per view; the bound streams {info['bound_mib']:.0f} MiB), part by "
              f"part on the filter's beliefs (ms, median over the group's steps of each step's best run; serial unless "
              f"named; threaded and serial steps {'identical' if same else 'DIFFER'}):"), "",
             ("| states above the floor | steps | pass 1 | kernel | entries | step serial | step threaded |"
              " traffic serial / threaded | bound | step / bound | traffic / bound |"),
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        m = row["ms"]
        lines.append(f"| {row['live']} | {row['steps']} | {m['pass1']:.2f} | {m['kernel']:.2f} | {m['entries']:.2f} |"
                     f" {m['serial']:.2f} | {m['threaded']:.2f} | {m['traffic_serial']:.2f} /"
                     f" {m['traffic_threaded']:.2f} | {m['bound']:.2f} | {row['step_over_bound']:.2f} |"
                     f" {row['traffic_over_bound']:.2f} |")
    lines += ["", "Terms summed per step (millions, median) and ns per term of the part that sums them, serially:", "",
              "| states above the floor | kernel terms | ns | exit-row terms (pass 1) | ns | entry-row terms | ns |",
              "|---|---|---|---|---|---|---|"]
    for row in rows:
        m, n = row["ms"], row["terms"]
        lines.append(f"| {row['live']} | {n['kernel'] / 1e6:.2f} | {_ns(m['kernel'], n['kernel'])} |"
                     f" {n['exits'] / 1e6:.2f} | {_ns(m['pass1'], n['exits'])} | {n['entries'] / 1e6:.2f} |"
                     f" {_ns(m['entries'], n['entries'])} |")
    return "\n".join(lines)


@script("python -m evaluation.benchmarks.dense_step_parts")
def main(argv: Sequence[str] | None = None) -> int:
    from evaluation.arguments import CommandParser, output_dir
    from evaluation.benchmarks import add_sampled_steps, planned_results, write_results
    from evaluation.outputs import OutputPlan

    p = CommandParser(prog="python -m evaluation.benchmarks.dense_step_parts", description=__doc__.splitlines()[0])
    add_sampled_steps(p, states_help="states of the 2 m synthetic city (default 10⁶)", routes=2, reps=3,
                      reps_help="runs of each part per step (best kept)")
    p.add_argument("--out", type=output_dir, default=None, help="folder for dense_step_parts.json and .md")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        out = planned_results(plan, args.out, "dense_step_parts")
        info, records = measure(args.states, args.routes, args.steps, args.reps, not args.quiet)
        rows = summary(records)
        text = table(info, rows, records)
        print(text)
        write_results(out, "dense_step_parts", {**info, "summary": rows, "steps": records}, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
