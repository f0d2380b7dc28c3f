"""The first-step fusion study reads the filter's own first step: factor 0 is the embedding alone, 1 the fused model."""

from __future__ import annotations

import contextlib
import io

import pytest

from evaluation.routes.evaluate import dataset_task, evaluate_task
from evaluation.studies.first_step_fusion import first_step


def _top1_first(folder, spec: str) -> float:
    task, _ = dataset_task(folder, spec, "binary", None, None, {})
    with contextlib.redirect_stdout(io.StringIO()):
        return float(evaluate_task(task, "bayes", "unionsquare5k", spec).payload["top1"][0])


@pytest.mark.slow
def test_the_studys_ends_are_the_filters_first_step(streetlearn_dir):
    folder = streetlearn_dir / "unionsquare5k"
    r = first_step(folder, "fused:es:s1+bsd:resnet18", weights=(0.0, 1.0))
    assert r["top1"][0] == pytest.approx(_top1_first(folder, "es:s1"))
    assert r["top1"][1] == pytest.approx(_top1_first(folder, "fused:es:s1+bsd:resnet18"))
    assert r["log_score"][1] > r["log_score"][0]  # the bits add to the truth's probability at the first step
