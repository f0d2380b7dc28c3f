"""The figure of the bit-agreement study: candidates, old versus chosen per area, and the raw-conditioned rates."""

from __future__ import annotations

import os
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from maps.atomic import save_figure  # noqa: E402


def plot_bit_agreement(result: dict[str, Any], target: str | os.PathLike[str]) -> None:
    """Four panels: the criterion per candidate, per-bit agreement old / chosen, P(obs 1) per raw bin."""
    net = result["main_net"]
    fig, axes = plt.subplots(2, 2, figsize=(13, 9))
    _candidates(axes[0, 0], result, net)
    _agreement(axes[0, 1], result, net)
    lk = result["likelihood"]["chosen"]
    _rates(axes[1, 0], lk, bits=(0, 2),
           xlabel="map distance to the junction, bin's upper edge (m; last point: none within 100 m)")
    _rates(axes[1, 1], lk, bits=(1, 3), xlabel="longest run of free rays in the map, bin's upper edge (rays of 2°)")
    fig.suptitle(f"{net} CNN bits against our map: chosen on {result['calibration_area']}, "
                 f"tested on {result['test_area']}", fontsize=11)
    fig.tight_layout()
    save_figure(fig, target, dpi=120)
    plt.close(fig)


def _candidates(ax: Any, r: dict[str, Any], net: str, top: int = 15) -> None:
    ranked = sorted(r["candidates"], key=lambda c: -c["nets"][net]["gain_over_marginal"])
    shown = ranked[:top] + [c for c in ranked[top:] if c["label"] in (r["chosen"]["label"], r["old"]["label"])]
    gain = np.array([c["nets"][net]["gain_over_marginal"] for c in shown])
    colours = ["tab:red" if c["label"] == r["chosen"]["label"] else
               "tab:grey" if c["label"] == r["old"]["label"] else "tab:blue" for c in shown]
    y = np.arange(len(shown))[::-1]
    ax.barh(y, gain, color=colours)
    ax.set_yticks(y, [c["label"] for c in shown], fontsize=7)
    ax.set_xlabel("held-out log-likelihood gain over the marginal (nats/bit)")
    ax.set_title(f"best {top} of {len(ranked)} candidates on {r['calibration_area']} "
                 "(red: chosen, grey: today's)", fontsize=9)
    ax.set_xlim(max(0.0, gain.min() - 0.01), gain.max() + 0.003)


def _agreement(ax: Any, r: dict[str, Any], net: str) -> None:
    names = r["bit_names"]
    x = np.arange(len(names))
    width = 0.2
    k = 0
    for role in ("calibration", "test"):
        a = r["areas"][role]
        for tag, hatch in (("old", "//"), ("chosen", "")):
            vals = 100 * np.array(a[tag]["nets"][net]["agreement"])
            ax.bar(x + (k - 1.5) * width, vals, width, hatch=hatch, color="tab:blue" if role == "calibration"
                   else "tab:orange", edgecolor="black", label=f"{a['area']} {tag}")
            k += 1
    ax.set_xticks(x, names, fontsize=8)
    ax.set_ylim(60, 100)
    ax.set_ylabel(f"{net} bit = map bit at the matched state (%)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(True, axis="y", alpha=0.3)
    ax.set_title("per-bit agreement, today's map (hatched) and the chosen one", fontsize=9)


def _rates(ax: Any, lk: dict[str, Any], bits: tuple[int, ...], xlabel: str) -> None:
    for key, style in (("bin_rates_calibration", "-o"), ("bin_rates_test", "--s")):
        for b in bits:
            rows = [c for c in lk[key][b]["categories"] if c["n"] >= 10 and c["p_obs_1"] is not None]
            xs = [(c["high"] if c["high"] is not None else (c["low"] or 0) + 10) for c in rows]
            order = np.argsort(xs, kind="stable")
            ax.plot(np.array(xs)[order], np.array([c["p_obs_1"] for c in rows])[order], style, markersize=3,
                    label=f"{lk[key][b]['raw']} ({'calibration' if key.endswith('calibration') else 'test'})")
    ax.set_xlabel(xlabel, fontsize=8)
    ax.set_ylabel("P(CNN bit = 1)")
    ax.set_ylim(0, 1)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=6)
    ax.set_title(f"rate of 1s per bin (chosen bins: {lk['chosen_bins']['name']})", fontsize=9)
