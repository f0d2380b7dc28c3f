"""Study: how much the fixed-lag smoother (:mod:`mapfilter.smoothing`) cuts along-road error, against its lag.

Synthetic walks along a straight road and an L-shaped one (a right-angle turn
half way), observations 8–16 m apart, odometry with 10 % relative noise. The
filter's mode is simulated as the truth moved along the road by an along-road
error (σ 6 m) and off it by an across-road error (σ 1 m); the mode's road
heading is the road's direction where the mode lies (so a mode past the corner
already points up the next road). Two kinds of along-road error:

* independent from step to step (ρ = 0): the smoother's best case;
* AR(1) with ρ = 0.9: a filter's estimate, which has already used the same
  odometry, drifts slowly, so neighbouring steps share most of their error.

For each lag the smoother is run once per walk; reported are the RMS
along-road and across-road errors (relative to the truth's road direction)
and the share within 5 m of the raw modes, of the smoothed estimate as it
arrives (``causal``, what a live user and the trial's per-step score see) and
of each step's last refinement (``delayed``, up to ``lag`` observations later).

Run::

    python -m evaluation.studies.smoother_lag --json smoother_lag.json --plot smoother_lag.png
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from evaluation.arguments import CommandParser, int_in, output_figure, output_file, positive_int, seed
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from mapfilter.smoothing import FixedLagSmoother, StepInput
from maps.atomic import write_json
from maps.errors import DataError

LAGS = (1, 2, 5, 10, 20, 40)


@dataclass(frozen=True)
class RoadWalk:
    """One synthetic walk and its simulated filter modes (metres east/north, compass degrees)."""

    truth_xy: np.ndarray  # (L, 2)
    truth_heading_deg: np.ndarray  # (L,)
    mode_xy: np.ndarray  # (L, 2)
    mode_heading_deg: np.ndarray  # (L,)
    odometry_m: np.ndarray  # (L-1,)


def _polyline(shape: str, length_m: float) -> np.ndarray:
    if shape == "straight":
        return np.array([[0.0, 0.0], [length_m, 0.0]])
    if shape == "L":  # east, then a left turn to the north
        half = length_m / 2
        return np.array([[0.0, 0.0], [half, 0.0], [half, half]])
    raise DataError(f"shape {shape!r}: expected 'straight' or 'L'")


def _on_polyline(vertices: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points at arc lengths ``s`` (clipped to the line) and the line's compass heading there."""
    seg = np.diff(vertices, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    s = np.clip(s, 0.0, cum[-1])
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    unit = seg[k] / seg_len[k, None]
    return vertices[k] + (s - cum[k])[:, None] * unit, np.degrees(np.arctan2(unit[:, 0], unit[:, 1])) % 360.0


def road_walk(shape: str, n_steps: int, rng: np.random.Generator, along_sigma_m: float = 6.0,
              across_sigma_m: float = 1.0, rho: float = 0.0, odometry_noise: float = 0.1,
              step_m: tuple[float, float] = (8.0, 16.0)) -> RoadWalk:
    """A walk of ``n_steps`` observations along a ``"straight"`` or ``"L"`` road with simulated filter modes.

    The along-road error is AR(1) with correlation ``rho`` and stationary σ
    ``along_sigma_m``; the across-road error is independent, σ ``across_sigma_m``.
    """
    steps = rng.uniform(*step_m, n_steps - 1)
    s = np.concatenate([[0.0], np.cumsum(steps)]) + 3 * along_sigma_m  # room for errors before the start
    line = _polyline(shape, float(s[-1] + 3 * along_sigma_m))
    truth, heading = _on_polyline(line, s)
    e = np.empty(n_steps)
    e[0] = along_sigma_m * rng.standard_normal()
    for k in range(1, n_steps):
        e[k] = rho * e[k - 1] + np.sqrt(1 - rho * rho) * along_sigma_m * rng.standard_normal()
    mode, mode_heading = _on_polyline(line, s + e)
    left = np.column_stack([-np.cos(np.radians(mode_heading)), np.sin(np.radians(mode_heading))])
    mode = mode + left * (across_sigma_m * rng.standard_normal(n_steps))[:, None]
    odo = np.maximum(steps * (1 + odometry_noise * rng.standard_normal(n_steps - 1)), 0.0)
    return RoadWalk(truth, heading, mode, mode_heading, odo)


def along_across(estimate_xy: np.ndarray, truth_xy: np.ndarray, truth_heading_deg: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Error components along the truth's direction of travel and across it (to the right positive)."""
    h = np.radians(truth_heading_deg)
    d = estimate_xy - truth_xy
    return d[..., 0] * np.sin(h) + d[..., 1] * np.cos(h), d[..., 0] * np.cos(h) - d[..., 1] * np.sin(h)


def run_walk(walk: RoadWalk, lag: int, along_sigma_m: float, across_sigma_m: float,
             odometry_noise: float, robust: str | None = "huber") -> tuple[np.ndarray, np.ndarray]:
    """(causal, delayed) smoothed positions, (L, 2) each, from one pass of the smoother."""
    smoother = FixedLagSmoother(lag=lag, odometry_sigma_rel=odometry_noise, along_road_sigma_m=along_sigma_m,
                                across_road_sigma_m=across_sigma_m, robust=robust)
    causal, delayed = [], []
    for k in range(len(walk.mode_xy)):
        res = smoother.add(StepInput(xy=walk.mode_xy[k], road_heading_deg=float(walk.mode_heading_deg[k]),
                                     odometry_m=None if k == 0 else float(walk.odometry_m[k - 1])))
        causal.append(res.xy)
        delayed.append(res.xy)
        for j, p in zip(res.window_steps, res.window_xy):
            delayed[int(j)] = p
    return np.array(causal), np.array(delayed)


def _summary(est: np.ndarray, walks: list[RoadWalk]) -> dict[str, float]:
    truth = np.stack([w.truth_xy for w in walks])
    along, across = along_across(est, truth, np.stack([w.truth_heading_deg for w in walks]))
    return {"rms_along_m": round(float(np.sqrt(np.mean(along ** 2))), 3),
            "rms_across_m": round(float(np.sqrt(np.mean(across ** 2))), 3),
            "within_5m": round(float(np.mean(np.hypot(along, across) <= 5.0)), 4)}


def study(n_walks: int, n_steps: int, seed: int, lags: tuple[int, ...] = LAGS, along_sigma_m: float = 6.0,
          across_sigma_m: float = 1.0, odometry_noise: float = 0.1, robust: str | None = "huber",
          progress: bool = True) -> dict[str, Any]:
    """Every shape × correlation × lag; the JSON-ready result."""
    from tqdm import tqdm

    cases = [(shape, rho) for shape in ("straight", "L") for rho in (0.0, 0.9)]
    out: dict[str, Any] = {"n_walks": n_walks, "n_steps": n_steps, "seed": seed, "along_sigma_m": along_sigma_m,
                           "across_sigma_m": across_sigma_m, "odometry_noise": odometry_noise, "robust": robust,
                           "lags": list(lags),
                           "cases": []}
    t0 = time.perf_counter()
    bar = tqdm(total=len(cases) * len(lags), desc="smoother lag study", unit="config", disable=not progress)
    for shape, rho in cases:
        rng = np.random.default_rng(seed)
        walks = [road_walk(shape, n_steps, rng, along_sigma_m, across_sigma_m, rho, odometry_noise)
                 for _ in range(n_walks)]
        case: dict[str, Any] = {"shape": shape, "rho": rho,
                                "raw": _summary(np.stack([w.mode_xy for w in walks]), walks),
                                "causal": [], "delayed": []}
        for lag in lags:
            runs = [run_walk(w, lag, along_sigma_m, across_sigma_m, odometry_noise, robust) for w in walks]
            case["causal"].append(_summary(np.stack([r[0] for r in runs]), walks))
            case["delayed"].append(_summary(np.stack([r[1] for r in runs]), walks))
            bar.update()
        out["cases"].append(case)
    bar.close()
    out["seconds"] = round(time.perf_counter() - t0, 2)
    return out


def plot(result: dict[str, Any], target: str) -> None:
    """RMS along-road error against lag, one panel per shape, raw modes as dotted lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from maps.atomic import save_figure

    shapes = sorted({c["shape"] for c in result["cases"]}, reverse=True)
    fig, axes = plt.subplots(1, len(shapes), figsize=(5.2 * len(shapes), 4), squeeze=False)
    colours = {0.0: "tab:blue", 0.9: "tab:orange"}
    for ax, shape in zip(axes[0], shapes):
        for c in (c for c in result["cases"] if c["shape"] == shape):
            col = colours.get(c["rho"], "tab:green")
            ax.axhline(c["raw"]["rms_along_m"], color=col, linestyle=":", label=f"raw modes, ρ={c['rho']:g}")
            ax.plot(result["lags"], [v["rms_along_m"] for v in c["causal"]], "o-", color=col,
                    label=f"smoothed as it arrives, ρ={c['rho']:g}")
            ax.plot(result["lags"], [v["rms_along_m"] for v in c["delayed"]], "s--", color=col,
                    label=f"last refinement, ρ={c['rho']:g}")
        ax.set_xscale("log")
        ax.set_xlabel("lag (observations)")
        ax.set_ylabel("RMS along-road error (m)")
        ax.set_ylim(bottom=0)
        ax.set_title(f"{shape} road", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"fixed-lag smoother · {result['n_walks']} walks × {result['n_steps']} observations · "
                 f"mode σ along {result['along_sigma_m']:g} m, across {result['across_sigma_m']:g} m · "
                 f"odometry {100 * result['odometry_noise']:g} % · robust {result['robust']}", fontsize=9)
    fig.tight_layout()
    save_figure(fig, target, dpi=120)
    plt.close(fig)


@script("python -m evaluation.studies.smoother_lag")
def main(argv: list[str] | None = None) -> int:
    p = CommandParser(description=__doc__.splitlines()[0])
    p.add_argument("--walks", type=positive_int, default=50)
    p.add_argument("--steps", type=int_in(2), default=40)
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--json", type=output_file, required=True)
    p.add_argument("--plot", type=output_figure, default=None)
    p.add_argument("--robust", default="huber", choices=("huber", "cauchy", "none"),
                   help="robust kernel on the road priors")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        result = study(args.walks, args.steps, args.seed, robust=None if args.robust == "none" else args.robust,
                       progress=not args.quiet)
        write_json(args.json, result)
        if args.plot:
            plot(result, args.plot)
    for c in result["cases"]:
        print(f"{c['shape']:>8} ρ={c['rho']:g}: raw along {c['raw']['rms_along_m']:.2f} m, across "
              f"{c['raw']['rms_across_m']:.2f} m, within 5 m {100 * c['raw']['within_5m']:.1f} %")
        for lag, a, b in zip(result["lags"], c["causal"], c["delayed"]):
            print(f"    lag {lag:>2}: as it arrives along {a['rms_along_m']:.2f} / across {a['rms_across_m']:.2f} m "
                  f"({100 * a['within_5m']:.1f} % ≤ 5 m); last refinement along {b['rms_along_m']:.2f} / across "
                  f"{b['rms_across_m']:.2f} m ({100 * b['within_5m']:.1f} %)")
    print(f"  {result['seconds']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
