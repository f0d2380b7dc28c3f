"""Benchmark: steps per second of the histogram filter (numba and plain numpy), the particle filter and
the Viterbi matcher, side by side in one run on one area.

A *step* is one observation of one route absorbed by one filter. The histogram
filter runs all routes in one numba kernel (``prange`` over routes); the goal
is ≥ 100,000 steps/s on a 5,000-state map (the 500 × 40 evaluation in < 0.2 s).

Run::

    python -m evaluation.benchmarks.bench_filters --dataset ../shared/data/streetlearn/unionsquare5k
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from evaluation.arguments import CommandParser, existing_dir, output_file, positive_int
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from mapfilter import HistogramFilter, NoUTurn, NumpyHistogramFilter, ParticleFilter, ViterbiMatcher
from maps.atomic import write_json
from maps.turns import route_turns
from observation_models import BSDModel, TurnModel


def _timed(fn: Callable[[], Any], repeat: int = 3) -> tuple[float, float]:
    """Best wall time and the CPU time (all threads) of that run: on a shared machine the CPU time
    shows what the code costs when other processes take the cores."""
    best, cpu = np.inf, np.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall, used = time.perf_counter() - t0, time.process_time() - c0
        if wall < best:
            best, cpu = wall, used
    return best, cpu


def load_case(dataset: str | None, n_routes: int) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, str]:
    """Graph, routes, observed bits and binary turns (published test routes, or virtual users)."""
    if dataset:
        from maps.streetlearn import StreetLearnArea

        area = StreetLearnArea(dataset)
        g, routes = area.graph, area.test_routes[:n_routes]
        obs = area.observations("bsd:resnet18").query[routes]
        name = area.name
    else:
        from evaluation.simulate import random_routes
        from maps.synthetic import synthetic_city

        g = synthetic_city(seed=0)
        rng = np.random.default_rng(0)
        routes = random_routes(g, n_routes, 40, rng)
        obs = BSDModel(0.8).simulate_many(routes, g, rng)
        name = g.name
    turns = np.stack([route_turns(g.heading, r, "binary", 30) for r in routes]).astype(np.int64)
    return g, routes, obs, turns, name


def run(dataset: str | None, n_routes: int = 500, numpy_routes: int = 10, particle_routes: int = 50,
        particles: int = 2000) -> dict[str, Any]:
    g, routes, obs, turns, name = load_case(dataset, n_routes)
    n_steps = routes.shape[1]
    model, tm = BSDModel(0.8), TurnModel("binary", 0.0, 30)
    rows: dict[str, dict[str, float]] = {}

    def record(label: str, routes_done: int, timing: tuple[float, float]) -> None:
        seconds, cpu = timing
        steps = routes_done * n_steps
        rows[label] = {"routes": routes_done, "seconds": seconds, "cpu_seconds": cpu, "steps_per_s": steps / seconds,
                       "steps_per_cpu_s": steps / max(cpu, 1e-9)}

    for label, motion in (("histogram numba (uniform)", None), ("histogram numba (no-uturn)", NoUTurn())):
        hf = HistogramFilter(g, model, tm, motion)
        hf.run_batch(obs[:2], turns[:2])  # compile
        record(label, len(routes), _timed(lambda hf=hf: hf.run_batch(obs, turns)))
    ref = NumpyHistogramFilter(g, model, tm)
    k = min(numpy_routes, len(routes))
    record("histogram numpy (uniform)", k, _timed(lambda: [ref.run_route(obs[r], turns[r]) for r in range(k)], 1))
    pf = ParticleFilter(g, model, particles, tm, seed=0)
    pf.run_batch(obs[:1, :3], turns[:1, :2])
    k = min(particle_routes, len(routes))
    record(f"particle filter ({particles} particles)", k, _timed(lambda: pf.run_batch(obs[:k], turns[:k]), 1))
    vm = ViterbiMatcher(g, model, tm)
    vm.match_batch(obs[:2], turns[:2])
    record("viterbi (best route at every length)", len(routes), _timed(lambda: vm.match_batch(obs, turns), 1))
    ratio = rows["histogram numba (uniform)"]["steps_per_s"] / rows["histogram numpy (uniform)"]["steps_per_s"]
    return {"area": name, "n_states": g.n_states, "n_edges": g.n_edges, "route_length": n_steps, "methods": rows,
            "numba_over_numpy": ratio}


@script("python -m evaluation.benchmarks.bench_filters")
def main(argv: list[str] | None = None) -> int:
    p = CommandParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=existing_dir, help="StreetLearn area folder (default: the synthetic city)")
    p.add_argument("--routes", type=positive_int, default=500)
    p.add_argument("--particles", type=positive_int, default=2000)
    p.add_argument("--json", type=output_file, help="write the figures here")
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        out = run(args.dataset, args.routes, particles=args.particles)
        print(f"{out['area']}: {out['n_states']} states, {out['n_edges']} edges, routes of {out['route_length']}")
        print(f"{'method':42s} {'routes':>7s} {'seconds':>9s} {'steps/s':>12s} {'steps/CPU-s':>12s}")
        for label, row in out["methods"].items():
            print(f"{label:42s} {row['routes']:7d} {row['seconds']:9.3f} {row['steps_per_s']:12,.0f} "
                  f"{row['steps_per_cpu_s']:12,.0f}")
        print(f"numba / numpy (same filter): {out['numba_over_numpy']:.0f}x")
        if args.json:
            write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
