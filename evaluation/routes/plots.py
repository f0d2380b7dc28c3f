"""Plots of accuracy against route length."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from maps.atomic import save_figure  # noqa: E402


def plot_accuracy_curves(curves: Mapping[str, Sequence[float]], route_length: Sequence[int], title: str,
                         target: str | os.PathLike[str], ylabel: str = "top-1 accuracy (%)",
                         dashed: Sequence[str] = ()) -> None:
    """Plot accuracy (fractions) against route length, one line per curve; saved atomically."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for label, values in curves.items():
        ax.plot(route_length, [100.0 * v for v in values], label=label,
                linestyle="--" if label in dashed else "-", linewidth=1.8)
    ax.set_xlabel("route length (locations)")
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 100)
    ax.set_xlim(1, max(route_length))
    ax.grid(True, alpha=0.3)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    save_figure(fig, target, dpi=120)
    plt.close(fig)
