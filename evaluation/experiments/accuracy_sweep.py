"""``accuracy-sweep`` (thesis Fig. 5.15): % of routes localised against route length for α = 0.5 … 1.0."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from evaluation.arguments import text
from evaluation.experiments.runner import (
    Condition,
    add_common_arguments,
    check_alpha,
    check_common,
    load_map,
    method_list,
    method_options,
    parse_floats,
    run_and_plot,
    sensor_specs,
    write_result,
)

NAME = "accuracy-sweep"
FIGURE = "5.15"
HELP = "Fig. 5.15: % localised vs route length for classifier accuracies α = 0.5 … 1.0."


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common_arguments(p, alpha=False)
    p.add_argument("--alphas", type=text, default="0.5,0.6,0.7,0.8,0.9,1.0", help="comma-separated accuracies")


def run(args: argparse.Namespace) -> dict[str, Any]:
    check_common(args)
    alphas = [check_alpha(a) for a in parse_floats(args.alphas, "--alphas")]
    methods = method_list(args.methods)
    graph = load_map(args.map, need_turns=args.turns != "none")
    conds = [Condition(label=f"{m} α={a:g}" if len(methods) > 1 else f"α={a:g}", alpha=a, turn_mode=args.turns,
                       method=m, n_routes=args.routes, length=args.length, seed=args.seed,
                       options=method_options(args, methods), **sensor_specs(args))
             for m in methods for a in alphas]
    title = f"Fig {FIGURE} · {graph.name} · turns {args.turns} · {args.routes} routes"
    curves = run_and_plot(args, graph, conds, conds[0], NAME, title)
    out = Path(args.out)
    payload = {"experiment": NAME, "figure": FIGURE, "map": str(args.map), "turns": args.turns,
               "n_routes": args.routes, "seed": args.seed, "alphas": alphas, "curves": curves}
    write_result(out, NAME, payload)
    return payload
