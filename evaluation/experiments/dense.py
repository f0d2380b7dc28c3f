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

from evaluation.arguments import (
    classifier_accuracy,
    existing_file,
    int_in,
    model_spec,
    non_negative_float,
    output_dir,
    positive_int,
    seed,
    text,
    turn_threshold,
)
from evaluation.experiments.runner import check_alpha, write_result
from evaluation.parallel import Runner
from maps.atomic import atomic_path
from maps.errors import DataError
from maps.turns import TURN_MODES

NAME = "dense"
FIGURE = "§6.3.3"
HELP = "§6.3.3: dense-map trials of virtual users (bayes / particle filter with odometry), success within 5 m."
METHODS = ("bayes", "particle")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter experiment dense``."""
    p.add_argument("--map", type=existing_file, required=True, help="dense map .npz (build-map --spacing 1 or 2)")
    p.add_argument("--out", type=output_dir, required=True)
    p.add_argument("--alpha", type=classifier_accuracy, default=0.75, help="simulated per-bit accuracy α")
    p.add_argument("--turns", default="lr", choices=TURN_MODES)
    p.add_argument("--turn-threshold", type=turn_threshold, default=60.0)
    p.add_argument("--methods", type=text, default="bayes,particle")
    p.add_argument("--routes", type=positive_int, default=100)
    p.add_argument("--length", type=int_in(2), default=40, help="observations per route")
    p.add_argument("--step", type=text, default="8,16", help="metres between observations: min,max")
    p.add_argument("--odometry-noise", type=non_negative_float, default=0.1)
    p.add_argument("--particles", type=positive_int, default=10_000)
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--workers", type=positive_int, default=1)
    p.add_argument("--scheduler", type=text, default=None)
    p.add_argument("--sensor", action="append", type=model_spec, default=[], metavar="SPEC",
                   help="add a simulated observation model (registered name or module:Class[:json]), repeatable")
    p.add_argument("--between-sensor", action="append", type=model_spec, default=[], metavar="SPEC",
                   help="add a simulated transition model (registered name or module:Class[:json]), repeatable")


def _sensors(cfg: dict[str, Any]) -> tuple[list, list, list, list]:
    """(simulated observation models, simulated transition models, the filter's observation and transition models).

    The users observe through ``BSDModel(α)`` (plus the ``--sensor`` models);
    the filter models the bits with the same accuracy (clipped to 0.51–0.99),
    the odometry more tolerantly than it is simulated, turns with a 5 % error.
    """
    from evaluation.sensors import load_models
    from observation_models import BSDModel, TurnModel
    from observation_models.base import ObservationModel, TransitionModel
    from observation_models.odometry import OdometryModel

    users_obs = load_models(cfg["sensors"], ObservationModel)
    users_between = load_models(cfg["between_sensors"], TransitionModel)
    sim_obs = [BSDModel(cfg["alpha"]), *users_obs]
    filt_obs = [BSDModel(min(max(cfg["alpha"], 0.51), 0.99)), *users_obs]
    sim_between: list = [OdometryModel(sigma_rel=cfg["odometry_noise"], sigma_min_m=0.0)]
    filt_between: list = [OdometryModel(sigma_rel=0.15, sigma_min_m=2.0)]
    if cfg["turns"] != "none":
        sim_between.append(TurnModel(cfg["turns"], 0.0, cfg["turn_threshold"]))
        filt_between.append(TurnModel(cfg["turns"], 0.05, cfg["turn_threshold"]))
    return sim_obs, sim_between + users_between, filt_obs, filt_between + users_between


def _sequences(graph: Any, cfg: dict[str, Any]) -> list:
    """The virtual users, regenerated from the seed (every method sees the same)."""
    from evaluation.dense.sequence import TrialSequence
    from evaluation.simulate import dense_walks
    from observation_models.base import Moves

    rng = np.random.default_rng(cfg["seed"])
    sim_obs, sim_between, _, _ = _sensors(cfg)
    out = []
    for k, walk in enumerate(dense_walks(graph, cfg["routes"], cfg["length"], rng, cfg["step"])):
        # the truth is the map itself: the states passed, and the distance walked between observations
        states = walk["states"]
        obs = [m.simulate_many(states, graph, rng) for m in sim_obs]
        moves = Moves(graph, states[:-1], states[1:], walk["steps_m"])
        between = [np.asarray(m.simulate(moves, rng)) for m in sim_between]
        out.append(TrialSequence(truth_latlon=walk["latlon"], observations=obs, between=between,
                                 travelled_m=np.concatenate([[0.0], np.cumsum(walk["steps_m"])]), name=f"virtual-{k}",
                                 truth_heading_deg=graph.heading[states]))
    return out


def run_dense_method(map_path: str, method: str, cfg: dict[str, Any]) -> dict[str, Any]:
    """One method on the experiment's virtual users (regenerated from the seed: every method sees the same)."""
    from evaluation.dense.filters import odometry_reach
    from evaluation.dense.run import localise_sequence
    from evaluation.dense.scores import score
    from mapfilter import HistogramFilter, OdometryMotion, ParticleFilter
    from maps.location_graph import LocationGraph

    graph = LocationGraph.load(map_path)
    seqs = _sequences(graph, cfg)
    _, _, filt_obs, filt_between = _sensors(cfg)
    spacing = 2.0  # the dense maps of this experiment: 1–2 m (checked in run)
    motion = OdometryMotion(max_distance_m=odometry_reach(seqs, filt_between[0], spacing), jump_probability=1e-3)
    if method == "bayes":
        filt = HistogramFilter(graph, filt_obs, filt_between, motion)
    else:
        filt = ParticleFilter(graph, filt_obs, cfg["particles"], filt_between, motion, seed=cfg["seed"] + 1)
    t0 = time.perf_counter()
    runs = [localise_sequence(filt, s) for s in seqs]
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
           "particles": args.particles, "seed": args.seed, "sensors": list(args.sensor),
           "between_sensors": list(args.between_sensor)}
    _sensors(cfg)  # every model spec resolves before anything is written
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
    arrays = {"truth_latlon": np.stack([s.truth_latlon for s in seqs]),
              "travelled_m": np.stack([s.travelled_m for s in seqs])}
    for k in range(len(seqs[0].observations)):
        arrays[f"observed_{k}"] = np.stack([np.asarray(s.observations[k]) for s in seqs])
    for k in range(len(seqs[0].between)):
        arrays[f"between_{k}"] = np.stack([np.asarray(s.between[k]) for s in seqs])
    with atomic_path(target, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **arrays)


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
