"""Shared machinery of the experiments.

A :class:`Condition` is one curve: accuracy α, turn mode, which BSD bits are
used, method, number and length of routes, seed. :func:`run_condition` runs it
from a map file, so it is a plain picklable job: :class:`evaluation.parallel.Runner` fans the jobs
out over local processes (``concurrent.futures``) or, given ``--scheduler``,
over a ``dask.distributed`` cluster (the map path must then be readable by
the workers). Every condition with the same seed, length and number of routes
sees the same virtual users, whatever the method, α or bit mask (routes are
drawn first, then the noise, from one seeded generator).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.arguments import (
    classifier_accuracy,
    existing_file,
    int_in,
    model_spec,
    output_dir,
    positive_int,
    seed,
    text,
)
from evaluation.parallel import Runner
from evaluation.routes.evaluate import simulated_task_on_graph
from evaluation.routes.methods import EvaluationTask, get_method, parse_method_options
from evaluation.routes.metrics import localisation, top1_current
from evaluation.routes.plots import plot_accuracy_curves
from evaluation.simulate import save_routes
from maps.errors import DataError
from maps.location_graph import LocationGraph
from maps.streetlearn import ObservationTable
from maps.turns import DEFAULT_THRESHOLD_DEG, TURN_MODES, edge_turns

ALL_BITS = (True, True, True, True)
NO_BITS = (False, False, False, False)


@dataclass(frozen=True)
class Condition:
    """One curve of an experiment."""

    label: str
    alpha: float
    turn_mode: str = "lr"
    bits: tuple[bool, ...] = ALL_BITS
    method: str = "thesis"
    n_routes: int = 200
    length: int = 40
    seed: int = 0
    options: tuple[tuple[str, Any], ...] = field(default_factory=tuple)
    observations: tuple[str, ...] = ("bsd",)
    transitions: tuple[str, ...] = ()


# ------------------------------------------------------------------ checks
def check_alpha(alpha: float) -> float:
    """α must be a classifier accuracy in [0.5, 1]."""
    if not np.isfinite(alpha) or not 0.5 <= alpha <= 1.0:
        raise DataError(f"--alpha {alpha}: expected a classifier accuracy in [0.5, 1]")
    return float(alpha)


def parse_floats(text: str, what: str) -> list[float]:
    """Comma-separated numbers."""
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise DataError(f"{what} {text!r}: expected comma-separated numbers") from exc


def load_map(path: str | os.PathLike[str], need_turns: bool) -> LocationGraph:
    """Load a map; with ``need_turns`` it must have turn data (some edge turning by more than 60°)."""
    graph = LocationGraph.load(path)
    if need_turns:
        codes = edge_turns(graph.heading, graph.edge_sources(), graph.succ_indices, "binary",
                           DEFAULT_THRESHOLD_DEG)
        if graph.n_edges == 0 or not codes.any():
            raise DataError(f"{path}: map without turn data (no transition turns by more than "
                            f"{DEFAULT_THRESHOLD_DEG:g}°); use --turns none or rebuild the map with headings")
    return graph


# ------------------------------------------------------------------ one condition
def masked_task(graph: LocationGraph, cond: Condition) -> EvaluationTask:
    """The virtual users of ``cond``; unused BSD bits are zeroed in the map and in the observed bits alike.

    The users observe through ``cond.observations`` (model specs; ``bsd`` is
    :class:`BSDModel` at accuracy α); the bit mask applies to the first
    observation source, which must then be BSD bits.
    """
    if all(cond.bits):
        return simulated_task_on_graph(graph, cond.alpha, cond.turn_mode, cond.n_routes, cond.length, cond.seed,
                                       options=dict(cond.options), observations=cond.observations,
                                       transitions=cond.transitions)
    mask = np.asarray(cond.bits, dtype=np.uint8)
    masked = dataclasses.replace(graph, bsd=graph.bsd * mask)
    task = simulated_task_on_graph(masked, cond.alpha, cond.turn_mode, cond.n_routes, cond.length, cond.seed,
                                   options=dict(cond.options), observations=cond.observations,
                                   transitions=cond.transitions)
    assert task.observed is not None
    bits = task.bsd_bits("bit masks")
    label = f"{task.tables[0].source}:bits={''.join(str(b) for b in mask)}"
    table = ObservationTable(source=label, kind="bsd", query=masked.bsd)
    return dataclasses.replace(task, tables=[table, *task.tables[1:]], observed=[bits * mask, *task.observed[1:]])


_GRAPHS: dict[str, tuple[float, LocationGraph]] = {}


def cached_graph(path: str) -> LocationGraph:
    """The map at ``path``, loaded once per process (reloaded when the file changes)."""
    mtime = os.path.getmtime(path)
    hit = _GRAPHS.get(path)
    if hit is None or hit[0] != mtime:
        _GRAPHS[path] = (mtime, LocationGraph.load(path))
    return _GRAPHS[path][1]


def run_condition(map_path: str, cond: Condition) -> dict[str, Any]:
    """Run one condition on the map at ``map_path``: its curve in the ``route_length`` / ``top1`` schema."""
    graph = cached_graph(str(map_path))
    task = masked_task(graph, cond)
    task.options.setdefault("progress", False)
    task.options.setdefault("seed", cond.seed)  # a particle filter draws from the condition's seed
    out = get_method(cond.method)(task)
    loc = localisation(out.estimates, task.routes, out.best_routes, task.graph)
    curve: dict[str, Any] = {
        "method": cond.method,
        "alpha": cond.alpha,
        "turns": cond.turn_mode,
        "bits": [int(b) for b in cond.bits],
        "n_routes": cond.n_routes,
        "route_length": list(range(1, cond.length + 1)),
        "top1": [round(float(v), 6) for v in top1_current(out.estimates, task.routes)],
        "localised": [round(float(v), 6) for v in loc.localised],
        "false_fix": round(loc.false_fix, 6),
        "seconds": round(out.seconds, 4),
        "seconds_per_route": round(out.seconds / cond.n_routes, 6),
    }
    curve.update({k: v for k, v in out.extra.items() if k not in curve and np.isscalar(v)})
    curve["observations"] = list(cond.observations)
    return curve


# ------------------------------------------------------------------ fan-out
def run_conditions(map_path: str | os.PathLike[str], conditions: Sequence[Condition], runner: Runner,
                   desc: str = "conditions") -> dict[str, dict[str, Any]]:
    """Run every condition on one map: label → curve."""
    labels = [c.label for c in conditions]
    if len(set(labels)) != len(labels):
        raise ValueError(f"condition labels must be unique: {labels}")
    curves = runner.map(run_condition, [(str(Path(map_path).resolve()), c) for c in conditions], desc=desc)
    return dict(zip(labels, curves))


# ------------------------------------------------------------------ output
def save_condition_routes(graph: LocationGraph, cond: Condition, target: Path) -> None:
    """Save the virtual users (routes, every sensor's batch) of ``cond`` beside the results."""
    task = masked_task(graph, cond)
    assert task.observed is not None
    save_routes(target, task.routes, task.observed, [task.turns, *task.between], alpha=cond.alpha,
                turns_mode=cond.turn_mode, seed=cond.seed, turn_threshold_deg=task.turn_threshold,
                observations=" ".join(cond.observations))


def run_and_plot(args: argparse.Namespace, graph: LocationGraph, conditions: Sequence[Condition],
                 saved: Condition, name: str, title: str) -> dict[str, dict[str, Any]]:
    """Run ``conditions`` on ``args.map``, save the users of ``saved`` as ``routes.npz`` and plot both criteria.

    The routes are written once the scheduler is reached (so an unreachable one
    leaves nothing behind); the PNGs are ``name.png`` (localised) and ``name_top1.png``.
    """
    out = Path(args.out)
    with Runner(args.workers, args.scheduler) as runner:
        save_condition_routes(graph, saved, out / "routes.npz")
        curves = run_conditions(args.map, conditions, runner, desc=name)
    plot_curves(curves, "localised", title, out / f"{name}.png")
    plot_curves(curves, "top1", title, out / f"{name}_top1.png")
    return curves


def plot_curves(curves: dict[str, dict[str, Any]], key: str, title: str, target: Path) -> None:
    """One PNG of ``key`` (``"localised"`` or ``"top1"``) against route length, one line per curve."""
    first = next(iter(curves.values()))
    ylabel = "localised (%)" if key == "localised" else "top-1 accuracy (%)"
    plot_accuracy_curves({k: v[key] for k, v in curves.items()}, first["route_length"], title, target, ylabel=ylabel)


def add_common_arguments(p: argparse.ArgumentParser, alpha: bool = True, turns: str | None = "lr",
                         methods: str | None = "thesis", routes: int = 200, length: int = 40,
                         many_maps: bool = False, options: bool = True) -> None:
    """Arguments shared by the experiments (``many_maps``: ``--map`` may be repeated, one per city;
    ``options``: the experiment runs methods that take ``--option KEY=VALUE``)."""
    if many_maps:
        p.add_argument("--map", type=existing_file, required=True, action="append",
                       help="built map (.npz); repeat for every city")
    else:
        p.add_argument("--map", type=existing_file, required=True, help="built map (.npz from mapfilter build-map)")
    p.add_argument("--out", type=output_dir, required=True, help="output folder (JSON, PNG, routes.npz)")
    if alpha:
        p.add_argument("--alpha", type=classifier_accuracy, default=0.75,
                       help="simulated per-bit accuracy α (default 0.75)")
    if turns is not None:
        p.add_argument("--turns", default=turns, choices=TURN_MODES, help=f"turn observations (default {turns})")
    if methods is not None:
        p.add_argument("--methods", type=text, default=methods, help=f"comma-separated methods (default {methods})")
    p.add_argument("--routes", type=positive_int, default=routes, help=f"virtual users (default {routes})")
    p.add_argument("--length", type=int_in(2), default=length, help=f"route length M (default {length})")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--workers", type=positive_int, default=min(2, os.cpu_count() or 1), help="local processes")
    p.add_argument("--scheduler", type=text, default=None, help="dask.distributed scheduler address (runs the jobs there)")
    if options:
        p.add_argument("--option", action="append", type=text, default=[], metavar="KEY=VALUE",
                       help="method option, repeatable (e.g. index=scan for thesis, particles=5000)")
    p.add_argument("--observations", action="append", type=model_spec, default=None, metavar="SPEC",
                   help="observation model of the virtual users (default bsd: BSD bits at accuracy α); a registered "
                        "name or module:Class[:json-kwargs], repeatable")
    p.add_argument("--transitions", action="append", type=model_spec, default=[], metavar="SPEC",
                   help="transition model of the virtual users besides the turns (e.g. heading-change), repeatable")


#: method options that only a StreetLearn dataset's tables use (``mapfilter evaluate --dataset``): an
#: experiment's virtual users are filtered with their own models, so these would be accepted and never read
DATASET_ONLY_OPTIONS = ("calibration", "calibration_file", "bsd_model")


def method_options(args: argparse.Namespace, methods: Sequence[str]) -> tuple[tuple[str, Any], ...]:
    """``--option KEY=VALUE`` pairs, typed and checked against the options ``methods`` declare
    (:func:`evaluation.routes.methods.parse_method_options`), as a hashable tuple for :class:`Condition`.

    Raises
    ------
    DataError
        An option only a dataset's tables use (:data:`DATASET_ONLY_OPTIONS`).
    """
    options = parse_method_options(getattr(args, "option", None) or [], methods)
    unused = [k for k in DATASET_ONLY_OPTIONS if k in options]
    if unused:
        raise DataError(f"--option {unused[0]}: only `mapfilter evaluate --dataset` uses it; an experiment's "
                        "virtual users are filtered with their own models")
    return tuple(options.items())


def sensor_specs(args: argparse.Namespace) -> dict[str, tuple[str, ...]]:
    """``observations`` / ``transitions`` keyword arguments of :class:`Condition` from the command line."""
    return {"observations": tuple(getattr(args, "observations", None) or ("bsd",)),
            "transitions": tuple(getattr(args, "transitions", None) or ())}


def check_common(args: argparse.Namespace) -> None:
    """Validate the shared arguments (DataError on bad input)."""
    if getattr(args, "alpha", None) is not None:
        check_alpha(args.alpha)
    if args.routes < 1:
        raise DataError(f"--routes {args.routes}: expected >= 1")
    if args.length < 2:
        raise DataError(f"--length {args.length}: expected >= 2")
    from evaluation.sensors import load_models
    from observation_models.base import ObservationModel, TransitionModel

    specs = sensor_specs(args)  # every model resolves before anything is written
    load_models(list(specs["observations"]), ObservationModel, defaults={"q": 0.75})
    load_models(list(specs["transitions"]), TransitionModel)


def method_list(text: str, single: bool = False) -> list[str]:
    """Comma-separated method names, each checked against the registry (``single``: exactly one)."""
    names = [m.strip() for m in text.split(",") if m.strip()]
    for m in names:
        get_method(m)
    if not names:
        raise DataError("--methods: expected at least one method")
    if single and len(names) > 1:
        raise DataError(f"--methods {text!r}: this experiment runs one method; give one of them")
    return names


def write_result(out: Path, name: str, payload: dict[str, Any]) -> None:
    """Write ``name.json`` last (atomically), after the PNGs, so a JSON means the run completed."""
    from maps.atomic import write_json

    payload = {"created": time.strftime("%Y-%m-%dT%H:%M:%S"), **payload}
    write_json(out / f"{name}.json", payload)


