"""Real data: the route matcher reproduces the published rankings of both StreetLearn areas exactly."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evaluation.cli import main
from evaluation.routes.evaluate import dataset_task
from evaluation.routes.methods import get_method
from evaluation.routes.metrics import last_k_hits
from maps.streetlearn import StreetLearnArea

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("area", ["unionsquare5k", "wallstreet5k"])
@pytest.mark.parametrize("turns, reference", [("binary", "bsd_turns1"), ("none", "bsd_turns0")])
def test_hamming_reproduces_published_rankings(streetlearn_dir, area, turns, reference):
    folder = streetlearn_dir / area
    task, sl = dataset_task(folder, "bsd:resnet18", turns, None)
    out = get_method("hamming")(task)
    hits = last_k_hits(out.best_routes, task.routes)
    published = sl.reference(reference).top1_hits
    assert hits.shape == published.shape == (500, 40)
    assert np.array_equal(hits, published), f"{int((hits != published).sum())} of 20000 rankings differ"


def test_evaluate_cli_on_real_area(streetlearn_dir, tmp_path):
    out = tmp_path / "ws.json"
    assert main(["evaluate", "--dataset", str(streetlearn_dir / "wallstreet5k"), "--turns", "binary",
                 "--routes", "100", "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert payload["max_abs_diff_vs_published"] <= 0.01
    assert len(payload["published_top1_last5"]) == 40


def test_published_turn_files_equal_turns_from_headings(streetlearn_dir):
    from maps.turns import route_turns

    for area in ("unionsquare5k", "wallstreet5k"):
        sl = StreetLearnArea(streetlearn_dir / area)
        ours = np.stack([route_turns(sl.graph.heading, r, "binary", 30.0) for r in sl.test_routes])
        assert np.array_equal(ours, sl.published_turns(30))
