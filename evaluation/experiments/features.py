"""``features`` (thesis Fig. 5.16): which BSD bits matter.

Front junction only / junctions only / gaps only / all four, at α ∈ {1.0, 0.8, 0.6},
on every map given (``--map`` repeated, one per city). Unused bits are zeroed in
the map and in the observations, so every method runs unchanged.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from evaluation.arguments import text
from evaluation.experiments.runner import (
    ALL_BITS,
    Condition,
    add_common_arguments,
    check_alpha,
    check_common,
    load_map,
    method_list,
    method_options,
    parse_floats,
    run_conditions,
    save_condition_routes,
    sensor_specs,
    write_result,
)
from evaluation.parallel import Runner

NAME = "features"
FIGURE = "5.16"
HELP = "Fig. 5.16: front junction only / junctions only / gaps only / all four bits, α ∈ {1.0, 0.8, 0.6}, per city."

# order F R B L
FEATURE_SETS: dict[str, tuple[bool, ...]] = {
    "front junction": (True, False, False, False),
    "junctions": (True, False, True, False),
    "gaps": (False, True, False, True),
    "all four": ALL_BITS,
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common_arguments(p, alpha=False, many_maps=True)
    p.add_argument("--alphas", type=text, default="1.0,0.8,0.6", help="comma-separated accuracies (default 1.0,0.8,0.6)")


def run(args: argparse.Namespace) -> dict[str, Any]:
    check_common(args)
    maps = args.map if isinstance(args.map, list) else [args.map]
    alphas = [check_alpha(a) for a in parse_floats(args.alphas, "--alphas")]
    (method,) = method_list(args.methods, single=True)
    graphs = [load_map(m, need_turns=args.turns != "none") for m in maps]
    out = Path(args.out)
    conds = [Condition(label=f"{fs} α={a:g}", alpha=a, turn_mode=args.turns, bits=bits, method=method,
                       n_routes=args.routes, length=args.length, seed=args.seed,
                       options=method_options(args, [method]), **sensor_specs(args))
             for a in alphas for fs, bits in FEATURE_SETS.items()]
    per_map: dict[str, Any] = {}
    with Runner(args.workers, args.scheduler) as runner:
        for path, graph in zip(maps, graphs):
            name = graph.name
            save_condition_routes(graph, conds[0], out / f"routes_{name}.npz")
            curves = run_conditions(path, conds, runner, desc=f"{NAME} {name}")
            title = f"Fig {FIGURE} · {name} · {method} · turns {args.turns} · {args.routes} routes"
            plot_features(curves, alphas, "localised", title, out / f"{NAME}_{name}.png")
            plot_features(curves, alphas, "top1", title, out / f"{NAME}_{name}_top1.png")
            per_map[name] = {"map": str(path), "png": f"{NAME}_{name}.png", "curves": curves}
    payload = {"experiment": NAME, "figure": FIGURE, "turns": args.turns, "method": method, "alphas": alphas,
               "n_routes": args.routes, "seed": args.seed,
               "feature_sets": {k: [int(b) for b in v] for k, v in FEATURE_SETS.items()}, "maps": per_map}
    write_result(out, NAME, payload)
    return payload


def plot_features(curves: dict[str, dict[str, Any]], alphas: list[float], key: str, title: str, target: Path) -> None:
    """Colour = feature set, line style = α (solid, dashed, dotted, …)."""
    import matplotlib.pyplot as plt

    from maps.atomic import save_figure

    styles = ["-", "--", ":", "-."]
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for j, fs in enumerate(FEATURE_SETS):
        for i, a in enumerate(alphas):
            c = curves[f"{fs} α={a:g}"]
            ax.plot(c["route_length"], [100 * v for v in c[key]], color=f"C{j}", linestyle=styles[i % len(styles)],
                    linewidth=1.6, label=f"{fs} α={a:g}")
    ax.set_xlabel("route length (locations)")
    ax.set_ylabel("localised (%)" if key == "localised" else "top-1 accuracy (%)")
    ax.set_ylim(0, 100)
    ax.set_xlim(1, max(c["route_length"]))
    ax.grid(True, alpha=0.3)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="upper left", ncol=2)
    fig.tight_layout()
    save_figure(fig, target, dpi=120)
    plt.close(fig)
