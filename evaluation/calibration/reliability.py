"""Is the reported posterior what it says? Reliability of the probability a filter gives its estimate.

At every step a filter reports an estimate and the posterior probability of
it. Over many steps, the estimates reported at probability p should be right
a share p of the time. :func:`posterior_calibration` measures it:

* **ECE** (expected calibration error): the steps binned by reported
  probability into 10 equal bins, the mean over bins of |accuracy -
  mean probability| weighted by the bin's share of the steps;
* **Brier score**: the mean of (p - correct)²;
* the **accuracy among estimates reported at p ≥ 0.9 and p ≥ 0.99**, with
  their counts (what a robot acting on a confident fix cares about).

:func:`plot_reliability` draws the reliability diagram (accuracy against
reported probability per bin, the diagonal, and the count per bin). Both the
sparse benchmark (``mapfilter evaluate``) and the dense trial use them.

Examples
--------
>>> import numpy as np
>>> p = np.array([0.95, 0.95, 0.95, 0.95, 0.15, 0.15])
>>> correct = np.array([1, 1, 1, 1, 0, 1], dtype=bool)
>>> r = posterior_calibration(p, correct)
>>> round(r["ece"], 4), r["at_0.9"]["count"], r["at_0.9"]["accuracy"]
(0.2333, 4, 1.0)
"""

from __future__ import annotations

import os
import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from maps.errors import DataError

N_BINS = 10
THRESHOLDS = (0.9, 0.99)


def _checked(probability: Any, correct: Any) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(probability, dtype=np.float64).reshape(-1)
    c = np.asarray(correct).reshape(-1)
    if p.shape != c.shape or p.size == 0:
        raise DataError(f"posterior calibration: expected probabilities and correctness of one shape, got "
                        f"{np.shape(probability)} and {np.shape(correct)}")
    if not np.all(np.isfinite(p)) or p.min() < 0 or p.max() > 1 + 1e-9:
        raise DataError("posterior calibration: probabilities must be finite and in [0, 1]")
    return np.minimum(p, 1.0), c.astype(bool)


def reliability_bins(probability: Any, correct: Any, n_bins: int = N_BINS) -> dict[str, list[float]]:
    """Per equal bin of reported probability: its edges, count, mean probability and accuracy (NaN when empty)."""
    p, c = _checked(probability, correct)
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    which = np.minimum(np.searchsorted(edges, p, side="right") - 1, n_bins - 1)  # [lo, hi), the last bin closed
    count = np.bincount(which, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_p = np.bincount(which, weights=p, minlength=n_bins) / count
        accuracy = np.bincount(which, weights=c.astype(np.float64), minlength=n_bins) / count
    return {"edges": edges.round(6).tolist(), "count": count.tolist(), "mean_probability": mean_p.tolist(),
            "accuracy": accuracy.tolist()}


def posterior_calibration(probability: Any, correct: Any, n_bins: int = N_BINS) -> dict[str, Any]:
    """ECE (``n_bins`` equal bins), Brier score, and accuracy with count at p ≥ 0.9 / 0.99 (JSON-ready).

    Parameters
    ----------
    probability
        The posterior probability the filter gave its estimate, any shape.
    correct
        Whether that estimate was right, the same shape.
    """
    p, c = _checked(probability, correct)
    bins = reliability_bins(p, c, n_bins)
    count = np.asarray(bins["count"], dtype=np.float64)
    gap = np.abs(np.nan_to_num(np.asarray(bins["accuracy"])) - np.nan_to_num(np.asarray(bins["mean_probability"])))
    out: dict[str, Any] = {"n": int(p.size), "ece": float((count / p.size * gap).sum()),
                           "brier": float(np.mean((p - c) ** 2)), "accuracy": float(c.mean()),
                           "mean_probability": float(p.mean())}
    for t in THRESHOLDS:
        sel = p >= t
        out[f"at_{t:g}"] = {"count": int(sel.sum()), "accuracy": float(c[sel].mean()) if sel.any() else None}
    out["bins"] = {k: [None if isinstance(v, float) and np.isnan(v) else round(v, 6) if isinstance(v, float) else v
                       for v in vals] for k, vals in bins.items()}
    out["ece"], out["brier"] = round(out["ece"], 6), round(out["brier"], 6)
    out["accuracy"], out["mean_probability"] = round(out["accuracy"], 6), round(out["mean_probability"], 6)
    return out


def reliability_path(plot: str | os.PathLike[str]) -> Path:
    """Where the reliability diagram goes beside a command's ``--plot``: ``<stem>_reliability<suffix>``."""
    path = Path(plot)
    return path.with_name(f"{path.stem}_reliability{path.suffix}")


def plot_reliability(curves: Mapping[str, Mapping[str, Any]], title: str, target: str | os.PathLike[str]) -> None:
    """Reliability diagram: accuracy against reported probability per bin, one line per calibration block.

    ``curves`` maps a label to a :func:`posterior_calibration` result; the
    lower panel shows each bin's share of the steps. Saved atomically.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from maps.atomic import save_figure

    fig, (ax, bx) = plt.subplots(2, 1, figsize=(5.2, 6.0), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    ax.plot([0, 1], [0, 1], color="0.6", linestyle="--", linewidth=1, label="calibrated")
    width = 1.0 / max(len(curves), 1) / N_BINS
    for i, (label, block) in enumerate(curves.items()):
        bins = block["bins"]
        mp = np.array([np.nan if v is None else v for v in bins["mean_probability"]], dtype=float)
        acc = np.array([np.nan if v is None else v for v in bins["accuracy"]], dtype=float)
        ok = np.isfinite(mp)
        ax.plot(mp[ok], acc[ok], marker="o", linewidth=1.5,
                label=f"{label} (ECE {block['ece']:.3f})")
        edges = np.asarray(bins["edges"])
        share = np.asarray(bins["count"], dtype=float) / max(block["n"], 1)
        bx.bar(edges[:-1] + i * width, share, width=width, align="edge", label=label)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_ylabel("accuracy of the estimate")
    ax.set_title("\n".join(textwrap.wrap(title, 60)), fontsize=8)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    bx.set_xlabel("posterior probability reported for the estimate")
    bx.set_ylabel("share of steps")
    bx.set_yscale("log")
    bx.grid(True, alpha=0.3)
    fig.tight_layout()
    save_figure(fig, target, dpi=120)
    plt.close(fig)
