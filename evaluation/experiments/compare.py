"""``compare``: the same routes and observations through every method — the filter-vs-exhaustive study.

Methods: ``hamming`` (exact exhaustive search), ``thesis`` (BK-tree matcher),
and the filters ``viterbi``, ``bayes``, ``particle`` when they are registered.
Methods run one after another in one process by default (``--workers 1``) so
the times per route are comparable.
"""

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
from evaluation.routes.methods import available_methods
from maps.atomic import atomic_open, write_json

NAME = "compare"
FIGURE = "compare"
HELP = "Same routes through hamming, thesis, viterbi, bayes, particle: accuracy curves and time per route."
METHODS = ("hamming", "thesis", "viterbi", "bayes", "particle")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common_arguments(p, methods=None)
    p.add_argument("--methods", type=text, default=None, help=f"comma-separated (default: those of {','.join(METHODS)} available)")
    p.set_defaults(workers=1)


def run(args: argparse.Namespace) -> dict[str, Any]:
    check_common(args)
    methods = ([m for m in METHODS if m in available_methods()] if args.methods is None
               else method_list(args.methods))
    graph = load_map(args.map, need_turns=args.turns != "none")
    conds = [Condition(label=m, alpha=args.alpha, turn_mode=args.turns, method=m, n_routes=args.routes,
                       length=args.length, seed=args.seed,
                       options=method_options(args, methods), **sensor_specs(args)) for m in methods]
    title = f"{graph.name} · α = {args.alpha:g} · turns {args.turns} · {args.routes} routes"
    curves = run_and_plot(args, graph, conds, conds[0], NAME, title)
    out = Path(args.out)
    with atomic_open(out / f"{NAME}.md") as fh:
        fh.write(table_markdown(curves))
    # compare.json has exactly this schema; everything else goes to compare_details.json
    keys = ("route_length", "top1", "localised", "seconds_per_route")
    write_result(out, f"{NAME}_details", {"experiment": NAME, "map": str(args.map), "seed": args.seed,
                                          "curves": curves})
    payload = {"map": str(args.map), "alpha": args.alpha, "turns": args.turns, "n_routes": args.routes,
               "curves": {m: {k: c[k] for k in keys} for m, c in curves.items()}}
    write_json(out / f"{NAME}.json", payload)
    print(table_markdown(curves))
    return payload


def table_markdown(curves: dict[str, dict[str, Any]], at: tuple[int, ...] = (5, 10, 20, 40)) -> str:
    """One Markdown table: top-1 and localised at a few route lengths, and time per route."""
    n = len(next(iter(curves.values()))["route_length"])
    at = tuple(a for a in at if a <= n)
    head = ("| method | " + " | ".join(f"top-1 L={a}" for a in at) + " | " + " | ".join(f"localised L={a}" for a in at)
            + " | ms / route |")
    rows = [head, "|" + "---|" * (2 + 2 * len(at))]
    for name, c in curves.items():
        rows.append(f"| {name} | " + " | ".join(f"{100 * c['top1'][a - 1]:.1f}" for a in at) + " | "
                    + " | ".join(f"{100 * c['localised'][a - 1]:.1f}" for a in at)
                    + f" | {1e3 * c['seconds_per_route']:.2f} |")
    return "\n".join(rows) + "\n"
