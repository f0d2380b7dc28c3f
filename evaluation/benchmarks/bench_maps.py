"""Benchmark: OpenStreetMap file → BSD location graph, at 10 m and at 1 m spacing.

Each configuration runs in a fresh subprocess so that its peak memory (max RSS,
Python and all libraries included) is its own. Times are from the file to the
finished graph (read + sample + BSD), after numba's on-disk cache is filled;
the one-off compile (a first run with an empty cache) is reported separately.

Usage::

    python -m evaluation.benchmarks.bench_maps [--osm FILE] [--spacing 10 1] [--repeat 3] [--json OUT]
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from evaluation.arguments import CommandParser, existing_file, output_file, positive_float, positive_int
from evaluation.exits import script
from evaluation.outputs import OutputPlan

DEFAULT_OSM = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "osm" / \
    "london_fitzrovia_marylebone.osm.pbf"
TARGETS_S = {10.0: 10.0, 1.0: 60.0}  # issue 4: file → BSD map under 10 s at 10 m, under 60 s at 1 m


def _one(osm: str, spacing: float, radius: float) -> dict:
    """Read, sample and label once; timings of each step and the peak RSS of this process."""
    t0 = time.perf_counter()
    from maps.build import build_location_graph
    from maps.osm import read_osm

    t_import = time.perf_counter()
    m = read_osm(osm)
    t_read = time.perf_counter()
    g = build_location_graph(m.roads, m.buildings, spacing=spacing, radius=radius)
    t_build = time.perf_counter()
    return {"spacing_m": spacing, "radius_m": radius, "n_states": g.n_states, "n_edges": g.n_edges,
            "road_km": m.roads.total_length_m() / 1000, "n_buildings": len(m.buildings),
            "import_s": t_import - t0, "read_s": t_read - t_import, "build_s": t_build - t_read,
            "file_to_map_s": t_build - t_import,
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def _subprocess(osm: str | os.PathLike[str], spacing: float, radius: float, cache_dir: str | None = None) -> dict:
    code = ("import json, sys; from evaluation.benchmarks.bench_maps import _one; "
            f"print(json.dumps(_one({os.fspath(osm)!r}, {spacing!r}, {radius!r})))")
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir  # an empty cache: the run compiles the kernels from scratch
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


@script("python -m evaluation.benchmarks.bench_maps")
def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print/write the results."""
    p = CommandParser(description=__doc__.splitlines()[0])
    p.add_argument("--osm", type=existing_file, default=DEFAULT_OSM)  # the default is checked below
    p.add_argument("--spacing", type=positive_float, nargs="+", default=[10.0, 1.0])
    p.add_argument("--radius", type=positive_float, default=30.0)
    p.add_argument("--repeat", type=positive_int, default=3, help="runs per spacing (the best is reported)")
    p.add_argument("--json", type=output_file, help="write the results here")
    args = p.parse_args(argv)
    if not Path(args.osm).is_file():
        print(f"bench_maps: {args.osm} not found", file=sys.stderr)
        return 2
    with OutputPlan() as plan:
        plan.declare_args(args)
        plan.input(args.osm, "--osm")  # also the default
        with tempfile.TemporaryDirectory() as cold_cache:
            cold = _subprocess(args.osm, 10.0, args.radius, cache_dir=cold_cache)
        _subprocess(args.osm, 10.0, args.radius)  # fills the normal numba cache if it is empty
        results = {"osm": str(Path(args.osm).resolve()), "cold_compile_file_to_map_s": cold["file_to_map_s"],
                   "runs": []}
        for s in args.spacing:
            runs = [_subprocess(args.osm, s, args.radius) for _ in range(args.repeat)]
            best = min(runs, key=lambda r: r["file_to_map_s"])
            best["all_file_to_map_s"] = [r["file_to_map_s"] for r in runs]
            best["target_s"] = TARGETS_S.get(s)
            results["runs"].append(best)
            tgt = f" (target < {TARGETS_S[s]:g} s)" if s in TARGETS_S else ""
            print(f"spacing {s:g} m: {best['n_states']} states, read {best['read_s']:.2f} s + build "
                  f"{best['build_s']:.2f} s = {best['file_to_map_s']:.2f} s{tgt}; "
                  f"peak RSS {best['peak_rss_mib']:.0f} MiB")
        print(f"first run ever (numba compiles its kernels, then caches them): {cold['file_to_map_s']:.1f} s at 10 m")
        if args.json:
            from maps.atomic import write_json

            write_json(args.json, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
