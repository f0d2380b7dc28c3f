"""Plots of dense-map trials: error against distance travelled, shares within 5 / 10 / 25 m, along/across error."""

from __future__ import annotations

import os
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from maps.atomic import save_figure  # noqa: E402

FILTERED, SMOOTHED = "tab:blue", "tab:orange"


def _binned_median(errors: np.ndarray, travelled: np.ndarray, bins: np.ndarray) -> np.ndarray:
    which = np.digitize(travelled, bins) - 1
    return np.array([np.median(errors[which == i]) if np.any(which == i) else np.nan for i in range(len(bins) - 1)])


def _series(values: list[float | None]) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=np.float64)


def plot_trial(errors: np.ndarray, travelled: np.ndarray, payload: dict[str, Any],
               target: str | os.PathLike[str], smoothed_errors: np.ndarray | None = None) -> None:
    """The trial at a glance, saved atomically.

    Panels: each route's error against distance travelled (log scale, 5 m
    line) with the median, and the smoothed estimate's median when
    ``smoothed_errors`` is given; the share of routes within 5 / 10 / 25 m
    against route length; when the payload has them, the median along-road
    and across-road error of the routes near the truth against route length.
    Smoothed figures (``payload["smoothed"]``) are drawn dashed beside the
    filtered ones.

    Parameters
    ----------
    errors, travelled
        (R, L) the filtered estimate's error and the distance travelled (m).
    payload
        The trial's JSON payload (:func:`evaluation.dense.scores.score` summary keys,
        ``dataset``, ``method``, ``spacing_m``, ``turns``, ``n_routes``).
    target
        PNG path.
    smoothed_errors
        (R, L) the smoothed estimate's error, if any.
    """
    smoothed = payload.get("smoothed")
    has_along = "median_along_road_near_m" in payload
    n_panels = 3 if has_along else 2
    fig, axes = plt.subplots(1, n_panels, figsize=(5.4 * n_panels, 4.2))
    ax, bx = axes[0], axes[1]

    alpha = float(np.clip(4.0 / max(len(errors), 1), 0.04, 0.5))
    for e, d in zip(errors, travelled):
        ax.plot(d, np.maximum(e, 0.1), color=FILTERED, alpha=alpha, linewidth=0.8)
    bins = np.linspace(0, np.percentile(travelled[:, -1], 90), 25)
    centre = 0.5 * (bins[1:] + bins[:-1])
    ax.plot(centre, _binned_median(errors, travelled, bins), color="black", linewidth=2, label="median (filtered)")
    if smoothed_errors is not None:
        ax.plot(centre, _binned_median(smoothed_errors, travelled, bins), color=SMOOTHED, linewidth=2,
                linestyle="--", label="median (smoothed)")
    ax.axhline(5.0, color="tab:red", linestyle="--", label="5 m")
    ax.set_yscale("log")
    ax.set_xlabel("distance travelled (m)")
    ax.set_ylabel("error (m)")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)

    steps = payload["route_length"]
    keys = sorted((k for k in payload if k.startswith("within_") and k.endswith("m")), key=lambda k: float(k[7:-1]))
    shades = dict(zip(keys, plt.cm.viridis(np.linspace(0.0, 0.8, max(len(keys), 1)))))
    for key in keys:
        bx.plot(steps, 100 * np.asarray(payload[key]), color=shades[key], linewidth=2, label=f"≤ {key[7:-1]} m")
        if smoothed is not None and key in smoothed:
            bx.plot(steps, 100 * np.asarray(smoothed[key]), color=shades[key], linewidth=1.5, linestyle="--",
                    label=f"≤ {key[7:-1]} m smoothed")
    bx.set_xlabel("observations")
    bx.set_ylabel("routes within (%)")
    bx.set_ylim(0, 100)
    bx.legend(fontsize=7)
    bx.grid(True, alpha=0.3)

    if has_along:
        cx = axes[2]
        for summary, style, tag in ((payload, "-", ""), (smoothed, "--", " smoothed")):
            if summary is None:
                continue
            cx.plot(steps, _series(summary["median_along_road_near_m"]), color="tab:purple", linestyle=style,
                    linewidth=2, label=f"along road{tag}")
            cx.plot(steps, _series(summary["median_across_road_near_m"]), color="tab:green", linestyle=style,
                    linewidth=2, label=f"across road{tag}")
        cx.axhline(5.0, color="tab:red", linestyle="--", linewidth=1)
        cx.set_xlabel("observations")
        cx.set_ylabel(f"median |error| of routes within {payload.get('near_m', 25):g} m (m)")
        cx.set_ylim(bottom=0)
        cx.legend(fontsize=7)
        cx.grid(True, alpha=0.3)

    fig.suptitle(f"{payload['dataset']} · {payload['method']} · {payload['spacing_m']:g} m map · turns "
                 f"{payload['turns']} · {payload['n_routes']} routes", fontsize=10)
    fig.tight_layout()
    save_figure(fig, target, dpi=120)
    plt.close(fig)
