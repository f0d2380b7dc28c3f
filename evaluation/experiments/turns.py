"""``turns`` (thesis Fig. 6.10): turns only (binary, left/right), BSD only, BSD + binary, BSD + left/right."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from evaluation.experiments.runner import (
    ALL_BITS,
    NO_BITS,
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

NAME = "turns"
FIGURE = "6.10"
HELP = "Fig. 6.10: turns only (binary, left/right), BSD only, BSD + binary turns, BSD + left/right turns."

# label → (bits used, turn mode)
SETTINGS: dict[str, tuple[tuple[bool, ...], str]] = {
    "turns only (binary)": (NO_BITS, "binary"),
    "turns only (left/right)": (NO_BITS, "lr"),
    "BSD only": (ALL_BITS, "none"),
    "BSD + binary turns": (ALL_BITS, "binary"),
    "BSD + left/right turns": (ALL_BITS, "lr"),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common_arguments(p, turns=None)


def run(args: argparse.Namespace) -> dict[str, Any]:
    check_common(args)
    (method,) = method_list(args.methods, single=True)
    graph = load_map(args.map, need_turns=True)
    conds = [Condition(label=label, alpha=args.alpha, turn_mode=mode, bits=bits, method=method,
                       n_routes=args.routes, length=args.length, seed=args.seed,
                       options=method_options(args, [method]), **sensor_specs(args))
             for label, (bits, mode) in SETTINGS.items()]
    title = f"Fig {FIGURE} · {graph.name} · {method} · α = {args.alpha:g} · {args.routes} routes"
    curves = run_and_plot(args, graph, conds, conds[-1], NAME, title)
    out = Path(args.out)
    payload = {"experiment": NAME, "figure": FIGURE, "map": str(args.map), "alpha": args.alpha, "method": method,
               "n_routes": args.routes, "seed": args.seed, "curves": curves}
    write_result(out, NAME, payload)
    return payload
