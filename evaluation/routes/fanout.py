"""A method's routes spread over a :class:`evaluation.parallel.Runner`'s workers (``evaluate --scheduler``).

Every method localises each route on its own, so the task is cut into
chunks of routes, each chunk runs on a worker, and the outputs are
concatenated in route order: the same output as the local run. The particle
filter's counter-based generator is keyed by the route's index in the whole
task (``options["first_route"]``), so a chunk draws what the whole batch would.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
from collections.abc import Sequence
from typing import Any

import numpy as np

from evaluation.parallel import CHUNKS_PER_WORKER, chunk_slices
from evaluation.routes.methods import EvaluationTask, MethodOutput, get_method


def task_chunk(task: EvaluationTask, rows: slice) -> EvaluationTask:
    """The routes ``rows`` of ``task`` (observations and measurements sliced through their models)."""
    obs = None
    if task.observed is not None:
        models = task.observation_models or [None] * len(task.observed)
        obs = [np.asarray(b)[rows] if m is None else m.select(b, rows) for m, b in zip(models, task.observed)]
    between = [m.select(b, rows) for m, b in zip(task.transition_models, task.between)]
    options = {**task.options, "first_route": int(rows.start) + int(task.options.get("first_route", 0))}
    return dataclasses.replace(task, routes=task.routes[rows], turns=task.turns[rows], observed=obs,
                               between=between, options=options)


def _method_chunk(task: EvaluationTask, method: str) -> tuple[MethodOutput, str]:
    """Run ``method`` on one chunk; its printout (the calibration line) comes back to be shown once."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        result = get_method(method)(task)
    return result, out.getvalue()


def _merge_extra(extras: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One ``extra`` for the whole task: values every chunk agrees on, counts summed (e.g. reinitialised steps)."""
    merged: dict[str, Any] = {}
    for key in extras[0]:
        values = [e.get(key) for e in extras]
        if all(v == values[0] for v in values):
            merged[key] = values[0]
        elif all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in values):
            merged[key] = int(sum(values))
        else:
            merged[key] = values
    return merged


def run_method(task: EvaluationTask, method: str, runner: Any) -> MethodOutput:
    """``get_method(method)(task)`` with the routes spread over ``runner``'s workers (the same output).

    ``seconds`` is the sum over the chunks (the work, not the wall time).
    """
    n_routes = task.routes.shape[0]
    jobs = [(task_chunk(task, rows), method) for rows in chunk_slices(n_routes, CHUNKS_PER_WORKER * runner.n_workers)]
    results = runner.map(_method_chunk, jobs, desc=f"{method} (routes)")
    outputs = [r for r, _ in results]
    print(results[0][1], end="")
    best = None
    if outputs[0].best_routes is not None:
        best = np.concatenate([o.best_routes for o in outputs])
    probability = None
    if outputs[0].probability is not None:
        probability = np.concatenate([o.probability for o in outputs])
    return MethodOutput(estimates=np.concatenate([o.estimates for o in outputs]), best_routes=best,
                        seconds=float(sum(o.seconds for o in outputs)), extra=_merge_extra([o.extra for o in outputs]),
                        probability=probability)
