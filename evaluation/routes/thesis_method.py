"""Registers method ``thesis``: the thesis matcher (BK-tree route database, dynamic growth, bootstrapping)."""

from __future__ import annotations

import time

import numpy as np
from tqdm import tqdm

from evaluation.arguments import boolean, int_in, one_of, positive_int
from evaluation.routes.methods import EvaluationTask, MethodOutput, register_method
from mapfilter.thesis_matcher import ThesisMatcher

OPTIONS = {"db_length": int_in(1, 16), "top_k": positive_int, "window": positive_int,
           "index": one_of("bktree", "scan"), "progress": boolean}


@register_method("thesis", options=OPTIONS)
def thesis_method(task: EvaluationTask) -> MethodOutput:
    """Match every route with :class:`~mapfilter.thesis_matcher.ThesisMatcher`.

    Options (``task.options``): ``db_length`` (15), ``top_k`` (20), ``window`` (15),
    ``index`` (``"bktree"`` or ``"scan"``). The database build is timed with the matching.
    """
    obs = task.bsd_bits("thesis")
    opts = task.options
    t0 = time.perf_counter()
    matcher = ThesisMatcher(task.graph, turn_mode=task.turn_mode, turn_threshold=task.turn_threshold,
                            db_length=int(opts.get("db_length", 15)), top_k=int(opts.get("top_k", 20)),
                            window=int(opts.get("window", 15)), index=str(opts.get("index", "bktree")))
    t_build = time.perf_counter() - t0
    n_routes, n_steps = task.routes.shape
    best = np.empty((n_routes, n_steps, n_steps), dtype=np.int32)
    localised = np.empty(n_routes, dtype=np.int64)
    rebootstraps = 0
    for r in tqdm(range(n_routes), desc="thesis matcher", unit="route", leave=False,
                  disable=not opts.get("progress", True)):
        res = matcher.match(obs[r], task.turns[r])
        best[r] = res.best_routes
        localised[r] = res.localised_step
        rebootstraps += res.n_rebootstraps
    seconds = time.perf_counter() - t0
    steps = np.arange(n_steps)
    return MethodOutput(estimates=best[:, steps, steps], best_routes=best, seconds=seconds,
                        extra={**matcher.memory_report(), "db_build_seconds": round(t_build, 4),
                               "rebootstraps": int(rebootstraps),
                               "matcher_localised_step": localised.tolist()})
