"""``routes`` (thesis Fig. 6.11): the curves with 100 … 500 test routes (how many virtual users are enough)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from evaluation.arguments import text
from evaluation.experiments.runner import (
    Condition,
    add_common_arguments,
    check_common,
    load_map,
    method_list,
    method_options,
    run_and_plot,
    sensor_specs,
    write_result,
)
from maps.errors import DataError

NAME = "routes"
FIGURE = "6.11"
HELP = "Fig. 6.11: % localised vs route length with 100, 200, … 500 test routes."


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common_arguments(p)
    p.add_argument("--counts", type=text, default="100,200,300,400,500", help="comma-separated numbers of test routes")


def run(args: argparse.Namespace) -> dict[str, Any]:
    check_common(args)
    try:
        counts = [int(c) for c in args.counts.split(",") if c.strip()]
    except ValueError as exc:
        raise DataError(f"--counts {args.counts!r}: expected comma-separated integers") from exc
    if not counts or min(counts) < 1:
        raise DataError(f"--counts {args.counts!r}: expected positive integers")
    (method,) = method_list(args.methods, single=True)
    graph = load_map(args.map, need_turns=args.turns != "none")
    conds = [Condition(label=f"{n} routes", alpha=args.alpha, turn_mode=args.turns, method=method, n_routes=n,
                       length=args.length, seed=args.seed,
                       options=method_options(args, [method]), **sensor_specs(args)) for n in counts]
    title = f"Fig {FIGURE} · {graph.name} · {method} · α = {args.alpha:g} · turns {args.turns}"
    curves = run_and_plot(args, graph, conds, conds[counts.index(max(counts))], NAME, title)
    out = Path(args.out)
    payload = {"experiment": NAME, "figure": FIGURE, "map": str(args.map), "alpha": args.alpha, "turns": args.turns,
               "method": method, "counts": counts, "seed": args.seed, "curves": curves}
    write_result(out, NAME, payload)
    return payload
