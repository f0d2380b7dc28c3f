"""Plots of dense-map trials: error against distance travelled, share within 5 m against route length."""

from __future__ import annotations

import os
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from maps.atomic import save_figure  # noqa: E402


def plot_trial(errors: np.ndarray, travelled: np.ndarray, payload: dict[str, Any],
               target: str | os.PathLike[str]) -> None:
    """Left: each route's error against distance travelled (log scale, 5 m line) with the median;
    right: share of routes within 5 m against route length. Saved atomically."""
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    alpha = float(np.clip(4.0 / max(len(errors), 1), 0.04, 0.5))
    for e, d in zip(errors, travelled):
        ax.plot(d, np.maximum(e, 0.1), color="tab:blue", alpha=alpha, linewidth=0.8)
    bins = np.linspace(0, np.percentile(travelled[:, -1], 90), 25)
    centre = 0.5 * (bins[1:] + bins[:-1])
    which = np.digitize(travelled, bins) - 1
    med = [np.median(errors[which == i]) if np.any(which == i) else np.nan for i in range(len(centre))]
    ax.plot(centre, med, color="black", linewidth=2, label="median")
    ax.axhline(5.0, color="tab:red", linestyle="--", label="5 m")
    ax.set_yscale("log")
    ax.set_xlabel("distance travelled (m)")
    ax.set_ylabel("error (m)")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    bx.plot(payload["route_length"], 100 * np.asarray(payload["within_5m"]), linewidth=2)
    bx.set_xlabel("observations")
    bx.set_ylabel("routes within 5 m (%)")
    bx.set_ylim(0, 100)
    bx.grid(True, alpha=0.3)
    fig.suptitle(f"{payload['dataset']} · {payload['method']} · {payload['spacing_m']:g} m map · turns "
                 f"{payload['turns']} · {payload['n_routes']} routes", fontsize=10)
    fig.tight_layout()
    save_figure(fig, target, dpi=120)
    plt.close(fig)
