"""``dense`` (thesis §6.3.3): virtual users on a dense (1–2 m) map, scored by distance to the truth (≤ 5 m).

Users observe at continuous positions 8–16 m apart (between map locations),
with noisy odometry; the histogram filter and the particle filter on the dense
graph move by odometry. Reported: share of routes within 5 m against the
number of observations, median error, and the share of routes localised
(within 5 m and staying so for 5 observations) against distance travelled.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.arguments import (classifier_accuracy, existing_file, int_in, non_negative_float, output_dir,
                                  positive_int, seed, turn_threshold)
from evaluation.experiments.runner import Runner, check_alpha, write_result
from maps.atomic import atomic_path
from maps.errors import DataError

NAME = "dense"
FIGURE = "§6.3.3"
HELP = "§6.3.3: dense-map trials of virtual users (bayes / particle filter with odometry), success within 5 m."
METHODS = ("bayes", "particle")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter experiment dense``."""
    p.add_argument("--map", type=existing_file, required=True, help="dense map .npz (build-map --spacing 1 or 2)")
    p.add_argument("--out", type=output_dir, required=True)
    p.add_argument("--alpha", type=classifier_accuracy, default=0.75, help="simulated per-bit accuracy α")
    p.add_argument("--turns", default="lr", choices=("none", "binary", "lr"))
    p.add_argument("--turn-threshold", type=turn_threshold, default=60.0)
    p.add_argument("--methods", default="bayes,particle")
    p.add_argument("--routes", type=positive_int, default=100)
    p.add_argument("--length", type=int_in(2), default=40, help="observations per route")
    p.add_argument("--step", default="8,16", help="metres between observations: min,max")
    p.add_argument("--odometry-noise", type=non_negative_float, default=0.1)
    p.add_argument("--particles", type=positive_int, default=10_000)
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--workers", type=positive_int, default=1)
    p.add_argument("--scheduler", default=None)


def _sequences(graph: Any, cfg: dict[str, Any]) -> list:
    from evaluation.simulate import dense_sequences

    rng = np.random.default_rng(cfg["seed"])
    return dense_sequences(graph, cfg["routes"], cfg["length"], rng, cfg["alpha"], cfg["step"],
                           cfg["odometry_noise"], cfg["turns"], cfg["turn_threshold"])


def run_dense_method(map_path: str, method: str, cfg: dict[str, Any]) -> dict[str, Any]:
    """One method on the experiment's virtual users (regenerated from the seed: every method sees the same)."""
    from evaluation.trial import score
    from mapfilter.dense import DenseHistogramFilter, DenseParticleFilter
    from mapfilter.odometry import OdometryMotion
    from maps.location_graph import LocationGraph
    from observation_models.bsd import BSDModel

    graph = LocationGraph.load(map_path)
    seqs = _sequences(graph, cfg)
    longest = max(float(s.odometry_m.max(initial=0.0)) for s in seqs)
    motion = OdometryMotion(graph, max_distance_m=longest * 1.5 + 6.0)
    q = min(max(cfg["alpha"], 0.51), 0.99)  # the filter's model of the classifier: its accuracy
    model = BSDModel(q)
    t0 = time.perf_counter()
    if method == "bayes":
        filt = DenseHistogramFilter(graph, motion, model, cfg["turns"], cfg["turn_threshold"])
        runs = [filt.run(s.bits, s.odometry_m, s.turns) for s in seqs]
    else:
        pf = DenseParticleFilter(graph, motion, model, cfg["particles"], cfg["turns"], cfg["turn_threshold"])
        rng = np.random.default_rng(cfg["seed"] + 1)
        runs = [pf.run(s.bits, s.odometry_m, s.turns, rng) for s in seqs]
    seconds = time.perf_counter() - t0
    result = score(runs, seqs)
    travelled = result.pop("travelled_m")
    result.pop("errors_m")
    first = result.pop("localised_at_m")
    grid = np.arange(0.0, float(np.percentile(travelled[:, -1], 50)) + 1.0, 10.0)
    result["localised_by_distance"] = {"distance_m": grid.tolist(),
                                       "share": [round(float(np.mean(first <= d)), 6) for d in grid]}
    result["seconds_per_route"] = round(seconds / len(seqs), 4)
    return result


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run every method, write ``dense.json``, ``dense.png`` and ``routes.npz``."""
    from maps.location_graph import LocationGraph

    check_alpha(args.alpha)
    methods = [m for m in args.methods.split(",") if m]
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise DataError(f"--methods {args.methods!r}: expected some of {METHODS}")
    if args.routes < 1 or args.length < 2:
        raise DataError("--routes must be >= 1 and --length >= 2")
    try:
        step = tuple(float(v) for v in args.step.split(","))
        assert len(step) == 2 and 0 < step[0] <= step[1]
    except (ValueError, AssertionError) as exc:
        raise DataError(f"--step {args.step!r}: expected min,max metres with 0 < min <= max") from exc
    graph = LocationGraph.load(args.map)
    if graph.latlon is None or not graph.positions_known:
        raise DataError(f"{args.map}: the dense experiment needs a map with positions and lat/lon")
    spacing = float(np.median(np.linalg.norm(graph.xy[graph.succ_indices] - graph.xy[graph.edge_sources()], axis=1)))
    if spacing > 5.0:
        raise DataError(f"{args.map}: locations are {spacing:.1f} m apart; build a dense map (build-map --spacing 2)")
    cfg = {"alpha": args.alpha, "turns": args.turns, "turn_threshold": args.turn_threshold, "routes": args.routes,
           "length": args.length, "step": step, "odometry_noise": args.odometry_noise,
           "particles": args.particles, "seed": args.seed}
    out = Path(args.out)
    with Runner(args.workers, args.scheduler) as runner:
        _save_sequences(_sequences(graph, cfg), out / "routes.npz")
        results = runner.map(run_dense_method, [(str(Path(args.map).resolve()), m, cfg) for m in methods], desc=NAME)
    curves = dict(zip(methods, results))
    _plot(curves, graph.name, cfg, out / f"{NAME}.png")
    payload = {"experiment": NAME, "figure": FIGURE, "map": str(args.map), "spacing_m": round(spacing, 3),
               "alpha": args.alpha, "turns": args.turns, "n_routes": args.routes, "step_m": list(step),
               "odometry_noise": args.odometry_noise, "seed": args.seed, "curves": curves}
    write_result(out, NAME, payload)
    return payload


def _save_sequences(seqs: list, target: Path) -> None:
    with atomic_path(target, suffix=".npz") as tmp:
        np.savez_compressed(tmp, truth_latlon=np.stack([s.truth_latlon for s in seqs]),
                            bits=np.stack([s.bits for s in seqs]), odometry_m=np.stack([s.odometry_m for s in seqs]),
                            travelled_m=np.stack([s.travelled_m for s in seqs]),
                            turns=np.stack([s.turns for s in seqs]) if seqs[0].turns is not None else np.zeros(0))


def _plot(curves: dict[str, dict[str, Any]], name: str, cfg: dict[str, Any], target: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from maps.atomic import save_figure

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    for method, c in curves.items():
        ax.plot(c["localised_by_distance"]["distance_m"], 100 * np.asarray(c["localised_by_distance"]["share"]),
                label=method, linewidth=2)
        bx.plot(c["route_length"], 100 * np.asarray(c["within_5m"]), label=method, linewidth=2)
    ax.set_xlabel("distance travelled (m)")
    ax.set_ylabel("routes localised (%) (≤ 5 m for 5 observations)")
    bx.set_xlabel("observations")
    bx.set_ylabel("routes within 5 m (%)")
    for a in (ax, bx):
        a.set_ylim(0, 100)
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(f"{FIGURE} dense trial · {name} · α = {cfg['alpha']:g} · turns {cfg['turns']} · "
                 f"{cfg['routes']} routes", fontsize=10)
    fig.tight_layout()
    save_figure(fig, target, dpi=120)
    plt.close(fig)
