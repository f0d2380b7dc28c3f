"""Benchmark: the exact route search on 500 published routes × 40 steps.

Side by side in one run: this project's numba kernel against a direct port of
the published MATLAB algorithm (route matrix, per-candidate loops) in plain
Python/numpy on a few routes, and against the published MATLAB code's timings
in GNU Octave on this kind of 2-core machine (about 10 s per route with turns,
73 s without; measured outside this script, quoted).

Usage::

    python -m evaluation.benchmarks.bench_route_search ../shared/data/streetlearn/unionsquare5k [--naive-routes 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from evaluation.arguments import CommandParser, existing_dir, integer, text
from evaluation.exits import script
from mapfilter.route_search import HammingRouteMatcher
from maps.location_graph import LocationGraph
from maps.streetlearn import StreetLearnArea
from maps.turns import binary_turns, heading_change

OCTAVE_SECONDS_PER_ROUTE = {"binary": 10.0, "none": 73.0}


def naive_search(graph: LocationGraph, obs: np.ndarray, turns: np.ndarray | None, threshold: float = 30.0) -> list:
    """Direct port of the published search: a route matrix extended row by row."""
    succ = [graph.successors(i).tolist() for i in range(graph.n_states)]
    routes = np.arange(graph.n_states)[:, None]
    dist = np.zeros(graph.n_states)
    best = []
    for m in range(obs.shape[0]):
        if m > 0:
            rows, d = [], []
            for i in range(routes.shape[0]):
                for t in succ[routes[i, -1]]:
                    if t not in routes[i]:
                        rows.append(np.append(routes[i], t))
                        d.append(dist[i])
            routes, dist = np.array(rows, dtype=np.int64).reshape(-1, m + 1), np.array(d, dtype=np.float64)
            if turns is not None:
                code = binary_turns(heading_change(graph.heading[routes[:, -2]], graph.heading[routes[:, -1]]),
                                    threshold)
                keep = code == turns[m - 1]
                routes, dist = routes[keep], dist[keep]
        for i in range(routes.shape[0]):  # per-candidate loop, as published
            dist[i] += int(np.sum(graph.bsd[routes[i, -1]] != obs[m]))
        order = np.argsort(dist, kind="stable")
        routes, dist = routes[order], dist[order]
        best.append(routes[0].copy() if len(routes) else np.zeros(0, dtype=np.int64))
    return best


@script("python -m evaluation.benchmarks.bench_route_search")
def main(argv: list[str] | None = None) -> None:
    """Run the benchmark and print seconds per route and the speed-up ratios."""
    ap = CommandParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=existing_dir)
    ap.add_argument("--observations", type=text, default="bsd:resnet18")
    ap.add_argument("--naive-routes", type=integer, default=2, help="routes timed with the naive port (it is slow)")
    args = ap.parse_args(argv)
    area = StreetLearnArea(args.dataset)
    graph, routes = area.graph, area.test_routes
    obs = area.observations(args.observations).query[routes]
    turns = area.published_turns(30).astype(np.int64)
    matcher = HammingRouteMatcher(graph)
    matcher.search_many(obs[:2], turns[:2], "binary", progress=False)  # compile
    print(f"{area.name}: {routes.shape[0]} routes × {routes.shape[1]} steps, {graph.n_states} states")
    print(f"{'turns':8s} {'numba s/route':>14s} {'naive s/route':>14s} {'naive/numba':>12s} "
          f"{'Octave s/route':>15s} {'Octave/numba':>13s}")
    for mode in ("binary", "none"):
        t0 = time.perf_counter()
        best, _ = matcher.search_many(obs, turns, mode, progress=False)
        fast = (time.perf_counter() - t0) / routes.shape[0]
        k = max(args.naive_routes, 1)
        t0 = time.perf_counter()
        for r in range(k):
            naive = naive_search(graph, obs[r], turns[r] if mode == "binary" else None)
            assert np.array_equal(naive[-1], best[r, -1]), "naive port and kernel disagree"
        slow = (time.perf_counter() - t0) / k
        octave = OCTAVE_SECONDS_PER_ROUTE[mode]
        print(f"{mode:8s} {fast:14.4f} {slow:14.3f} {slow / fast:12.0f} {octave:15.1f} {octave / fast:13.0f}")


if __name__ == "__main__":
    main()
