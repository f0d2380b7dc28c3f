"""``hotspots`` (thesis Fig. 6.12): the posterior over the map as a route goes on.

Images of the posterior at L = 2, 24, 48 (bright = probable), with the true
position marked, and an animated GIF over the whole route. The posterior is
:class:`mapfilter.HistogramFilter`'s when that filter is available, else a
forward recursion on the location graph with the same model (uniform
transition to the successors whose turn matches the observed turn, BSD
likelihood ``α`` per agreeing bit and ``1 - α`` per disagreeing bit).
Over ``--routes`` routes the MAP estimate gives the usual top-1 / localised curves.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from evaluation.arguments import non_negative_int, positive_float
from evaluation.evaluate import simulated_task_on_graph
from evaluation.experiments.runner import (Runner, add_common_arguments, cached_graph, check_common, load_map,
                                           write_result)
from evaluation.localisation import localisation
from evaluation.metrics import top1_current
from evaluation.plots import plot_accuracy_curves
from evaluation.simulate import save_routes
from maps.atomic import atomic_path, save_figure
from maps.errors import DataError
from maps.location_graph import LocationGraph
from maps.turns import edge_turns

NAME = "hotspots"
FIGURE = "6.12"
HELP = "Fig. 6.12: posterior over the map at L = 2, 24, 48 (PNG) and an animated GIF of a whole route."
SNAPSHOTS = (2, 24, 48)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common_arguments(p, methods=None, routes=20, length=50, options=False)
    p.set_defaults(workers=1)
    p.add_argument("--snapshots", default=",".join(map(str, SNAPSHOTS)), help="route lengths to image")
    p.add_argument("--route-index", type=non_negative_int, default=0, help="which route to image")
    p.add_argument("--gif-fps", type=positive_float, default=4.0)


def forward_posteriors(graph: LocationGraph, obs: np.ndarray, turns: np.ndarray, alpha: float, turn_mode: str,
                       turn_threshold: float) -> np.ndarray:
    """(L, N) posterior after each observation (forward recursion, exact turn match)."""
    n = graph.n_states
    src = graph.edge_sources()
    dst = graph.succ_indices
    codes = (np.zeros(graph.n_edges, dtype=np.int64) if turn_mode == "none"
             else edge_turns(graph.heading, src, dst, turn_mode, turn_threshold).astype(np.int64))
    deg = np.maximum(graph.out_degree(), 1).astype(np.float64)
    eps = 1e-6
    la, lb = np.log(max(alpha, eps)), np.log(max(1.0 - alpha, eps))
    out = np.empty((obs.shape[0], n))
    belief = np.full(n, 1.0 / n)
    mats: dict[int, sp.csr_matrix] = {}
    for m in range(obs.shape[0]):
        if m > 0:
            code = int(turns[m - 1])
            if code not in mats:
                keep = codes == code
                mats[code] = sp.csr_matrix((1.0 / deg[src[keep]], (dst[keep], src[keep])), shape=(n, n))
            belief = mats[code] @ belief
        agree = (graph.bsd == obs[m][None, :]).sum(axis=1)
        loglik = agree * la + (graph.bsd.shape[1] - agree) * lb
        w = belief * np.exp(loglik - loglik.max())
        total = w.sum()
        belief = w / total if total > 0 else np.full(n, 1.0 / n)
        out[m] = belief
    return out


def _histogram_filter_posteriors(graph: LocationGraph, obs: np.ndarray, turns: np.ndarray, alpha: float,
                                 turn_mode: str, turn_threshold: float) -> np.ndarray | None:
    """(L, N) posteriors of :class:`mapfilter.histogram.HistogramFilter` (None while it is not installed)."""
    try:
        from mapfilter.histogram import HistogramFilter
        from observation_models import BSDModel, TurnModel
    except ImportError:
        return None
    # BSDModel needs q > 0.5; at α = 0.5 the bits carry no information either way
    model = BSDModel(max(alpha, 0.5 + 1e-6))
    turn_model = None if turn_mode == "none" else TurnModel(turn_mode, eps=0.0, threshold=turn_threshold)
    hf = HistogramFilter(graph, model, turn_model=turn_model)
    steps = hf.run(obs, None if turn_model is None else [int(t) for t in turns])
    return np.stack([b.probabilities for b in steps])


def route_posteriors(map_path: str, obs: np.ndarray, turns: np.ndarray, alpha: float, turn_mode: str,
                     turn_threshold: float, keep: bool) -> tuple[np.ndarray, str, np.ndarray | None]:
    """One route (a picklable job): MAP estimates (L,), the posterior's source, the (L, N) posteriors if ``keep``."""
    graph = cached_graph(map_path)
    source = "mapfilter.HistogramFilter"
    post = _histogram_filter_posteriors(graph, obs, turns, alpha, turn_mode, turn_threshold)
    if post is None:
        source = "forward recursion (evaluation.experiments.hotspots)"
        post = forward_posteriors(graph, obs, turns, alpha, turn_mode, turn_threshold)
    return post.argmax(axis=1), source, (post if keep else None)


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
    task = simulated_task_on_graph(graph, args.alpha, args.turns, args.routes, args.length, args.seed)
    assert task.observed is not None
    out = Path(args.out)
    keep = np.arange(args.routes) == args.route_index
    jobs = [(str(Path(args.map).resolve()), task.observed[0][r], task.turns[r], args.alpha, args.turns,
             task.turn_threshold, bool(keep[r])) for r in range(args.routes)]
    with Runner(args.workers, args.scheduler) as runner:
        save_routes(out / "routes.npz", task.routes, task.observed[0], task.turns, alpha=args.alpha,
                    turns_mode=args.turns, seed=args.seed)
        results = runner.map(route_posteriors, jobs, desc="posteriors")
    estimates = np.stack([r[0] for r in results])
    source = results[0][1]
    shown = results[args.route_index][2]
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
