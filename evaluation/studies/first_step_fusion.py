"""Why fused sensors dip below their better part at L = 1: the first step's top-1 and log score against the bits' weight.

At the first observation the filter's posterior is the prior times the
likelihoods, so the effect of a fused sensor's weight can be read off
directly. For each shipped combination of an embedding with ``bsd:resnet18``
the models are built exactly as ``mapfilter evaluate --method bayes`` builds
them (the shipped calibration, the other area's fit, the joint exponents),
and the bits' log-likelihood is multiplied by a factor ``w`` on top of its
fitted exponent (``w = 1``: the shipped fused model; ``w = 0``: the embedding
alone). Reported per ``w``: the top-1 of the first step (the true location is
the posterior's argmax) and its mean log score (the log posterior
probability of the true location), on the area's published routes.

The log score is the proper score the exponents are fitted by. If it rises
with ``w`` up to the fitted weight while the top-1 falls, the dip at L = 1 is
the difference between a proper score and a 0-1 score, not a likelihood that
is wrong.

Run::

    python -m evaluation.studies.first_step_fusion ../shared/data/streetlearn/unionsquare5k \\
        ../shared/data/streetlearn/wallstreet5k --json results/first_step_fusion.json --plot results/first_step_fusion.png
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from typing import Any

import numpy as np

from evaluation.arguments import CommandParser, existing_dir, output_figure, output_file
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from evaluation.routes import filter_methods
from evaluation.routes.evaluate import dataset_task
from maps.atomic import write_json
from maps.streetlearn import StreetLearnArea

#: the combinations studied: an embedding with the published CNN's bits (the bits are the second model)
PAIRS = ("fused:es:s1+bsd:resnet18", "fused:es:s2+bsd:resnet18", "fused:mes:2d+bsd:resnet18",
         "fused:mes:2dsafapolar+bsd:resnet18", "fused:mes:dgcnn2to3+bsd:resnet18")
#: factors on the bits' fitted log-likelihood (1: the shipped fused model, 0: the embedding alone)
WEIGHTS = (0.0, 0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0)


def first_step(folder: str, spec: str, weights: Sequence[float] = WEIGHTS) -> dict[str, Any]:
    """Top-1 and mean log score of the first step of ``spec`` on the area's published routes, per bits' factor."""
    task, _ = dataset_task(folder, spec, "binary", None, None, {})
    with contextlib.redirect_stdout(io.StringIO()):  # the calibration lines: recorded below
        models, obs, info = filter_methods.task_model(task, quiet=True)
    prior = filter_methods.walkable_prior(task)
    log_prior = np.zeros(task.graph.n_states) if prior is None else np.log(np.maximum(prior, 1e-300))
    embedding, bits = (m.log_likelihood_many(o[:, 0], task.graph) for m, o in zip(models, obs))
    truth = task.routes[:, 0]
    rows = np.arange(len(truth))
    top1, score = [], []
    for w in weights:
        post = log_prior[None, :] + embedding + w * bits
        peak = post.max(axis=1, keepdims=True)
        log_norm = peak[:, 0] + np.log(np.exp(post - peak).sum(axis=1))
        top1.append(float((post.argmax(axis=1) == truth).mean()))
        score.append(float((post[rows, truth] - log_norm).mean()))
    return {"weights": list(weights), "top1": top1, "log_score": score, "routes": int(len(truth)),
            "calibration": info["calibration"], "joint_exponents": info.get("joint_exponents")}


def plot(result: dict[str, Any], target: str) -> None:
    """Top-1 (left axis) and log score (right axis) of the first step against the bits' factor, per area."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from maps.atomic import save_figure

    areas = list(result["areas"])
    fig, axes = plt.subplots(2, len(areas), figsize=(6.0 * len(areas), 6.4), squeeze=False)
    for col, area in enumerate(areas):
        for k, (spec, r) in enumerate(result["areas"][area].items()):
            label = spec.removeprefix("fused:").replace("+bsd:resnet18", " + bsd")
            axes[0][col].plot(r["weights"], 100 * np.array(r["top1"]), marker="o", color=f"C{k}", label=label)
            axes[1][col].plot(r["weights"], r["log_score"], marker="o", color=f"C{k}", label=label)
        for row, what in enumerate(("top-1 at L = 1 (%)", "mean log score at L = 1")):
            ax = axes[row][col]
            ax.axvline(1.0, color="k", linestyle=":", linewidth=1)
            ax.set_xlabel("factor on the bits' fitted log-likelihood (1 = shipped, 0 = embedding alone)")
            ax.set_ylabel(what)
            ax.grid(True, alpha=0.3)
        axes[0][col].set_title(f"{area}: the first step, fits from the other area", fontsize=9)
        axes[0][col].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, target, dpi=120)
    plt.close(fig)


@script("python -m evaluation.studies.first_step_fusion")
def main(argv: Sequence[str] | None = None) -> int:
    p = CommandParser(description=__doc__.split("\n")[0])
    p.add_argument("areas", nargs="+", type=existing_dir, help="StreetLearn area folders")
    p.add_argument("--json", type=output_file, required=True)
    p.add_argument("--plot", type=output_figure, default=None)
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        result: dict[str, Any] = {"how": "python -m evaluation.studies.first_step_fusion", "areas": {}}
        for folder in args.areas:
            name = StreetLearnArea(folder).name
            result["areas"][name] = {}
            for spec in PAIRS:
                r = first_step(folder, spec)
                result["areas"][name][spec] = r
                best = int(np.argmax(r["log_score"]))
                print(f"{name:14s} {spec:36s} top-1 at L=1: alone {100 * r['top1'][0]:.1f}, shipped "
                      f"{100 * r['top1'][WEIGHTS.index(1.0)]:.1f}; log score alone {r['log_score'][0]:.3f}, shipped "
                      f"{r['log_score'][WEIGHTS.index(1.0)]:.3f}, best at factor {WEIGHTS[best]:g}", flush=True)
        write_json(args.json, result)
        if args.plot:
            plot(result, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
