"""Benchmark: what the histogram filter's active set costs in accuracy, against the exact filter, on real routes.

For each StreetLearn area and each active-set threshold, the ``bayes`` method
of ``mapfilter evaluate`` (the calibrated BSD models, no-U-turn motion, hard
binary turns at 30°, all published test routes) is run with
``active_threshold`` set, and compared with the exact filter
(``active_threshold = 0``) on the same routes:

* top-1 of the current location at L = 5 / 10 / 20 / 30 / 40 and the largest
  change of top-1 at any length (the figure that must not move at the default);
* how many (route, step) estimates differ;
* the L1 distance between the active-set and the exact posteriors, over every
  step of every route (``step()``), its maximum and median, and the share of
  steps run on the active set and its median size;
* ``run_batch`` seconds for all routes.

Run from the repository root::

    python -m evaluation.benchmarks.bench_active_set --dataset ../shared/data/streetlearn/unionsquare5k \\
        ../shared/data/streetlearn/wallstreet5k --json out/active_set.json
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from evaluation.arguments import CommandParser, existing_dir, open_probability, output_file, positive_int
from evaluation.exits import script
from evaluation.outputs import OutputPlan

DEFAULT_THRESHOLDS = (1e-30, 1e-20, 1e-15, 1e-12, 1e-9, 1e-6)
REPORT_AT = (5, 10, 20, 30, 40)


def _filter(task: Any, threshold: float) -> tuple[Any, Any, Any]:
    import contextlib
    import io

    from evaluation.routes.filter_methods import _filter_inputs, _motion
    from mapfilter import HistogramFilter

    with contextlib.redirect_stdout(io.StringIO()):  # the calibration line, once per filter
        model, obs, _, trans, between, prior = _filter_inputs(task)
    return HistogramFilter(task.graph, model, trans, _motion(task), prior=prior, active_threshold=threshold), obs, between


def area_rows(folder: str, thresholds: list[float], routes: int | None) -> list[dict[str, Any]]:
    """One row per threshold (the first: the exact filter) on one area."""
    from evaluation.routes.evaluate import dataset_task

    task, area = dataset_task(folder, "bsd:resnet18", "binary", routes, None, {})
    truth = task.routes
    exact, obs, between = _filter(task, 0.0)
    exact_est = exact.run_batch(obs, between).estimates
    steps = truth.shape[1]
    rows = []
    for thr in [0.0, *thresholds]:
        filt = exact if thr == 0.0 else _filter(task, thr)[0]
        t = time.perf_counter()
        est = filt.run_batch(obs, between).estimates
        seconds = time.perf_counter() - t
        top1 = (est == truth).mean(axis=0)
        row: dict[str, Any] = {"area": area.name, "threshold": thr, "run_batch_s": round(seconds, 3),
                               "top1": {str(n): round(float(top1[n - 1]), 4) for n in REPORT_AT if n <= steps},
                               "max_abs_top1_change": float(np.max(np.abs(top1 - (exact_est == truth).mean(axis=0)))),
                               "estimates_changed": int((est != exact_est).sum()), "estimates": int(est.size)}
        if thr > 0.0:
            l1, sizes, sparse = [], [], 0
            for r in range(truth.shape[0]):
                exact.reset()
                filt.reset()
                for m in range(steps):
                    b_between = None if m == 0 else between[r, m - 1]
                    be, ba = exact.step(obs[r, m], b_between), filt.step(obs[r, m], b_between)
                    l1.append(float(np.abs(be.probabilities - ba.probabilities).sum()))
                    if ba.is_sparse:
                        sparse += 1
                        sizes.append(ba.support[0].size)
            row.update(l1_max=max(l1), l1_median=float(np.median(l1)), active_steps=sparse / len(l1),
                       active_size_median=float(np.median(sizes)) if sizes else None)
        rows.append(row)
        print(_line(row), flush=True)
    return rows


def _line(row: dict[str, Any]) -> str:
    top1 = " / ".join(f"{100 * v:.1f}" for v in row["top1"].values())
    extra = ""
    if "l1_max" in row:
        size = "–" if row["active_size_median"] is None else f"{row['active_size_median']:.0f}"
        extra = (f" | {row['l1_max']:.1e} | {row['l1_median']:.1e} | {100 * row['active_steps']:.0f} % | {size}")
    else:
        extra = " | – | – | – | –"
    return (f"| {row['area']} | {row['threshold']:g} | {top1} | {100 * row['max_abs_top1_change']:.1f} |"
            f" {row['estimates_changed']} of {row['estimates']:,}{extra} | {row['run_batch_s']:.2f} |")


HEADER = ("| area | threshold | top-1 % L = 5/10/20/30/40 | max top-1 change (points) | estimates changed |"
          " L1 max | L1 median | steps on the active set | active set median | run_batch s |\n"
          "|---|---|---|---|---|---|---|---|---|---|")


@script("python -m evaluation.benchmarks.bench_active_set")
def main(argv: list[str] | None = None) -> int:
    p = CommandParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", nargs="+", type=existing_dir, required=True, help="StreetLearn area folders")
    p.add_argument("--thresholds", nargs="+", type=open_probability, default=list(DEFAULT_THRESHOLDS))
    p.add_argument("--routes", type=positive_int, default=None, help="first N test routes (default all)")
    p.add_argument("--json", type=output_file, default=None, help="write the rows here")
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        print(HEADER)
        rows = [r for folder in args.dataset for r in area_rows(folder, args.thresholds, args.routes)]
        if args.json:
            from maps.atomic import write_json

            write_json(args.json, {"rows": rows, "method": "bayes (evaluate's), bsd:resnet18, binary turns at 30°"})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
