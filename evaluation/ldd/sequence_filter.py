"""LDD inside the histogram filter: an image sequence treated as a route.

The reference images become the states of a chain (location ``i`` → ``i+1``,
the last one a dead end that stays put); each query frame is an observation
for :class:`~observation_models.ldd_model.LDDModel`. Started at every query
frame, the filter runs for up to ``max_frames`` frames; the top-1 accuracy
after ``L`` frames is the fraction of starts whose most probable state is a
correct reference of the ``L``-th frame. Single-image matching (each query's
best reference alone) is the baseline.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from maps.atomic import save_figure
from maps.errors import DataError
from maps.location_graph import LocationGraph, csr_from_lists
from observation_models.ldd_matching import LDDescriptor, similarity_matrix
from observation_models.ldd_model import LDDModel, fit_softmax_temperature


def route_graph(n: int, name: str = "image sequence") -> LocationGraph:
    """A chain of ``n`` locations in order (successor = next frame; the last one loops on itself)."""
    if n < 1:
        raise DataError("route_graph: need at least one location")
    ip, ix = csr_from_lists([[i + 1] if i + 1 < n else [i] for i in range(n)])
    xy = np.column_stack([np.arange(n, dtype=np.float64), np.zeros(n)])  # frame index as position
    return LocationGraph(xy=xy, heading=np.zeros(n), succ_indptr=ip, succ_indices=ix,
                         bsd=np.zeros((n, 4), np.uint8), name=name, source="frames in order")


def _histogram_filter():
    try:
        from mapfilter.histogram import HistogramFilter
    except ImportError:  # pragma: no cover - the filter lives in a sibling package
        return None
    return HistogramFilter


def filter_accuracy(queries: Sequence[LDDescriptor], refs: Sequence[LDDescriptor],
                    ground_truth: Sequence[frozenset[int]], max_frames: int = 20,
                    temperature: float | None = None, rule: str = "best-pair") -> dict:
    """Top-1 accuracy of the histogram filter with :class:`LDDModel` against route length.

    Parameters
    ----------
    queries, refs
        Descriptors of the query frames (in order) and of the reference images (states).
    ground_truth
        Per query, the reference indices that count as correct.
    max_frames
        Longest route.
    temperature
        Softmax temperature; ``None`` fits it on all query/reference pairs
        (one scalar, so the optimism this adds is small; it is reported).
    rule
        LDD matching rule (:func:`observation_models.ldd_matching.similarity_matrix`).

    Returns
    -------
    dict
        ``frames`` (1..max_frames), ``top1`` (filter), ``single_image`` (each
        frame matched alone, the same for every length), ``temperature``,
        ``n_starts`` per length.
    """
    HistogramFilter = _histogram_filter()
    if HistogramFilter is None:
        raise DataError("mapfilter.histogram.HistogramFilter is not available")
    n_q, n_r = len(queries), len(refs)
    sim = similarity_matrix(queries, refs, rule)
    correct = np.zeros((n_q, n_r), dtype=bool)
    for i, g in enumerate(ground_truth):
        correct[i, sorted(g)] = True
    temp = fit_softmax_temperature(sim, correct) if temperature is None else float(temperature)
    graph = route_graph(n_r, "reference frames")
    model = LDDModel(list(refs), temperature=temp, rule=rule)
    hf = HistogramFilter(graph, model)
    max_frames = int(min(max_frames, n_q))
    hits = np.zeros(max_frames)
    starts = np.zeros(max_frames, dtype=np.int64)
    for s in range(n_q):
        hf.reset()
        for k, belief in enumerate(hf.run(queries[s:s + max_frames])):
            hits[k] += correct[s + k, belief.argmax]
            starts[k] += 1
    single = float(correct[np.arange(n_q), sim.argmax(axis=1)].mean())
    return {"frames": list(range(1, max_frames + 1)), "top1": (hits / np.maximum(starts, 1)).tolist(),
            "single_image": single, "temperature": temp, "n_starts": starts.tolist(),
            "rule": rule, "motion": "uniform successors: location i -> i+1 (the last stays)",
            "temperature_fitted_on_evaluation_pairs": temperature is None}


def plot_filter(result: dict, title: str, target: str | os.PathLike[str]) -> None:
    """Top-1 against frames, filter vs single image (PNG, atomic)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    ax.plot(result["frames"], [100 * v for v in result["top1"]], "o-", label="histogram filter + LDDModel")
    ax.axhline(100 * result["single_image"], color="k", linestyle="--", label="single-image LDD matching")
    ax.set_xlabel("frames observed")
    ax.set_ylabel("top-1 accuracy (%)")
    ax.set_ylim(0, 100)
    ax.grid(True, alpha=0.3)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    save_figure(fig, target, dpi=120)
    plt.close(fig)
