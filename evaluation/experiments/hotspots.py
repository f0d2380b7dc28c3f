"""``hotspots`` (thesis Fig. 6.12): the posterior over the map as a route goes on.

Images of the posterior at L = 2, 24, 48 (bright = probable), with the true
position marked, and an animated GIF over the whole route. The posterior is
:class:`mapfilter.HistogramFilter`'s (uniform successors, the users' own
observation models, hard turn constraints), the virtual users simulated
through the models. Over ``--routes`` routes the MAP estimate gives the
usual top-1 / localised curves.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.arguments import non_negative_int, positive_float, text
from evaluation.experiments.runner import (
    Condition,
    add_common_arguments,
    cached_graph,
    check_common,
    load_map,
    masked_task,
    save_condition_routes,
    sensor_specs,
    write_result,
)
from evaluation.parallel import Runner
from evaluation.routes.metrics import localisation, top1_current
from evaluation.routes.plots import plot_accuracy_curves
from maps.atomic import atomic_path, save_figure
from maps.errors import DataError
from maps.location_graph import LocationGraph

NAME = "hotspots"
FIGURE = "6.12"
HELP = "Fig. 6.12: posterior over the map at L = 2, 24, 48 (PNG) and an animated GIF of a whole route."
SNAPSHOTS = (2, 24, 48)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common_arguments(p, methods=None, routes=20, length=50, options=False)
    p.set_defaults(workers=1)
    p.add_argument("--snapshots", type=text, default=",".join(map(str, SNAPSHOTS)), help="route lengths to image")
    p.add_argument("--route-index", type=non_negative_int, default=0, help="which route to image")
    p.add_argument("--gif-fps", type=positive_float, default=4.0)


def route_posteriors(map_path: str, cond: Condition, route_index: int, keep: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """One route (a picklable job): MAP estimates (L,) and, if ``keep``, the (L, N) posteriors."""
    from mapfilter.histogram import HistogramFilter
    from observation_models import TurnModel

    graph = cached_graph(map_path)
    task = masked_task(graph, cond)
    assert task.observation_models is not None and task.observed is not None
    trans = [] if task.turn_mode == "none" else [TurnModel(task.turn_mode, 0.0, task.turn_threshold)]
    hf = HistogramFilter(graph, task.observation_models, trans + list(task.transition_models))
    models = hf.observation_models
    obs = [m.item(b, route_index, step) for step in range(task.routes.shape[1]) for m, b in zip(models, task.observed)]
    n_obs = len(models)
    steps = [obs[i:i + n_obs] for i in range(0, len(obs), n_obs)]
    between_all = [task.turns, *task.between] if trans else list(task.between)
    between = None if not hf.transition_models else [
        [b[route_index][m] for b in between_all] for m in range(task.routes.shape[1] - 1)]
    beliefs = hf.run([s[0] if n_obs == 1 else s for s in steps],
                     None if between is None else [v[0] if len(v) == 1 else v for v in between])
    post = np.stack([b.probabilities for b in beliefs])
    return post.argmax(axis=1), (post if keep else None)


def location_mass(graph: LocationGraph, post: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Posterior summed over the directions of each location: (unique xy (K, 2), mass (..., K))."""
    xy, inverse = np.unique(np.round(graph.xy, 2), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    mass = np.zeros(post.shape[:-1] + (xy.shape[0],))
    np.add.at(mass.reshape(-1, xy.shape[0]), (slice(None), inverse), post.reshape(-1, post.shape[-1]))
    return xy, mass


def _draw(ax: Any, graph: LocationGraph, xy: np.ndarray, mass: np.ndarray, true_state: int, title: str) -> None:
    logm = np.log10(np.maximum(mass, 1e-12))
    order = np.argsort(logm)  # draw the probable places on top
    ax.scatter(xy[:, 0], xy[:, 1], c="#404040", s=2, linewidths=0)  # the streets
    keep = order[logm[order] > logm.max() - 6]
    order = keep
    ax.scatter(xy[order, 0], xy[order, 1], c=logm[order], s=6, cmap="inferno", vmin=max(logm.max() - 6, -12),
               vmax=logm.max(), linewidths=0)
    t = graph.xy[true_state]
    ax.scatter([t[0]], [t[1]], s=80, facecolors="none", edgecolors="cyan", linewidths=1.5)
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_facecolor("black")


def run(args: argparse.Namespace) -> dict[str, Any]:
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    check_common(args)
    try:
        snaps = [int(s) for s in args.snapshots.split(",") if s.strip()]
    except ValueError as exc:
        raise DataError(f"--snapshots {args.snapshots!r}: expected comma-separated route lengths") from exc
    if not snaps or min(snaps) < 1:
        raise DataError(f"--snapshots {args.snapshots!r}: expected route lengths >= 1")
    if args.length < max(snaps, default=1):
        raise DataError(f"--length {args.length}: shorter than the largest snapshot {max(snaps)}")
    if not 0 <= args.route_index < args.routes:
        raise DataError(f"--route-index {args.route_index}: expected 0 … {args.routes - 1}")
    graph = load_map(args.map, need_turns=args.turns != "none")
    cond = Condition(label=NAME, alpha=args.alpha, turn_mode=args.turns, n_routes=args.routes, length=args.length,
                     seed=args.seed, **sensor_specs(args))
    task = masked_task(graph, cond)
    out = Path(args.out)
    jobs = [(str(Path(args.map).resolve()), cond, r, r == args.route_index) for r in range(args.routes)]
    with Runner(args.workers, args.scheduler) as runner:
        save_condition_routes(graph, cond, out / "routes.npz")
        results = runner.map(route_posteriors, jobs, desc="posteriors")
    estimates = np.stack([r[0] for r in results])
    source = "mapfilter.HistogramFilter"
    shown = results[args.route_index][1]
    assert shown is not None
    route = task.routes[args.route_index]
    xy, mass = location_mass(graph, shown)
    fig, axes = plt.subplots(1, len(snaps), figsize=(4.2 * len(snaps), 4.2))
    for ax, L in zip(np.atleast_1d(axes), snaps):
        _draw(ax, graph, xy, mass[L - 1], int(route[L - 1]), f"L = {L}")
    fig.suptitle(f"Fig {FIGURE} · {graph.name} · α = {args.alpha:g} · turns {args.turns}", fontsize=10)
    fig.tight_layout()
    save_figure(fig, out / f"{NAME}.png", dpi=110)
    plt.close(fig)
    for L in snaps:
        fig, ax = plt.subplots(figsize=(5, 5))
        _draw(ax, graph, xy, mass[L - 1], int(route[L - 1]), f"{graph.name} · L = {L}")
        fig.tight_layout()
        save_figure(fig, out / f"{NAME}_L{L:02d}.png", dpi=110)
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 5))

    def frame(m: int) -> None:
        ax.clear()
        _draw(ax, graph, xy, mass[m], int(route[m]), f"{graph.name} · L = {m + 1}")

    anim = FuncAnimation(fig, frame, frames=args.length)
    with atomic_path(out / f"{NAME}.gif") as tmp:
        anim.save(str(tmp), writer=PillowWriter(fps=args.gif_fps))
    plt.close(fig)
    top1 = top1_current(estimates, task.routes)
    loc = localisation(estimates, task.routes, None, graph)
    steps = list(range(1, args.length + 1))
    plot_accuracy_curves({"top-1": top1.tolist(), "localised": loc.localised.tolist()}, steps,
                         f"{graph.name} · posterior MAP · {args.routes} routes", out / f"{NAME}_curves.png",
                         ylabel="%")
    at_truth = shown[np.arange(args.length), route]
    payload = {"experiment": NAME, "figure": FIGURE, "map": str(args.map), "alpha": args.alpha,
               "turns": args.turns, "n_routes": args.routes, "seed": args.seed, "posterior": source,
               "route_index": args.route_index, "snapshots": snaps,
               "images": [f"{NAME}_L{L:02d}.png" for L in snaps], "gif": f"{NAME}.gif",
               "posterior_at_truth": {str(L): round(float(at_truth[L - 1]), 6) for L in snaps},
               "curves": {"posterior MAP": {"route_length": steps,
                                            "top1": [round(float(v), 6) for v in top1],
                                            "localised": [round(float(v), 6) for v in loc.localised]}}}
    write_result(out, NAME, payload)
    return payload
