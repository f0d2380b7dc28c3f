"""Benchmark: map build and filter step cost from 10³ to millions of states, against a memory-bandwidth bound.

For each map, in one run and printed side by side:

* map build time and peak memory (each map is built in a fresh subprocess, so
  its peak RSS is its own; the filters then run in that same process). Before
  every stage the process frees what the stages before it left (garbage, and
  the C heap's free pages: :func:`settle`), so a stage's peak counts from the
  memory in use, the same way for both trees of a comparison;
* ``HistogramFilter.step()`` and ``run_batch`` time per step for uniform and
  no-U-turn motion, and odometry motion on dense maps (spacing ≤ 2 m; on a
  10 m map odometry is meaningless): the exact filter (``active_threshold=0``)
  and the default active set on the same routes, the L1 distance between
  their posteriors, and the *localised* step (the last steps of longer routes);
* the particle filter's time per step (uniform motion, and odometry on dense maps);
* the ratio of each time to a **memory-bandwidth bound** measured in the same
  process: the time numpy takes to stream once through the arrays a step must
  read (the belief, the log-likelihood of every state, and the motion's CSR
  transition arrays and weights), each read as 8-byte words. No implementation of that step can read its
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

Before and after: ``--before OLD.json`` prints each figure as ``before → after``
(rows matched by the map's definition). For a before measured in the same
session, time another checkout's filters with this benchmark, then compare::

    git archive BEFORE_COMMIT | tar -x -C /tmp/before
    python -m evaluation.benchmarks.bench_scale --tree /tmp/before --out /tmp/bs_before
    python -m evaluation.benchmarks.bench_scale --before /tmp/bs_before/bench_scale.json --out /tmp/bs_after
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
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.arguments import (
    ArgType,
    CommandParser,
    existing_dir,
    existing_file,
    output_dir,
    positive_float,
    seed,
)
from evaluation.arguments import text as free_text  # main has a local `text`
from evaluation.exits import script
from evaluation.outputs import InputPath, OutputPlan

REPO = Path(__file__).resolve().parents[2]
DEFAULT_OSM = REPO / ".." / "shared" / "data" / "osm" / "manhattan_lower_financial_district.osm.pbf"
DEFAULT_SIZES = (1e3, 1e4, 1e5, 1e6, 2e6)
DEFAULT_DENSE_SIZES = (1e4, 1e5, 1e6)
QUICK_SIZES = (1e3, 2e4)
QUICK_DENSE_SIZES = (1e4,)
DENSE_SPACING_M = 2.0
ROUTES, STEPS, ACCURACY, TURN_THRESHOLD_DEG = 4, 40, 0.8, 30.0
LOCALISED_STEPS, LOCALISED_TAIL = 120, 10  # the localised step: the last 10 of 120-step routes
N_PARTICLES = 10_000
MOTIONS = ("uniform", "no-uturn")
ODOMETRY_REACH_M = 30.0
ODOMETRY_NOISE = 0.1  # the users' odometry: distance × (1 + 0.1 · N(0, 1))


# ============================================================================ filter API
# Everything that touches the filter classes is in this section: each timed method is a function of (graph,
# motion, case, ...) returning seconds per step, plus the arrays the step must read for the bandwidth bound.
# It runs on this tree's filters and, with ``--tree``, on another checkout's (the before of a comparison):
# what that tree's filters lack (the active-set threshold) is left out there.
def active_supported() -> bool:
    """Whether these filters take an active-set threshold (``HistogramFilter(..., active_threshold=)``)."""
    import inspect

    from mapfilter import HistogramFilter

    return "active_threshold" in inspect.signature(HistogramFilter).parameters


def along_road_supported() -> bool:
    """Whether these filters step odometry along the roads (``OdometryMotion(..., along_road=)``)."""
    import inspect

    from mapfilter.odometry import OdometryMotion

    return "along_road" in inspect.signature(OdometryMotion).parameters


def _motion(name: str, pairs: bool = False) -> Any:
    """The motion of a row; ``pairs``: odometry on the pairwise chain (the representation before issue 18)."""
    from mapfilter.motion import motion_by_name
    from mapfilter.odometry import OdometryMotion

    if name != "odometry":
        return motion_by_name(name)
    return OdometryMotion(max_distance_m=ODOMETRY_REACH_M, **({"along_road": False} if pairs else {}))


def _transitions(name: str) -> list[Any]:
    from observation_models import TurnModel
    from observation_models.odometry import OdometryModel

    turns = TurnModel("binary", 0.0, TURN_THRESHOLD_DEG)
    return [OdometryModel(sigma_rel=0.15, sigma_min_m=2.0), turns] if name == "odometry" else [turns]


@contextmanager
def likelihood_by_class() -> Iterator[None]:
    """Within it, filters read a model held by classes of states through its classes at any map size, as a large
    map's do (a small map's likelihood is otherwise spread out over its states, read through int64 indices: other
    kernels). The filter decides at its first step, so its steps belong inside too."""
    from mapfilter import _setup

    spread = _setup.SPREAD_CLASSES_BYTES
    _setup.SPREAD_CLASSES_BYTES = 0
    try:
        yield
    finally:
        _setup.SPREAD_CLASSES_BYTES = spread


def make_filter(graph: Any, motion: str, q: float, exact: bool, pairs: bool = False) -> Any:
    """The histogram filter of a row: BSD(q), hard binary turns (and odometry), ``exact``: active threshold 0."""
    from mapfilter import HistogramFilter
    from observation_models import BSDModel

    extra = {"active_threshold": 0.0} if exact and active_supported() else {}
    return HistogramFilter(graph, BSDModel(q), _transitions(motion), _motion(motion, pairs), **extra)


def timed_pairs(along: Any, pairs: Any, case: dict[str, Any]) -> dict[str, Any]:
    """The exact filter along the roads and on the pairwise chain, step by step in turn on the same routes (the
    same machine state for both: the before and after of issue 18 in one run), and the L1 distance of their
    posteriors."""
    obs = case["obs"]
    t_along, t_pairs, l1 = [], [], []
    for r in range(obs.shape[0]):
        along.reset(), pairs.reset()
        for m in range(obs.shape[1]):
            between = None if m == 0 else _between(case, r, m)
            t = time.perf_counter()
            a = along.step(obs[r, m], between)
            t_along.append(time.perf_counter() - t)
            t = time.perf_counter()
            p = pairs.step(obs[r, m], between)
            t_pairs.append(time.perf_counter() - t)
            l1.append(float(np.abs(a.probabilities - p.probabilities).sum()))
    ta, tp = np.array(t_along[2:]), np.array(t_pairs[2:])  # the first steps compile
    return {"along_seconds_per_step": float(np.median(ta)), "pairs_seconds_per_step": float(np.median(tp)),
            "speedup": float(np.median(tp) / np.median(ta)), "l1_max": max(l1)}


def _between(case: dict[str, Any], r: int, m: int) -> Any:
    """What was measured before observation ``m`` of route ``r`` (one value per transition model; one model: its)."""
    values = [b[r, m - 1] for b in case["between"]]
    return values[0] if len(values) == 1 else values


def _batch_between(case: dict[str, Any], routes: slice = slice(None), steps: slice = slice(None)) -> Any:
    values = [b[routes, steps] for b in case["between"]]
    return values[0] if len(values) == 1 else values


def timed_steps(filt: Any, case: dict[str, Any], reference: Any = None) -> dict[str, Any]:
    """``step()`` seconds: every step of every route after two warm-up steps; with a ``reference`` filter (the
    exact one) the L1 distance of the posteriors and the share of equal estimates, computed outside the timing."""
    obs = case["obs"]
    filt.reset()
    filt.step(obs[0, 0])
    filt.step(obs[0, 1], _between(case, 0, 1))  # compiles the kernels
    times = np.empty(obs.shape[:2])
    l1, agree, sparse = [], [], 0
    for r in range(obs.shape[0]):
        filt.reset()
        if reference is not None:
            reference.reset()
        for m in range(obs.shape[1]):
            between = None if m == 0 else _between(case, r, m)
            t = time.perf_counter()
            b = filt.step(obs[r, m], between)
            times[r, m] = time.perf_counter() - t
            sparse += bool(getattr(b, "is_sparse", False))
            if reference is not None:
                e = reference.step(obs[r, m], between)
                l1.append(float(np.abs(e.probabilities - b.probabilities).sum()))
                agree.append(e.argmax == b.argmax)
    out = {"seconds_per_step": float(np.median(times)), "mean_seconds_per_step": float(times.mean()),
           "last_seconds_per_step": float(np.median(times[:, -LOCALISED_TAIL:])), "sparse_steps": sparse / times.size}
    if reference is not None:
        out.update(l1_max=max(l1), l1_median=float(np.median(l1)), estimates_agree=float(np.mean(agree)))
    return out


def timed_batch(filt: Any, case: dict[str, Any]) -> float:
    """``run_batch`` seconds per step (all routes at once; best of 3 after a warm-up)."""
    obs, between = case["obs"], _batch_between(case)
    filt.run_batch(obs[:1, :2], _batch_between(case, slice(0, 1), slice(0, 1)))
    best = min(_wall(lambda: filt.run_batch(obs, between)) for _ in range(3))
    return best / (obs.shape[0] * obs.shape[1])


def streamed_arrays(filt: Any, graph: Any) -> list[np.ndarray]:
    """What one dense step must read: the belief, a likelihood per state, and the motion's arrays — the chain's
    CSR and weights, or for a motion stepped along the roads what :meth:`~mapfilter.along_road.RoadSetup.streamed`
    names (every row, as a step at the full reach reads them; the kernels and trees are a few KiB per run)."""
    c = filt.setup.chain
    road = getattr(filt.setup, "road", None)
    if road is not None:
        streamed = road.streamed() if hasattr(road, "streamed") else []
        return [np.full(c.n_states, 1.0 / c.n_states), _likelihood_like(graph), *streamed]
    arrays = [np.full(c.n_states, 1.0 / c.n_states), _likelihood_like(graph), c.indptr, c.indices, c.weight]
    if c.n_states != graph.n_states:
        arrays.append(c.loc)
    return arrays


def motion_size(filt: Any) -> dict[str, Any]:
    """The motion's size: its moves, and along the roads the crossings among them and the tables' MiB."""
    road = getattr(filt.setup, "road", None)
    if road is None:
        return {"n_transitions": filt.setup.chain.n_transitions, "representation": "pairs"}
    return {"n_transitions": road.n_moves, "n_crossing": road.n_crossing, "road_tables_mib": road.nbytes / 2**20,
            "representation": "along the roads"}


def histogram_rows(graph: Any, motion: str, case: dict[str, Any], long_case: dict[str, Any], q: float
                   ) -> dict[str, Any]:
    """Exact and active-set ``step()`` and ``run_batch`` of one motion model, the error between them, the bound."""
    t0 = time.perf_counter()
    exact = make_filter(graph, motion, q, exact=True)
    row: dict[str, Any] = {"setup_s": time.perf_counter() - t0, "n_filter_states": exact.setup.chain.n_states,
                           **motion_size(exact)}
    e = timed_steps(exact, case)
    row.update({f"exact_{k}": v for k, v in e.items()})
    row["exact_batch_seconds_per_step"] = timed_batch(exact, case)
    row["exact_peak_mib"] = peak_mib()  # the map and this one filter (the caller reset the peak)
    if active_supported():
        active = make_filter(graph, motion, q, exact=False)
        row.update(timed_steps(active, case, reference=exact))
        row["batch_seconds_per_step"] = timed_batch(active, case)
        loc = timed_steps(active, long_case)
        row["localised_seconds_per_step"] = loc["last_seconds_per_step"]
        row["localised_steps"] = int(long_case["obs"].shape[1])
        row["localised_sparse_steps"] = loc["sparse_steps"]
        row["active_threshold"] = active.active_threshold
        del active
    else:  # the filters of the before tree: their step() is the exact one
        row["seconds_per_step"], row["batch_seconds_per_step"] = e["seconds_per_step"], row["exact_batch_seconds_per_step"]
    row["streamed"] = streamed_arrays(exact, graph)
    return row


def particle_rows(graph: Any, motion: str, case: dict[str, Any], q: float, n_particles: int) -> dict[str, Any]:
    """``ParticleFilter.step()`` median seconds per step and ``run_batch`` seconds per step (best of 2)."""
    from mapfilter import ParticleFilter
    from observation_models import BSDModel

    kwargs = {} if motion == "uniform" else {"motion": _motion(motion)}
    pf = ParticleFilter(graph, BSDModel(q), n_particles, _transitions(motion), seed=0, **kwargs)
    out = timed_steps(pf, case)
    obs, between = case["obs"], _batch_between(case)
    pf.run_batch(obs[:1, :2], _batch_between(case, slice(0, 1), slice(0, 1)))
    best = min(_wall(lambda: pf.run_batch(obs, between)) for _ in range(2))
    return {"seconds_per_step": out["seconds_per_step"], "mean_seconds_per_step": out["mean_seconds_per_step"],
            "batch_seconds_per_step": best / (obs.shape[0] * obs.shape[1])}
# ======================================================================== end filter API


def _wall(fn: Callable[[], Any]) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _likelihood_like(graph: Any) -> np.ndarray:
    """(N,) float64 written to (an untouched ``np.empty`` would be read from the kernel's zero page, too fast)."""
    return np.full(graph.n_states, -1.5)


def _words(a: np.ndarray) -> np.ndarray:
    """The bytes of ``a`` as 8-byte words (the last < 8 bytes left out)."""
    raw = np.ascontiguousarray(a).reshape(-1).view(np.uint8)
    return raw[: raw.size // 8 * 8].view(np.uint64)


def stream_seconds(arrays: list[np.ndarray], repeat: int = 5) -> tuple[float, int]:
    """Best time to read every array once with numpy, and the bytes read.

    Each array is read as 8-byte words (``np.add.reduce`` of a uint64 view):
    reduced in its own type, numpy adds two-byte codes about 9× slower than it
    streams their bytes (measured), which made the bound of the along-road rows
    (uint16) that much looser than memory speed.
    """
    words = [_words(a) for a in arrays]
    for w in words:
        np.add.reduce(w, axis=None)  # page in
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        for w in words:
            np.add.reduce(w, axis=None)
        best = min(best, time.perf_counter() - t)
    return best, int(sum(np.asarray(a).nbytes for a in arrays))


# ---------------------------------------------------------------------------- memory
def _read_hwm_kib() -> int | None:
    try:
        m = re.search(r"VmHWM:\s+(\d+)\s+kB", Path("/proc/self/status").read_text())
        return int(m.group(1)) if m else None
    except OSError:
        return None


def allocator_env() -> dict[str, str]:
    """The C heap's settings from the environment (glibc's ``MALLOC_*``, e.g. ``MALLOC_MMAP_THRESHOLD_``): they set
    how much of what a build frees stays resident, so a run's memory figures are comparable only with the same."""
    return {k: v for k, v in sorted(os.environ.items()) if k.startswith("MALLOC_")}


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


def settle() -> bool:
    """Free what the stages before left: garbage, and the C heap's free pages (glibc's ``malloc_trim``, called here
    so that both trees of a comparison get it), so that a stage's peak counts from the memory in use and not from
    pages an earlier stage freed but the heap kept. False where the C library has no ``malloc_trim``."""
    import ctypes
    import ctypes.util

    gc.collect()
    name = ctypes.util.find_library("c")
    trim = getattr(ctypes.CDLL(name), "malloc_trim", None) if name else None
    if trim is None:
        return False
    trim(0)
    return True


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


def make_cases(graph: Any, motion: str, n_steps: int, seed: int = 0) -> dict[str, Any]:
    """Virtual users, simulated through the models: ROUTES × ``n_steps`` BSD bits at q = ACCURACY and exact binary
    turns; for odometry, walks on the dense map observed every 8–16 m with the distance measured."""
    from evaluation.simulate import dense_walks, random_routes
    from observation_models import BSDModel, TurnModel
    from observation_models.base import Moves
    from observation_models.odometry import OdometryModel

    rng = np.random.default_rng(seed)
    turns = TurnModel("binary", 0.0, TURN_THRESHOLD_DEG)
    if motion != "odometry":
        routes = random_routes(graph, ROUTES, n_steps, rng)
        src, dst = routes[:, :-1].reshape(-1), routes[:, 1:].reshape(-1)
        moves = Moves(graph, src, dst, np.linalg.norm(graph.xy[dst] - graph.xy[src], axis=1))
        obs = BSDModel(ACCURACY).simulate_many(routes, graph, rng)
        return {"obs": obs, "between": [turns.simulate(moves, rng).reshape(ROUTES, n_steps - 1)]}
    walks = dense_walks(graph, ROUTES, n_steps, rng)
    states = np.stack([w["states"] for w in walks])
    moves = Moves(graph, states[:, :-1].reshape(-1), states[:, 1:].reshape(-1),
                  np.concatenate([w["steps_m"] for w in walks]))
    obs = BSDModel(ACCURACY).simulate_many(states, graph, rng)
    odometry = OdometryModel(sigma_rel=ODOMETRY_NOISE, sigma_min_m=0.0).simulate(moves, rng)
    shape = (ROUTES, n_steps - 1)
    return {"obs": obs, "between": [np.minimum(odometry, 0.75 * ODOMETRY_REACH_M).reshape(shape),
                                    turns.simulate(moves, rng).reshape(shape)]}


def _long_case(graph: Any, motion: str) -> dict[str, Any]:
    """Routes of LOCALISED_STEPS steps, or of fewer where the map has no walk that long (a small dense city)."""
    from maps.errors import DataError

    n = LOCALISED_STEPS
    while True:
        try:
            return make_cases(graph, motion, n, seed=1)
        except DataError:
            if n <= STEPS:
                raise
            n = max(STEPS, n // 2)


def run_map(spec: dict[str, Any], methods: str = "all") -> dict[str, Any]:
    """Build one map and time every method on it (called in a fresh subprocess per map)."""
    t0 = time.perf_counter()
    import mapfilter  # noqa: F401
    import maps.build  # noqa: F401 - imports are not build time

    out: dict[str, Any] = {"spec": spec, "import_s": time.perf_counter() - t0, "peak_reset": reset_peak(),
                           "load_average_start": os.getloadavg()[0], "active_set": active_supported()}
    base = current_mib()
    t, cpu = time.perf_counter(), time.process_time()
    graph = build_map(spec)
    out.update(build_s=time.perf_counter() - t, build_cpu_s=time.process_time() - cpu, build_peak_mib=peak_mib(),
               rss_before_build_mib=base,
               n_states=graph.n_states, n_edges=graph.n_edges, name=spec_label(spec))
    out["settled"] = settle()  # every stage's peak below counts from here: the map and the libraries
    out["map_rss_mib"] = current_mib()
    _log(f"{out['name']}: {graph.n_states:,} states built in {out['build_s']:.1f} s, peak {out['build_peak_mib']:.0f} MiB")
    dense = spec["spacing"] <= DENSE_SPACING_M
    q = ACCURACY
    rows: dict[str, Any] = {}
    motions = ("uniform",) if methods == "uniform" else MOTIONS + (("odometry",) if dense else ())
    for motion in motions:
        case, long_case = make_cases(graph, motion, STEPS), _long_case(graph, motion)
        settle()
        r0 = current_mib()
        reset_peak()
        r = histogram_rows(graph, motion, case, long_case, q)
        r["rss_at_start_mib"] = r0  # the map, the cases, and what the rows before left in use
        r["peak_mib"] = peak_mib()  # map + this filter (+ the observation table) + the exact one beside it
        r["bound_s"], r["bound_bytes"] = stream_seconds(r.pop("streamed"))
        if motion == "odometry" and r.get("representation") == "along the roads" and along_road_supported():
            # after the peak: the pairwise filter's memory is not this row's
            r["versus_pairs"] = timed_pairs(make_filter(graph, motion, q, exact=True),
                                            make_filter(graph, motion, q, exact=True, pairs=True), case)
            gc.collect()
        if methods == "all" and motion in ("uniform", "odometry"):
            settle()
            reset_peak()
            r["particle"] = particle_rows(graph, motion, case, q, N_PARTICLES)
            r["particle"]["peak_mib"] = peak_mib()
        rows[motion] = r
        gc.collect()
        _log(f"  {motion}: step {r['seconds_per_step'] * 1e3:.2f} ms (exact {r['exact_seconds_per_step'] * 1e3:.2f}), "
             f"run_batch {r['batch_seconds_per_step'] * 1e3:.3f} ms, bound {r['bound_s'] * 1e3:.2f} ms")
    out["methods"] = rows
    # the peak of the whole process: each stage's (reset_peak also resets ru_maxrss on Linux)
    stage_peaks = [r["peak_mib"] for r in rows.values()] + [r["particle"]["peak_mib"] for r in rows.values()
                                                             if "particle" in r]
    out["process_peak_mib"] = max([out["build_peak_mib"], peak_mib()] + stage_peaks)
    out["total_s"] = time.perf_counter() - t0
    out["load_average_end"] = os.getloadavg()[0]  # other processes on the machine inflate wall times
    return out


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _subprocess(spec: dict[str, Any], methods: str, tree: Path | None = None) -> dict[str, Any]:
    """Run :func:`run_map` in a fresh interpreter (own peak RSS): with this tree's filters, or ``tree``'s."""
    root = REPO if tree is None else tree
    script = ["-m", "evaluation.benchmarks.bench_scale"] if tree is None else [str(Path(__file__).resolve())]
    cmd = [sys.executable, *script, "--worker", json.dumps(spec), "--methods", methods]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(root), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    proc = subprocess.run(cmd, cwd=root, env=env, stdout=subprocess.PIPE, text=True)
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


def _key(result: dict[str, Any]) -> tuple[Any, ...]:
    """Rows of two runs match on the map's definition (not its exact size, which the builder may change)."""
    spec = result["spec"]
    size = spec.get("states") if spec["kind"] == "synthetic" else Path(spec["path"]).name
    return spec["kind"], size, float(spec["spacing"])


def _ok(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    kinds = list(dict.fromkeys(r["name"] for r in results if "error" not in r))
    return sorted((r for r in results if "error" not in r), key=lambda r: (kinds.index(r["name"]), r["n_states"]))


def _times(result: dict[str, Any] | None) -> dict[str, float | None]:
    """The issue's eight figures of one map, from a run of this benchmark or of its first version (the before)."""
    if result is None:
        return {}
    m = result["methods"]
    u, n, o = m.get("uniform", {}), m.get("no-uturn", {}), m.get("odometry", {})
    particle = u.get("particle") or m.get("particle") or {}  # the first version kept the particle rows apart
    return {"step uniform": u.get("seconds_per_step"), "batch uniform": u.get("batch_seconds_per_step"),
            "step no-uturn": n.get("seconds_per_step"), "batch no-uturn": n.get("batch_seconds_per_step"),
            "step odometry": o.get("seconds_per_step"), "particle step": particle.get("seconds_per_step"),
            "particle batch": particle.get("batch_seconds_per_step"),
            "particle odometry": (o.get("particle") or {}).get("seconds_per_step", o.get("particle_seconds_per_step"))}


def _pair(before: float | None, after: float | None) -> str:
    if before is None:
        return _ms(after)
    if after is None:
        return f"{_ms(before)} → –"
    return f"{_ms(before)} → {_ms(after)}"


def tables(results: list[dict[str, Any]], before: list[dict[str, Any]] | None = None,
           before_label: str = "before") -> str:
    """The markdown tables: maps (build, memory); time per step before → after; the new filters in detail."""
    ok = _ok(results)
    lines = ["| map | states | transitions | build s (CPU s) | RSS before build MiB | build peak MiB | map RSS MiB |"
             " + histogram (uniform) peak MiB | + odometry peak MiB | odometry filter alone MiB | process peak MiB |"
             " load avg |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in ok:
        m = r["methods"]
        odo = m.get("odometry", {}).get("peak_mib")
        alone = m.get("odometry", {}).get("exact_peak_mib")
        alone_cell = "–" if alone is None else f"{alone - r['map_rss_mib']:,.0f}"
        cpu = f"{r['build_cpu_s']:.1f}" if "build_cpu_s" in r else "–"  # not recorded by the first runs
        peak = r.get("process_peak_mib")
        lines.append(f"| {r['name']} | {r['n_states']:,} | {r['n_edges']:,} | {r['build_s']:.1f} ({cpu}) |"
                     f" {r['rss_before_build_mib']:,.0f} | {r['build_peak_mib']:,.0f} |"
                     f" {r['map_rss_mib']:,.0f} | {m['uniform']['peak_mib']:,.0f} | {'–' if odo is None else f'{odo:,.0f}'} |"
                     f" {alone_cell} | {'–' if peak is None else f'{peak:,.0f}'} |"
                     f" {r['load_average_start']:.1f}–{r['load_average_end']:.1f} |")
    for r in results:
        if "error" in r:
            lines.append(f"| {r['spec']} | error: {r['error']} |")
    old = {_key(r): r for r in (before or []) if "error" not in r}
    arrow = f" ({before_label} → after)" if before else ""
    cols = ["step uniform", "batch uniform", "step no-uturn", "batch no-uturn", "step odometry", "particle step",
            "particle batch", "particle odometry"]
    which = (" the histogram filter at its default active-set threshold" if any(r.get("active_set") for r in ok)
             else " the exact histogram filter (these filters have no active set)")
    lines += ["", f"Time per step in ms{arrow}; `step()`: median over {ROUTES} routes × {STEPS} steps, `run_batch`: "
              f"all routes at once, best run / (routes × steps);{which}:", "",
              "| states | `step()` uniform | `run_batch` uniform | `step()` no-U-turn | `run_batch` no-U-turn |"
              " `step()` odometry | particle `step()` | particle `run_batch` | particle odometry |"
              " bound uniform / no-U-turn / odometry |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in ok:
        m = r["methods"]
        after, prev = _times(r), _times(old.get(_key(r)))
        bounds = " / ".join(_ms(m[k]["bound_s"]) if k in m else "–" for k in ("uniform", "no-uturn", "odometry"))
        cells = " | ".join(_pair(prev.get(c), after.get(c)) if before else _ms(after.get(c)) for c in cols)
        lines.append(f"| {r['n_states']:,} ({r['name']}) | {cells} | {bounds} |")
    ab = [(r, r["methods"]["odometry"]["versus_pairs"]) for r in ok
          if "versus_pairs" in r["methods"].get("odometry", {})]
    if ab:
        lines += ["", "The exact odometry step along the roads against the pairwise chain (the representation before "
                  "issue 18), stepped in turn on the same routes in the same process (ms, median; × the along-road "
                  "step's bound; L1: the largest distance between their posteriors):", "",
                  "| states | along the roads | pairs | speed-up | bound (along the roads) | L1 max |",
                  "|---|---|---|---|---|---|"]
        for r, x in ab:
            bound = r["methods"]["odometry"]["bound_s"]
            lines.append(f"| {r['n_states']:,} ({r['name']}) | {_cell(x['along_seconds_per_step'], bound)} |"
                         f" {_ms(x['pairs_seconds_per_step'])} | {x['speedup']:.1f}× | {_ms(bound)} |"
                         f" {x['l1_max']:.1e} |")
    if not any(r.get("active_set") for r in ok):
        return "\n".join(lines)
    lines += ["", "The histogram filter in detail (ms; × the bound of that motion): the exact filter "
              "(`active_threshold=0`) and the default active set on the same routes; `localised`: the last "
              f"{LOCALISED_TAIL} steps of {ROUTES} routes × {LOCALISED_STEPS}; L1: the largest distance between the "
              "two posteriors over every step; `on the active set`: the share of steps run on it:", "",
              "| states | motion | exact `step()` | `step()` | localised `step()` | exact `run_batch` | `run_batch` |"
              " L1 max | estimates equal | on the active set | bound |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in ok:
        for motion, x in r["methods"].items():
            if "exact_seconds_per_step" not in x or "l1_max" not in x:
                continue
            lines.append(f"| {r['n_states']:,} ({r['name']}) | {motion} | {_cell(x['exact_seconds_per_step'], x['bound_s'])} |"
                         f" {_cell(x['seconds_per_step'], x['bound_s'])} | {_ms(x['localised_seconds_per_step'])} |"
                         f" {_cell(x['exact_batch_seconds_per_step'], x['bound_s'])} |"
                         f" {_cell(x['batch_seconds_per_step'], x['bound_s'])} | {x['l1_max']:.1e} |"
                         f" {100 * x['estimates_agree']:.1f} % | {100 * x['sparse_steps']:.0f} % |"
                         f" {_ms(x['bound_s'])} |")
    return "\n".join(lines)


def plot(results: list[dict[str, Any]], target: Path, before: list[dict[str, Any]] | None = None) -> None:
    """Time per step against the number of states, log-log: a colour per method, a marker per kind of map
    (synthetic 10 m, dense synthetic, OSM), the bandwidth bounds dotted, the before run (if any) faded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from maps.atomic import save_figure

    def localised(r: dict[str, Any], motion: str) -> float | None:
        return r["methods"].get(motion, {}).get("localised_seconds_per_step")

    def bound(r: dict[str, Any], motion: str) -> float | None:
        return r["methods"].get(motion, {}).get("bound_s")

    series = {"step() uniform": (lambda r: _times(r)["step uniform"], "C0", "-"),
              "step() uniform, localised": (lambda r: localised(r, "uniform"), "C0", "-."),
              "run_batch uniform": (lambda r: _times(r)["batch uniform"], "C0", "--"),
              "step() no-U-turn": (lambda r: _times(r)["step no-uturn"], "C1", "-"),
              "run_batch no-U-turn": (lambda r: _times(r)["batch no-uturn"], "C1", "--"),
              "step() odometry": (lambda r: _times(r)["step odometry"], "C2", "-"),
              "step() odometry, localised": (lambda r: localised(r, "odometry"), "C2", "-."),
              "particle step()": (lambda r: _times(r)["particle step"], "C3", "-"),
              "bound uniform": (lambda r: bound(r, "uniform"), "C0", ":"),
              "bound odometry": (lambda r: bound(r, "odometry"), "C2", ":")}
    runs = [(_ok(results), 1.0)] + ([(_ok(before), 0.3)] if before else [])
    kinds = list(dict.fromkeys(r["name"] for run, _ in runs for r in run))
    markers = dict(zip(kinds, "osD^v<>"))
    fig, ax = plt.subplots(figsize=(8.5, 6))
    for run, alpha in runs:
        for _, (value, color, style) in series.items():
            for kind in kinds:
                pts = [(r["n_states"], value(r)) for r in sorted(run, key=lambda r: r["n_states"]) if r["name"] == kind]
                pts = [(x, y) for x, y in pts if y is not None]
                if pts:
                    x, y = zip(*pts)
                    ax.loglog(x, np.array(y) * 1e3, color=color, ls=style, marker=markers[kind], ms=4, lw=1.2,
                              alpha=alpha)
    ax.axhline(5.0, color="grey", lw=0.8, ls="-", alpha=0.5)
    ax.axhline(0.5, color="grey", lw=0.8, ls="-.", alpha=0.5)
    handles = [Line2D([], [], color=c, ls=st, label=lab) for lab, (_, c, st) in series.items()]
    handles += [Line2D([], [], color="k", ls="none", marker=markers[k], label=k) for k in kinds]
    if before:
        handles.append(Line2D([], [], color="k", alpha=0.3, label="before (faded)"))
    ax.legend(handles=handles, fontsize=7, ncol=2)
    ax.set_xlabel("states")
    ax.set_ylabel("time per step (ms)")
    ax.set_title(f"filter step cost ({ROUTES} routes × {STEPS} steps, BSD q = {ACCURACY}, binary turns)")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    save_figure(fig, target, dpi=120)
    plt.close(fig)


def _load(paths: list[str], what: str) -> list[dict[str, Any]]:
    from maps.errors import DataError

    results: list[dict[str, Any]] = []
    for p in paths:
        try:
            results += json.loads(Path(p).read_text())["results"]
        except (OSError, ValueError, KeyError) as exc:
            raise DataError(f"{what} {p}: not a bench_scale.json ({exc})") from None
    return results


def _write_report(out_dir: Path, results: list[dict[str, Any]], before: list[dict[str, Any]] | None, text: str
                  ) -> None:
    from maps.atomic import atomic_open

    with atomic_open(out_dir / "bench_scale.md") as fh:
        fh.write(text + "\n")
    plot(results, out_dir / "bench_scale.png", before)


def _sizes(values: list[str], option: str = "--sizes") -> list[int]:
    from maps.errors import DataError

    out = []
    for v in values:
        try:
            n = int(float(v))
        except ValueError:
            raise DataError(f"{option}: expected numbers of states (e.g. 1e6), got {v!r}") from None
        if n < 100:
            raise DataError(f"{option}: expected at least 100 states, got {v!r}")
        out.append(n)
    return out


#: ``--osm``: an extract (one that is not there is left out, with a note), or '' to leave it out
_osm_extract = ArgType(lambda t: InputPath(t) if t else t, "an OSM extract, or '' to leave it out", "file", InputPath)


@script("python -m evaluation.benchmarks.bench_scale")
def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print/write the results."""
    from maps.errors import DataError

    p = CommandParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", nargs="*", type=free_text, help="synthetic cities at 10 m, target numbers of states "
                   f"(default {' '.join(f'{s:g}' for s in DEFAULT_SIZES)})")
    p.add_argument("--dense-sizes", nargs="*", type=free_text, help=f"synthetic cities at {DENSE_SPACING_M:g} m "
                   f"(odometry rows; default {' '.join(f'{s:g}' for s in DEFAULT_DENSE_SIZES)})")
    p.add_argument("--big-sizes", nargs="*", type=free_text, default=[],
                   help="cities at 10 m built and stepped with uniform motion only")
    p.add_argument("--osm", type=_osm_extract, default=str(DEFAULT_OSM),
                   help="OSM extract for the 1 m dense map ('' to leave it out)")
    p.add_argument("--osm-spacing", type=positive_float, default=1.0)
    p.add_argument("--quick", action="store_true", help=f"small maps only ({QUICK_SIZES}, dense {QUICK_DENSE_SIZES}, no OSM)")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--out", type=output_dir, required=False, help="folder for bench_scale.json / .md / .png")
    p.add_argument("--tree", type=existing_dir, default=None, metavar="CHECKOUT",
                   help="time another checkout's filters (e.g. an unpacked 'git archive' of the commit before), with "
                        "this benchmark: the before of a comparison run in the same session")
    p.add_argument("--before", nargs="+", type=existing_file, default=None, metavar="JSON",
                   help="earlier runs' bench_scale.json: printed beside this run's, before → after")
    p.add_argument("--before-label", type=free_text, default="before",
                   help="what the before is, in the table's caption")
    p.add_argument("--from-json", nargs="+", type=existing_file, metavar="JSON",
                   help="print the tables and draw the plot of earlier runs' bench_scale.json files (together)")
    p.add_argument("--worker", type=free_text, help=argparse.SUPPRESS)
    p.add_argument("--methods", default="all", choices=("all", "uniform"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        print(json.dumps(run_map(json.loads(args.worker), args.methods)))
        return 0
    sizes = _sizes(args.sizes if args.sizes is not None else [str(s) for s in (QUICK_SIZES if args.quick else DEFAULT_SIZES)])
    dense = _sizes(args.dense_sizes if args.dense_sizes is not None else
                   [str(s) for s in (QUICK_DENSE_SIZES if args.quick else DEFAULT_DENSE_SIZES)], "--dense-sizes")
    big = _sizes(args.big_sizes, "--big-sizes")
    with OutputPlan() as plan:
        plan.declare_args(args)
        out_dir = Path(args.out) if args.out else None
        if out_dir is not None:  # declared before the work: none may overwrite a --before or --from-json file
            for name in ["bench_scale.md", "bench_scale.png"] + ([] if args.from_json else ["bench_scale.json"]):
                plan.file(out_dir / name, "--out", figure=name.endswith(".png"))
        before = _load(args.before, "--before") if args.before else None
        if args.from_json:
            results = _load(args.from_json, "--from-json")
            text = tables(results, before, args.before_label)
            print(text)
            if out_dir is not None:
                _write_report(out_dir, results, before, text)
            return 0
        tree = Path(args.tree).resolve() if args.tree else None
        if tree is not None and not (tree / "mapfilter" / "__init__.py").is_file():
            raise DataError(f"--tree {args.tree}: expected a checkout of the project (no mapfilter/__init__.py there)")
        specs: list[tuple[dict[str, Any], str]] = [
            ({"kind": "synthetic", "states": n, "spacing": 10.0, "seed": args.seed}, "all") for n in sizes]
        specs += [({"kind": "synthetic", "states": n, "spacing": DENSE_SPACING_M, "seed": args.seed}, "all")
                  for n in dense]
        osm_note = None
        if args.osm and not args.quick:
            if Path(args.osm).is_file():
                specs.append(({"kind": "osm", "path": str(Path(args.osm).resolve()), "spacing": args.osm_spacing},
                              "all"))
            else:
                osm_note = f"OSM extract {args.osm} not found: its dense map is left out"
                print(f"bench_scale: {osm_note}", file=sys.stderr)
        specs += [({"kind": "synthetic", "states": n, "spacing": 10.0, "seed": args.seed}, "uniform") for n in big]
        from tqdm import tqdm

        from maps.synthetic import synthetic_city

        synthetic_city(seed=0)  # fills numba's on-disk cache: build times exclude the one-off compilation
        t0 = time.perf_counter()
        results = [_subprocess(spec, methods, tree) for spec, methods in tqdm(specs, desc="maps", unit="map")]
        text = tables(results, before, args.before_label)
        print(text)
        payload = {"setting": {"routes": ROUTES, "steps": STEPS, "localised_steps": LOCALISED_STEPS,
                               "bsd_accuracy": ACCURACY, "turns": "binary", "turn_threshold_deg": TURN_THRESHOLD_DEG,
                               "particles": N_PARTICLES, "dense_spacing_m": DENSE_SPACING_M,
                               "odometry_reach_m": ODOMETRY_REACH_M, "odometry_noise": ODOMETRY_NOISE},
                   "filters": str(tree) if tree else "this tree",
                   "machine": {"cpus": os.cpu_count(), "load_average": os.getloadavg(), "allocator": allocator_env()},
                   "osm_note": osm_note, "total_s": time.perf_counter() - t0, "results": results}
        if out_dir is not None:
            from maps.atomic import write_json

            write_json(out_dir / "bench_scale.json", payload)
            _write_report(out_dir, results, before, text)
            print(f"wrote {out_dir}/bench_scale.json, .md and .png")
        return 0 if all("error" not in r for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
