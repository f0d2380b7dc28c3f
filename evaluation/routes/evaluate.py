"""Run a localisation method over a set of routes and score it.

Two kinds of input:

* a StreetLearn area (``--dataset``): its published test routes, real CNN
  bits or embeddings, and the published curve to compare with;
* a built map (``--map MAP.npz``): virtual users walk random routes and observe
  the map bits corrupted at accuracy α.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.calibration.reliability import posterior_calibration
from evaluation.routes.methods import EvaluationTask, MethodOutput, get_method
from evaluation.routes.metrics import last_k_hits, top1_current
from evaluation.routes.sources import resolve_sources
from evaluation.sensors import load_models
from evaluation.simulate import virtual_users
from maps.errors import DataError
from maps.location_graph import LocationGraph
from maps.streetlearn import ObservationTable, StreetLearnArea
from maps.turns import check_turn_mode, default_turn_threshold, route_turns
from observation_models.base import ObservationModel, TransitionModel
from observation_models.turns import TurnModel


def observed_turns(graph: LocationGraph, routes: np.ndarray, turn_mode: str, threshold: float) -> np.ndarray:
    """(R, L-1) turn codes along each route from the state headings."""
    check_turn_mode(turn_mode)
    if turn_mode == "none":
        return np.zeros((routes.shape[0], routes.shape[1] - 1), dtype=np.int64)
    return np.stack([route_turns(graph.heading, r, turn_mode, threshold) for r in routes]).astype(np.int64)


@dataclass
class EvaluationResult:
    """Scores of one method on one set of routes, in the JSON schema of ``mapfilter evaluate``."""

    payload: dict[str, Any]
    published_top1_last5: np.ndarray | None


def dataset_task(dataset: str | Path, observations: str, turn_mode: str, n_routes: int | None,
                 turn_threshold: float | None = None, options: dict[str, Any] | None = None
                 ) -> tuple[EvaluationTask, StreetLearnArea]:
    """Build the task for the published test routes of a StreetLearn area."""
    area = StreetLearnArea(dataset)
    tables = resolve_sources(area, observations)
    routes = area.test_routes
    if n_routes is not None:
        if n_routes < 1:
            raise DataError(f"--routes {n_routes}: expected a positive number")
        routes = routes[:n_routes]
    threshold = default_turn_threshold(turn_mode, True) if turn_threshold is None else turn_threshold
    turns = observed_turns(area.graph, routes, turn_mode, threshold)
    task = EvaluationTask(graph=area.graph, tables=tables, routes=routes, turn_mode=turn_mode, turns=turns,
                          turn_threshold=threshold, options=dict(options or {}))
    return task, area


def simulated_task(map_path: str | Path, alpha: float, turn_mode: str, n_routes: int, length: int, seed: int,
                   turn_threshold: float | None = None, options: dict[str, Any] | None = None,
                   observations: Sequence[str] = ("bsd",), transitions: Sequence[str] = ()) -> EvaluationTask:
    """Build the task of virtual users on a built map (see :func:`simulated_task_on_graph`)."""
    graph = LocationGraph.load(map_path)
    return simulated_task_on_graph(graph, alpha, turn_mode, n_routes, length, seed, turn_threshold, options,
                                   observations, transitions)


def simulated_task_on_graph(graph: LocationGraph, alpha: float, turn_mode: str, n_routes: int, length: int,
                            seed: int, turn_threshold: float | None = None, options: dict[str, Any] | None = None,
                            observations: Sequence[str] = ("bsd",), transitions: Sequence[str] = ()
                            ) -> EvaluationTask:
    """Virtual users on a graph, simulated through the models.

    ``observations`` and ``transitions`` are model specs
    (:mod:`evaluation.sensors`): the users observe through them (a model
    taking ``q`` gets the accuracy α, e.g. ``bsd`` = :class:`BSDModel` (α)),
    turn codes come from :class:`TurnModel` (exact, as the thesis simulates
    them), and the filters score the observations with the same models (with
    ``options["q"]`` in place of α when given).
    """
    if not (np.isfinite(alpha) and 0.5 <= alpha <= 1.0):
        raise DataError(f"--alpha {alpha}: expected a classifier accuracy in [0.5, 1]")
    check_turn_mode(turn_mode)
    if not observations:
        raise DataError("--observations: expected at least one observation model")
    opts = {"alpha": alpha, **(options or {})}
    sim_models = load_models(list(observations), ObservationModel, defaults={"q": alpha})
    filter_q = opts.get("q")
    filt_models = sim_models if filter_q is None else load_models(list(observations), ObservationModel,
                                                                  defaults={"q": float(filter_q)})
    user_between = load_models(list(transitions), TransitionModel)
    threshold = default_turn_threshold(turn_mode, False) if turn_threshold is None else turn_threshold
    turn_sensor = [] if turn_mode == "none" else [TurnModel(turn_mode, 0.0, threshold)]
    rng = np.random.default_rng(seed)
    users = virtual_users(graph, n_routes, length, sim_models, [*turn_sensor, *user_between], rng)
    turns = users.between[0] if turn_sensor else np.zeros((n_routes, length - 1), dtype=np.int64)
    specs = ", ".join(observations)
    table = ObservationTable(source=f"simulated:{specs}:alpha={alpha:g}", kind="bsd", query=graph.bsd)
    return EvaluationTask(graph=graph, tables=[table] * len(sim_models), routes=users.routes, turn_mode=turn_mode,
                          turns=np.asarray(turns, dtype=np.int64), turn_threshold=threshold,
                          observed=users.observations, options=opts, observation_models=filt_models,
                          transition_models=user_between, between=users.between[len(turn_sensor):],
                          description={"simulated_observations": [repr(m) for m in sim_models],
                                       "simulated_transitions": [repr(m) for m in [*turn_sensor, *user_between]]})


def posterior_record(out: MethodOutput, routes: np.ndarray) -> dict[str, Any]:
    """``per_step`` (R×L estimates and the probability the method gave each; None for a method without a
    posterior) and, for a filter, ``posterior_calibration`` (:mod:`evaluation.calibration.reliability`)."""
    est = np.asarray(out.estimates)
    per_step: dict[str, Any] = {"estimate": est.tolist(), "probability": None}
    record: dict[str, Any] = {"per_step": per_step}
    if out.probability is not None:
        p = np.asarray(out.probability, dtype=np.float64)
        per_step["probability"] = [[float(f"{v:.6g}") for v in row] for row in p]
        record["posterior_calibration"] = posterior_calibration(p, est == np.asarray(routes))
    else:
        record["posterior_calibration"] = None
    return record


def evaluate_task(task: EvaluationTask, method: str, dataset_name: str, observations: str,
                  published: np.ndarray | None = None, runner: Any = None) -> EvaluationResult:
    """Run ``method`` on ``task`` and score it (with a distributed ``runner``: routes spread over its workers)."""
    if runner is not None and runner.distributed:
        from evaluation.routes.fanout import run_method

        out = run_method(task, method, runner)
    else:
        out = get_method(method)(task)
    n_routes, n_steps = task.routes.shape
    payload: dict[str, Any] = {
        "dataset": dataset_name,
        "observations": observations,
        "method": method,
        "turns": task.turn_mode,
        "turn_threshold_deg": task.turn_threshold,
        "n_routes": int(n_routes),
        "route_length": list(range(1, n_steps + 1)),
        "top1": [round(float(v), 6) for v in top1_current(out.estimates, task.routes)],
    }
    if out.best_routes is not None:
        hits = last_k_hits(out.best_routes, task.routes)
        payload["top1_last5"] = [round(float(v), 6) for v in hits.mean(axis=0)]
    payload.update(posterior_record(out, task.routes))
    payload["seconds"] = round(out.seconds, 4)
    payload["seconds_per_route"] = round(out.seconds / max(n_routes, 1), 6)
    if published is not None:
        ref = published[:n_routes].mean(axis=0)
        payload["published_top1_last5"] = [round(float(v), 6) for v in ref]
        if "top1_last5" in payload:
            payload["max_abs_diff_vs_published"] = round(
                float(np.max(np.abs(np.asarray(payload["top1_last5"]) - ref))), 6)
    payload.update({k: v for k, v in {**task.description, **out.extra}.items() if k not in payload})
    return EvaluationResult(payload=payload, published_top1_last5=None if published is None else published)
