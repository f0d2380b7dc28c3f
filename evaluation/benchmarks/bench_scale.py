"""Benchmark: map build and filter step cost from 10³ to millions of states, against a memory-bandwidth bound.

For each map, in one run and printed side by side:

* map build time and peak memory (each map is built in a fresh subprocess, so
  its peak RSS is its own; the filters then run in that same process);
* ``HistogramFilter.step()`` and ``run_batch`` time per step for uniform and
  no-U-turn motion, and odometry motion on dense maps (spacing ≤ 2 m; on a
  10 m map odometry is meaningless);
* the particle filter's time per step;
* the ratio of each time to a **memory-bandwidth bound** measured in the same
  process: the time numpy takes to stream once through the arrays a step must
  read (the belief, the log-likelihood of every state, and the motion's CSR
  transition arrays and weights). No implementation of that step can read its
  inputs faster than the machine streams them, so ``time / bound`` is how far
  a step is from memory speed (1× = at the bound). The bound is a lower bound:
  it ignores the writes and the random access of the gather over successors.

Setting (issue 14): 4 routes × 40 steps, BSD bits observed at accuracy
q = 0.8, binary turns (hard, 30°); maps are synthetic cities at 10 m
(:func:`maps.synthetic.params_for_states`), dense synthetic cities at 2 m for
the odometry rows, and an OpenStreetMap extract at 1 m (``--osm``; skipped when
the file is absent).

Run from the repository root::

    python -m evaluation.benchmarks.bench_scale --out out/bench_scale              # default, < 10 min on 2 cores
    python -m evaluation.benchmarks.bench_scale --quick --out /tmp/bs               # smoke run, ~1 min
    python -m evaluation.benchmarks.bench_scale --sizes 1e3 1e6 --dense-sizes --osm '' --out DIR
    python -m evaluation.benchmarks.bench_scale --big-sizes 1e7 --sizes --dense-sizes --osm '' --out DIR

``--big-sizes`` maps are built and stepped with uniform motion only (the
no-U-turn chain and the particle filter are left out to bound the run time).
``--from-json A.json B.json --out DIR`` prints and plots saved runs together.
Writes ``bench_scale.json``, ``bench_scale.md`` (the printed tables) and
``bench_scale.png`` (time per step against states, log-log) to ``--out``.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import re
import resource
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]
DEFAULT_OSM = REPO / ".." / "shared" / "data" / "osm" / "manhattan_lower_financial_district.osm.pbf"
DEFAULT_SIZES = (1e3, 1e4, 1e5, 1e6, 2e6)
DEFAULT_DENSE_SIZES = (1e4, 1e5, 1e6)
QUICK_SIZES = (1e3, 2e4)
QUICK_DENSE_SIZES = (1e4,)
DENSE_SPACING_M = 2.0
ROUTES, STEPS, ACCURACY, TURN_THRESHOLD_DEG = 4, 40, 0.8, 30.0
N_PARTICLES = 10_000
MOTIONS = ("uniform", "no-uturn")


# ============================================================================ filter API
# Everything that touches the filter classes is in this section: each timed method is a
# function of (graph, motion name, case, ...) returning seconds per step, plus the arrays
# the step must read for the bandwidth bound. Swap these when the filter API changes.
def _histogram(graph: Any, motion: str, q: float) -> Any:
    from mapfilter import HistogramFilter
    from mapfilter.motion import motion_by_name
    from observation_models import BSDModel, TurnModel

    return HistogramFilter(graph, BSDModel(q), TurnModel("binary", 0.0, TURN_THRESHOLD_DEG), motion_by_name(motion))


def histogram_step(graph: Any, motion: str, case: dict[str, np.ndarray], q: float) -> dict[str, Any]:
    """``HistogramFilter.step()`` seconds per step: the median over every step of every route (robust to other
    processes taking the cores now and then; the mean is kept too), after two warm-up steps."""
    t0 = time.perf_counter()
    hf = _histogram(graph, motion, q)
    setup = time.perf_counter() - t0
    obs, turns = case["obs"], case["turns"]
    hf.reset()
    hf.step(obs[0, 0])
    hf.step(obs[0, 1], int(turns[0, 0]))  # compiles the kernels
    per_step = []
    for r in range(obs.shape[0]):
        hf.reset()
        for m in range(obs.shape[1]):
            t = time.perf_counter()
            hf.step(obs[r, m], None if m == 0 else int(turns[r, m - 1]))
            per_step.append(time.perf_counter() - t)
    c, s = hf.setup.chain, hf.setup
    arrays = [hf._belief, _likelihood_like(graph), c.indptr, c.indices, s.trans_w[0]]
    if c.n_states != graph.n_states:
        arrays.append(c.loc)
    return {"seconds_per_step": float(np.median(per_step)), "mean_seconds_per_step": float(np.mean(per_step)),
            "setup_s": setup, "streamed": arrays, "filter": hf}


def histogram_run_batch(graph: Any, motion: str, case: dict[str, np.ndarray], q: float,
                        hf: Any = None) -> dict[str, Any]:
    """``HistogramFilter.run_batch`` seconds per step (all routes at once; best of 3 after a warm-up)."""
    hf = hf if hf is not None else _histogram(graph, motion, q)
    obs, turns = case["obs"], case["turns"]
    hf.run_batch(obs[:1, :2], turns[:1, :1])
    best = min(_wall(lambda: hf.run_batch(obs, turns)) for _ in range(3))
    return {"seconds_per_step": best / (obs.shape[0] * obs.shape[1])}


def particle_step(graph: Any, case: dict[str, np.ndarray], q: float, n_particles: int) -> dict[str, Any]:
    """Discrete ``ParticleFilter.step()`` median seconds per step (no-U-turn particles, binary turns), and
    ``run_batch`` seconds per step (best of 2)."""
    from mapfilter import ParticleFilter
    from observation_models import BSDModel, TurnModel

    pf = ParticleFilter(graph, BSDModel(q), n_particles, TurnModel("binary", 0.0, TURN_THRESHOLD_DEG), seed=0)
    obs, turns = case["obs"], case["turns"]
    pf.step(obs[0, 0])
    pf.step(obs[0, 1], int(turns[0, 0]))
    per_step = []
    for r in range(obs.shape[0]):
        pf.reset()
        for m in range(obs.shape[1]):
            t = time.perf_counter()
            pf.step(obs[r, m], None if m == 0 else int(turns[r, m - 1]))
            per_step.append(time.perf_counter() - t)
    best = np.inf
    pf.run_batch(obs[:1, :2], turns[:1, :1])
    for _ in range(2):
        best = min(best, _wall(lambda: pf.run_batch(obs, turns)))
    return {"seconds_per_step": float(np.median(per_step)), "mean_seconds_per_step": float(np.mean(per_step)),
            "batch_seconds_per_step": best / (obs.shape[0] * obs.shape[1])}


def odometry_step(graph: Any, case: dict[str, Any], q: float) -> dict[str, Any]:
    """``DenseHistogramFilter`` with ``OdometryMotion`` (binary turns), seconds per step of ``run``."""
    from mapfilter.dense import DenseHistogramFilter
    from mapfilter.odometry import OdometryMotion
    from observation_models import BSDModel

    t0 = time.perf_counter()
    motion = OdometryMotion(graph)
    setup = time.perf_counter() - t0
    f = DenseHistogramFilter(graph, motion, BSDModel(q), turn_mode="binary", turn_threshold=TURN_THRESHOLD_DEG)
    seqs = case["sequences"]
    f.run(seqs[0].bits[:2], seqs[0].odometry_m[:1], seqs[0].turns[:1])
    total, steps = 0.0, 0
    for s in seqs:
        total += f.run(s.bits, s.odometry_m, s.turns).seconds
        steps += len(s.bits)
    # a pull step reads the belief, the likelihood and every (state, reachable state) pair once
    arrays = [_likelihood_like(graph), _likelihood_like(graph), motion.rptr, motion.rsrc, motion.rlen]
    return {"seconds_per_step": total / steps, "setup_s": setup, "n_pairs": motion.n_pairs, "streamed": arrays}


def odometry_particle_step(graph: Any, case: dict[str, Any], q: float, n_particles: int) -> dict[str, Any]:
    """``DenseParticleFilter`` with ``OdometryMotion`` (binary turns), seconds per step of ``run``."""
    from mapfilter.dense import DenseParticleFilter
    from mapfilter.odometry import OdometryMotion
    from observation_models import BSDModel

    f = DenseParticleFilter(graph, OdometryMotion(graph), BSDModel(q), n_particles=n_particles, turn_mode="binary",
                            turn_threshold=TURN_THRESHOLD_DEG)
    seqs = case["sequences"]
    f.run(seqs[0].bits[:2], seqs[0].odometry_m[:1], seqs[0].turns[:1], rng=np.random.default_rng(0))
    total = sum(f.run(s.bits, s.odometry_m, s.turns, rng=np.random.default_rng(i)).seconds
                for i, s in enumerate(seqs))
    return {"seconds_per_step": total / sum(len(s.bits) for s in seqs)}
# ======================================================================== end filter API


def _wall(fn: Callable[[], Any]) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _likelihood_like(graph: Any) -> np.ndarray:
    """(N,) float64 written to (an untouched ``np.empty`` would be read from the kernel's zero page, too fast)."""
    return np.full(graph.n_states, -1.5)


def stream_seconds(arrays: list[np.ndarray], repeat: int = 5) -> tuple[float, int]:
    """Best time to read every array once with numpy (``np.add.reduce``), and the bytes read."""
    arrays = [np.ascontiguousarray(a) for a in arrays]
    for a in arrays:
        a.sum()  # page in
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        for a in arrays:
            np.add.reduce(a, axis=None)
        best = min(best, time.perf_counter() - t)
    return best, int(sum(a.nbytes for a in arrays))


# ---------------------------------------------------------------------------- memory
def _read_hwm_kib() -> int | None:
    try:
        m = re.search(r"VmHWM:\s+(\d+)\s+kB", Path("/proc/self/status").read_text())
        return int(m.group(1)) if m else None
    except OSError:
        return None


def reset_peak() -> bool:
    """Reset this process's peak RSS (Linux ``clear_refs``); False where that is not possible."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def peak_mib() -> float:
    """Peak RSS since the last :func:`reset_peak` (or since the start), MiB."""
    hwm = _read_hwm_kib()
    if hwm is not None:
        return hwm / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB; the fallback is approximate


def current_mib() -> float:
    """Resident memory now, MiB (NaN where /proc is missing)."""
    try:
        m = re.search(r"VmRSS:\s+(\d+)\s+kB", Path("/proc/self/status").read_text())
        return int(m.group(1)) / 1024 if m else float("nan")
    except OSError:
        return float("nan")


# ---------------------------------------------------------------------------- maps and cases
def build_map(spec: dict[str, Any]) -> Any:
    """The map of ``spec``: ``{"kind": "synthetic", "states", "spacing", "seed"}`` or ``{"kind": "osm", "path", "spacing"}``."""
    from maps.build import build_location_graph

    if spec["kind"] == "synthetic":
        from maps.synthetic import params_for_states, synthetic_city

        params = params_for_states(spec["states"], spec["spacing"])
        return synthetic_city(seed=spec["seed"], params=params, spacing=spec["spacing"])
    from maps.osm import read_osm

    m = read_osm(spec["path"])
    return build_location_graph(m.roads, m.buildings, spacing=spec["spacing"])


def spec_label(spec: dict[str, Any]) -> str:
    """Short row label: ``synthetic 10 m``, ``manhattan_lower_financial_district 1 m``."""
    base = "synthetic" if spec["kind"] == "synthetic" else Path(spec["path"]).name.split(".")[0]
    return f"{base} {spec['spacing']:g} m"


def make_cases(graph: Any, dense: bool, seed: int = 0) -> dict[str, Any]:
    """Virtual users: ROUTES × STEPS observed bits and binary turns; on dense maps also odometry sequences."""
    from evaluation.simulate import corrupt_bits, dense_sequences, random_routes
    from maps.turns import route_turns

    rng = np.random.default_rng(seed)
    routes = random_routes(graph, ROUTES, STEPS, rng)
    case: dict[str, Any] = {
        "obs": corrupt_bits(graph.bsd[routes], ACCURACY, rng),
        "turns": np.stack([route_turns(graph.heading, r, "binary", TURN_THRESHOLD_DEG) for r in routes]).astype(np.int64),
    }
    if dense:
        case["sequences"] = dense_sequences(graph, ROUTES, STEPS, rng, accuracy=ACCURACY, turn_mode="binary",
                                            turn_threshold=TURN_THRESHOLD_DEG)
    return case


def run_map(spec: dict[str, Any], methods: str = "all") -> dict[str, Any]:
    """Build one map and time every method on it (called in a fresh subprocess per map)."""
    t0 = time.perf_counter()
    import maps.build  # noqa: F401 - imports are not build time
    import mapfilter  # noqa: F401

    out: dict[str, Any] = {"spec": spec, "import_s": time.perf_counter() - t0, "peak_reset": reset_peak(),
                           "load_average_start": os.getloadavg()[0]}
    base = current_mib()
    t, cpu = time.perf_counter(), time.process_time()
    graph = build_map(spec)
    out.update(build_s=time.perf_counter() - t, build_cpu_s=time.process_time() - cpu, build_peak_mib=peak_mib(),
               rss_before_build_mib=base,
               n_states=graph.n_states, n_edges=graph.n_edges, name=spec_label(spec))
    gc.collect()
    out["map_rss_mib"] = current_mib()
    _log(f"{out['name']}: {graph.n_states:,} states built in {out['build_s']:.1f} s, peak {out['build_peak_mib']:.0f} MiB")
    dense = spec["spacing"] <= DENSE_SPACING_M
    case = make_cases(graph, dense)
    q = ACCURACY
    rows: dict[str, Any] = {}
    motions = ("uniform",) if methods == "uniform" else MOTIONS
    for motion in motions:
        reset_peak()
        r = histogram_step(graph, motion, case, q)
        hf = r.pop("filter")
        r["peak_mib"] = peak_mib()  # map + this filter (+ the observation table)
        r["batch_seconds_per_step"] = histogram_run_batch(graph, motion, case, q, hf)["seconds_per_step"]
        r["bound_s"], r["bound_bytes"] = stream_seconds(r.pop("streamed"))
        rows[motion] = r
        del hf
        gc.collect()
        _log(f"  {motion}: step {r['seconds_per_step'] * 1e3:.2f} ms, run_batch {r['batch_seconds_per_step'] * 1e3:.3f} ms,"
             f" bound {r['bound_s'] * 1e3:.2f} ms")
    if dense and methods == "all":
        reset_peak()
        r = odometry_step(graph, case, q)
        r["peak_mib"] = peak_mib()
        r["bound_s"], r["bound_bytes"] = stream_seconds(r.pop("streamed"))
        r["particle_seconds_per_step"] = odometry_particle_step(graph, case, q, N_PARTICLES)["seconds_per_step"]
        rows["odometry"] = r
        gc.collect()
        _log(f"  odometry: step {r['seconds_per_step'] * 1e3:.2f} ms, bound {r['bound_s'] * 1e3:.2f} ms")
    if methods == "all":
        reset_peak()
        r = particle_step(graph, case, q, N_PARTICLES)
        r["peak_mib"] = peak_mib()
        rows["particle"] = r
        _log(f"  particle: step {r['seconds_per_step'] * 1e3:.2f} ms")
    out["methods"] = rows
    # the peak of the whole process: each stage's (reset_peak also resets ru_maxrss on Linux)
    out["process_peak_mib"] = max([out["build_peak_mib"], peak_mib()] + [r["peak_mib"] for r in rows.values()])
    out["total_s"] = time.perf_counter() - t0
    out["load_average_end"] = os.getloadavg()[0]  # other processes on the machine inflate wall times
    return out


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _subprocess(spec: dict[str, Any], methods: str) -> dict[str, Any]:
    """Run :func:`run_map` in a fresh interpreter (own peak RSS) from the repository root."""
    cmd = [sys.executable, "-m", "evaluation.benchmarks.bench_scale", "--worker", json.dumps(spec), "--methods", methods]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    proc = subprocess.run(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        return {"spec": spec, "error": f"worker exit code {proc.returncode}"}
    return json.loads(lines[-1])


# ---------------------------------------------------------------------------- report
def _ms(seconds: float | None) -> str:
    if seconds is None or not np.isfinite(seconds):
        return "–"
    ms = seconds * 1e3
    return f"{ms:.3g}" if ms < 100 else f"{ms:,.0f}"


def _cell(seconds: float | None, bound: float | None) -> str:
    if seconds is None:
        return "–"
    return f"{_ms(seconds)} ({seconds / bound:.0f}×)" if bound else _ms(seconds)


def tables(results: list[dict[str, Any]]) -> str:
    """The two markdown tables: maps (build, memory) and time per step (ms, × bound)."""
    kinds = list(dict.fromkeys(r["name"] for r in results if "error" not in r))
    ok = sorted((r for r in results if "error" not in r), key=lambda r: (kinds.index(r["name"]), r["n_states"]))
    lines = ["| map | states | transitions | build s (CPU s) | RSS before build MiB | build peak MiB | map RSS MiB |"
             " + histogram (uniform) peak MiB | + odometry peak MiB | load avg |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in ok:
        m = r["methods"]
        odo = m.get("odometry", {}).get("peak_mib")
        cpu = f"{r['build_cpu_s']:.1f}" if "build_cpu_s" in r else "–"  # not recorded by the first runs
        lines.append(f"| {r['name']} | {r['n_states']:,} | {r['n_edges']:,} | {r['build_s']:.1f} ({cpu}) |"
                     f" {r['rss_before_build_mib']:,.0f} | {r['build_peak_mib']:,.0f} |"
                     f" {r['map_rss_mib']:,.0f} | {m['uniform']['peak_mib']:,.0f} | {'–' if odo is None else f'{odo:,.0f}'} |"
                     f" {r['load_average_start']:.1f}–{r['load_average_end']:.1f} |")
    for r in results:
        if "error" in r:
            lines.append(f"| {r['spec']} | error: {r['error']} |")
    lines += ["", "Time per step in ms (ratio to the memory-bandwidth bound of that motion); `step()`: median over"
              f" {ROUTES} routes × {STEPS} steps, `run_batch`: all routes at once, best run / (routes × steps):", "",
              "| states | `step()` uniform | `run_batch` uniform | `step()` no-U-turn | `run_batch` no-U-turn |"
              " `step()` odometry | particle `step()` | particle `run_batch` | particle odometry |"
              " bound uniform / no-U-turn / odometry |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in ok:
        m = r["methods"]
        u, n, o, p = m["uniform"], m.get("no-uturn"), m.get("odometry"), m.get("particle")
        bounds = " / ".join(_ms(x["bound_s"]) if x else "–" for x in (u, n, o))
        lines.append(
            f"| {r['n_states']:,} ({r['name']}) | {_cell(u['seconds_per_step'], u['bound_s'])} |"
            f" {_cell(u['batch_seconds_per_step'], u['bound_s'])} |"
            f" {_cell(n['seconds_per_step'], n['bound_s']) if n else '–'} |"
            f" {_cell(n['batch_seconds_per_step'], n['bound_s']) if n else '–'} |"
            f" {_cell(o['seconds_per_step'], o['bound_s']) if o else '–'} |"
            f" {_ms(p['seconds_per_step']) if p else '–'} | {_ms(p['batch_seconds_per_step']) if p else '–'} |"
            f" {_ms(o['particle_seconds_per_step']) if o else '–'} | {bounds} |")
    return "\n".join(lines)


def plot(results: list[dict[str, Any]], target: Path) -> None:
    """Time per step against the number of states, log-log: a colour per method, a marker per kind of map
    (synthetic 10 m, dense synthetic, OSM), the bandwidth bounds dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from maps.atomic import save_figure

    ok = sorted((r for r in results if "error" not in r), key=lambda r: r["n_states"])
    series = {"step() uniform": ("uniform", "seconds_per_step", "C0", "-"),
              "run_batch uniform": ("uniform", "batch_seconds_per_step", "C0", "--"),
              "step() no-U-turn": ("no-uturn", "seconds_per_step", "C1", "-"),
              "run_batch no-U-turn": ("no-uturn", "batch_seconds_per_step", "C1", "--"),
              "step() odometry": ("odometry", "seconds_per_step", "C2", "-"),
              "particle step()": ("particle", "seconds_per_step", "C3", "-"),
              "bound uniform": ("uniform", "bound_s", "C0", ":"), "bound odometry": ("odometry", "bound_s", "C2", ":")}
    kinds = list(dict.fromkeys(r["name"] for r in ok))
    markers = dict(zip(kinds, "osD^v<>"))
    fig, ax = plt.subplots(figsize=(8, 5.5))
    for label, (method, key, color, style) in series.items():
        for kind in kinds:
            pts = [(r["n_states"], r["methods"][method][key]) for r in ok
                   if r["name"] == kind and method in r["methods"]]
            if pts:
                x, y = zip(*pts)
                ax.loglog(x, np.array(y) * 1e3, color=color, ls=style, marker=markers[kind], ms=4, lw=1.2)
    ax.axhline(5.0, color="grey", lw=0.8, ls="-", alpha=0.5)
    handles = [Line2D([], [], color=c, ls=st, label=lab) for lab, (_, _, c, st) in series.items()]
    handles += [Line2D([], [], color="k", ls="none", marker=markers[k], label=k) for k in kinds]
    ax.legend(handles=handles, fontsize=7, ncol=2)
    ax.set_xlabel("states")
    ax.set_ylabel("time per step (ms)")
    ax.set_title(f"filter step cost ({ROUTES} routes × {STEPS} steps, BSD q = {ACCURACY}, binary turns)")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    save_figure(fig, target, dpi=120)
    plt.close(fig)


def _replot(paths: list[str], out_dir: Path | None) -> int:
    """Tables and plot of the results of several saved runs, as one run would have printed them."""
    results = []
    for p in paths:
        try:
            results += json.loads(Path(p).read_text())["results"]
        except (OSError, ValueError, KeyError) as exc:
            print(f"bench_scale: --from-json {p}: not a bench_scale.json ({exc})", file=sys.stderr)
            return 2
    text = tables(results)
    print(text)
    if out_dir is not None:
        from maps.atomic import atomic_open

        with atomic_open(out_dir / "bench_scale.md") as fh:
            fh.write(text + "\n")
        plot(results, out_dir / "bench_scale.png")
    return 0


def _sizes(values: list[str]) -> list[int]:
    from maps.errors import DataError

    out = []
    for v in values:
        try:
            n = int(float(v))
        except ValueError:
            raise DataError(f"--sizes: expected numbers of states (e.g. 1e6), got {v!r}") from None
        if n < 100:
            raise DataError(f"--sizes: expected at least 100 states, got {v!r}")
        out.append(n)
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print/write the results."""
    from maps.errors import DataError

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", nargs="*", help="synthetic cities at 10 m, target numbers of states "
                   f"(default {' '.join(f'{s:g}' for s in DEFAULT_SIZES)})")
    p.add_argument("--dense-sizes", nargs="*", help=f"synthetic cities at {DENSE_SPACING_M:g} m (odometry rows; default "
                   f"{' '.join(f'{s:g}' for s in DEFAULT_DENSE_SIZES)})")
    p.add_argument("--big-sizes", nargs="*", default=[], help="cities at 10 m built and stepped with uniform motion only")
    p.add_argument("--osm", default=str(DEFAULT_OSM), help="OSM extract for the 1 m dense map ('' to leave it out)")
    p.add_argument("--osm-spacing", type=float, default=1.0)
    p.add_argument("--quick", action="store_true", help=f"small maps only ({QUICK_SIZES}, dense {QUICK_DENSE_SIZES}, no OSM)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=False, help="folder for bench_scale.json / .md / .png")
    p.add_argument("--from-json", nargs="+", metavar="JSON",
                   help="print the tables and draw the plot of earlier runs' bench_scale.json files (together)")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    p.add_argument("--methods", default="all", choices=("all", "uniform"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        print(json.dumps(run_map(json.loads(args.worker), args.methods)))
        return 0
    if args.from_json:
        return _replot(args.from_json, Path(args.out) if args.out else None)
    try:
        sizes = _sizes(args.sizes if args.sizes is not None else [str(s) for s in (QUICK_SIZES if args.quick else DEFAULT_SIZES)])
        dense = _sizes(args.dense_sizes if args.dense_sizes is not None else
                       [str(s) for s in (QUICK_DENSE_SIZES if args.quick else DEFAULT_DENSE_SIZES)])
        big = _sizes(args.big_sizes)
        if args.osm_spacing <= 0:
            raise DataError(f"--osm-spacing: expected a positive number of metres, got {args.osm_spacing}")
    except DataError as exc:
        print(f"bench_scale: {exc}", file=sys.stderr)
        return 2
    specs: list[tuple[dict[str, Any], str]] = [
        ({"kind": "synthetic", "states": n, "spacing": 10.0, "seed": args.seed}, "all") for n in sizes]
    specs += [({"kind": "synthetic", "states": n, "spacing": DENSE_SPACING_M, "seed": args.seed}, "all") for n in dense]
    osm_note = None
    if args.osm and not args.quick:
        if Path(args.osm).is_file():
            specs.append(({"kind": "osm", "path": str(Path(args.osm).resolve()), "spacing": args.osm_spacing}, "all"))
        else:
            osm_note = f"OSM extract {args.osm} not found: its dense map is left out"
            print(f"bench_scale: {osm_note}", file=sys.stderr)
    specs += [({"kind": "synthetic", "states": n, "spacing": 10.0, "seed": args.seed}, "uniform") for n in big]
    out_dir = Path(args.out) if args.out else None
    if out_dir is not None and out_dir.exists() and not out_dir.is_dir():
        print(f"bench_scale: --out {out_dir}: expected a folder", file=sys.stderr)
        return 2
    from tqdm import tqdm

    from maps.synthetic import synthetic_city

    synthetic_city(seed=0)  # fills numba's on-disk cache: build times exclude the one-off compilation
    t0 = time.perf_counter()
    results = [_subprocess(spec, methods) for spec, methods in tqdm(specs, desc="maps", unit="map")]
    text = tables(results)
    print(text)
    payload = {"setting": {"routes": ROUTES, "steps": STEPS, "bsd_accuracy": ACCURACY, "turns": "binary",
                           "turn_threshold_deg": TURN_THRESHOLD_DEG, "particles": N_PARTICLES,
                           "dense_spacing_m": DENSE_SPACING_M},
               "machine": {"cpus": os.cpu_count(), "load_average": os.getloadavg()},
               "osm_note": osm_note, "total_s": time.perf_counter() - t0, "results": results}
    if out_dir is not None:
        from maps.atomic import atomic_open, write_json

        write_json(out_dir / "bench_scale.json", payload)
        with atomic_open(out_dir / "bench_scale.md") as fh:
            fh.write(text + "\n")
        plot(results, out_dir / "bench_scale.png")
        print(f"wrote {out_dir}/bench_scale.json, .md and .png")
    return 0 if all("error" not in r for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
