"""Benchmark: the structural MAT v5 check (:mod:`maps.matfile`) against scipy's ``loadmat`` of the same bytes.

The check runs before every ``.mat`` a StreetLearn area loads (scipy's reader
can crash the interpreter on a damaged file); this reports what it costs, file
by file, as the best of ``--repeat`` runs.

Usage::

    python -m evaluation.benchmarks.bench_matfile [--dataset FOLDER] [--repeat 3] [--json OUT]
"""

from __future__ import annotations

import io
import time
from collections.abc import Sequence
from pathlib import Path

from evaluation.arguments import CommandParser, existing_dir, output_file, positive_int
from evaluation.exits import script
from evaluation.outputs import OutputPlan

DEFAULT_DATASET = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "streetlearn" / "unionsquare5k"


def bench(folder: Path, repeat: int) -> dict[str, dict[str, float]]:
    """``file → {check_s, loadmat_s, mib}`` for every ``.mat`` under ``folder``."""
    import scipy.io

    from maps.matfile import check_mat_bytes

    out = {}
    for path in sorted(folder.rglob("*.mat")):
        data = path.read_bytes()
        check, load = [], []
        for _ in range(repeat):
            t0 = time.perf_counter()
            check_mat_bytes(data)
            t1 = time.perf_counter()
            scipy.io.loadmat(io.BytesIO(data), mat_dtype=True)
            t2 = time.perf_counter()
            check.append(t1 - t0)
            load.append(t2 - t1)
        out[str(path.relative_to(folder))] = {"check_s": round(min(check), 4), "loadmat_s": round(min(load), 4),
                                              "mib": round(len(data) / 2**20, 2)}
    return out


@script("python -m evaluation.benchmarks.bench_matfile")
def main(argv: Sequence[str] | None = None) -> int:
    p = CommandParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=existing_dir, default=DEFAULT_DATASET, help="StreetLearn area folder")
    p.add_argument("--repeat", type=positive_int, default=3)
    p.add_argument("--json", type=output_file, help="write the timings here")
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        plan.input(args.dataset, "--dataset")  # also the default
        res = bench(Path(args.dataset).resolve(), args.repeat)
        print(f"{'file':40s} {'MiB':>6s} {'check s':>8s} {'loadmat s':>9s}")
        for name, r in res.items():
            print(f"{name:40s} {r['mib']:6.2f} {r['check_s']:8.3f} {r['loadmat_s']:9.3f}")
        total_c = sum(r["check_s"] for r in res.values())
        total_l = sum(r["loadmat_s"] for r in res.values())
        print(f"{'all':40s} {'':6s} {total_c:8.3f} {total_l:9.3f}")
        if args.json:
            from maps.atomic import write_json

            write_json(args.json, {"dataset": str(args.dataset), "files": res, "check_s": total_c,
                                   "loadmat_s": total_l})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
