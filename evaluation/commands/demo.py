"""``mapfilter demo``: the whole pipeline on the project's own synthetic city.

Generates the city, builds its location graph with BSDs, lets virtual users
walk random routes observing bits at classifier accuracy α, and localises them
with every available method (the exact route search and the filters), writing
the map, the numbers and the plots to one folder.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from evaluation.arguments import classifier_accuracy, int_in, output_dir, positive_int, seed
from evaluation.routes.evaluate import evaluate_task, simulated_task_on_graph
from evaluation.routes.methods import available_methods, method_names
from evaluation.routes.plots import plot_accuracy_curves
from maps.atomic import write_json
from maps.errors import DataError
from maps.turns import TURN_MODES

NAME = "demo"
HELP = "Run the pipeline on the built-in synthetic city (no data needed): map, virtual users, all methods."


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter demo``."""
    p.add_argument("--out", type=output_dir, default="mapfilter-demo", help="output folder (default: ./mapfilter-demo)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the city and of the virtual users")
    p.add_argument("--routes", type=positive_int, default=100)
    p.add_argument("--length", type=int_in(2), default=30)
    p.add_argument("--alpha", type=classifier_accuracy, default=0.8, help="simulated classifier accuracy")
    p.add_argument("--turns", default="lr", choices=TURN_MODES)
    p.add_argument("--methods", type=method_names, default=None,
                   help="comma-separated methods (default: all available)")


def run(args: argparse.Namespace) -> int:
    """Build the city, simulate, localise, write ``map.npz``, ``map.png``, ``demo.json``, ``demo.png``."""
    from maps.plot import plot_map
    from maps.synthetic import synthetic_city

    if args.routes < 1 or args.length < 2:
        raise DataError("--routes must be >= 1 and --length >= 2")
    out = Path(args.out)
    methods = available_methods() if args.methods is None else [m for m in args.methods.split(",") if m]
    graph = synthetic_city(seed=args.seed)
    graph.save(out / "map.npz")
    plot_map(graph, out / "map.png")
    print(f"synthetic city (seed {args.seed}): {graph.n_states} states, {graph.n_edges} edges -> {out / 'map.npz'}")
    task = simulated_task_on_graph(graph, args.alpha, args.turns, args.routes, args.length, args.seed)
    # compile the numba kernels first (cached on disk after the first run) so the timings below are the methods'
    warm = simulated_task_on_graph(graph, args.alpha, args.turns, 2, args.length, args.seed + 1)
    for method in methods:
        evaluate_task(warm, method, graph.name, warm.tables[0].source)
    curves, summary = {}, {}
    for method in methods:
        payload = evaluate_task(task, method, graph.name, task.tables[0].source).payload
        curves[method] = payload["top1"]
        summary[method] = payload
    steps = [s for s in (5, 10, 20, 30, 40) if s <= args.length]
    print(f"{args.routes} virtual users, α = {args.alpha}, turns {args.turns}: top-1 current location (%)")
    print(f"{'method':10s} " + " ".join(f"L={s:<4d}" for s in steps) + "  ms/route")
    for method, payload in summary.items():
        print(f"{method:10s} " + " ".join(f"{100 * payload['top1'][s - 1]:6.1f}" for s in steps)
              + f"  {payload['seconds_per_route'] * 1e3:8.2f}")
    write_json(out / "demo.json", {"map": str(out / "map.npz"), "alpha": args.alpha, "turns": args.turns,
                                   "n_routes": args.routes, "results": summary})
    plot_accuracy_curves(curves, list(range(1, args.length + 1)),
                         f"synthetic city · α = {args.alpha} · turns {args.turns} · {args.routes} routes",
                         out / "demo.png")
    print(f"wrote {out / 'demo.json'} and {out / 'demo.png'}")
    return 0
