"""Real-data checks on the StreetLearn benchmark (../shared): the Bayes filter at or above the published search."""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.routes.evaluate import dataset_task, evaluate_task
from evaluation.routes.filter_methods import task_calibration, task_model
from mapfilter import HammingRouteMatcher, NoUTurn, ViterbiMatcher
from maps.errors import DataError
from observation_models import TurnModel

AREAS = ("unionsquare5k", "wallstreet5k")


@pytest.mark.slow
@pytest.mark.parametrize("area", AREAS)
def test_bayes_at_or_above_published_route_search(streetlearn_dir, area):
    """Item 7: bsd:resnet18, binary turns at 30°: top-1 (current) >= published top-1 (last 5) for every L >= 5."""
    task, sl = dataset_task(streetlearn_dir / area, "bsd:resnet18", "binary", None)
    calib = task_calibration(task, "bsd:resnet18")
    assert area not in calib.areas and calib.areas  # a shipped fit that saw none of this area: no leakage
    ref = sl.reference_for("bsd:resnet18", "binary")
    payload = evaluate_task(task, "bayes", area, "bsd:resnet18", ref.top1_hits).payload
    ours, published = np.array(payload["top1"]), np.array(payload["published_top1_last5"])
    assert np.all(ours[4:] >= published[4:] - 1e-9), (ours - published)[4:].round(3).tolist()
    assert payload["reinitialised_steps"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("turns", ["none", "lr"])
def test_bayes_other_turn_modes_run(streetlearn_dir, turns):
    task, _ = dataset_task(streetlearn_dir / "unionsquare5k", "bsd:resnet18", turns, 100)
    payload = evaluate_task(task, "bayes", "unionsquare5k", "bsd:resnet18").payload
    assert payload["top1"][-1] > 0.5 and np.all(np.isfinite(payload["top1"]))


@pytest.mark.slow
def test_hamming_viterbi_matches_published_search_on_real_routes(streetlearn_dir):
    task, sl = dataset_task(streetlearn_dir / "wallstreet5k", "bsd:resnet18", "binary", 60)
    obs = task.observations(0)
    vm = ViterbiMatcher(task.graph, None, TurnModel("binary", 0.0, 30), NoUTurn())
    hrm = HammingRouteMatcher(task.graph, turn_threshold=30)
    compared = 0
    for r in range(len(task.routes)):
        res = vm.match(obs[r], task.turns[r])
        pub = hrm.search(obs[r], task.turns[r], "binary")
        for m in range(4, 40, 5):
            v = res.routes[m, : m + 1]
            if not res.tie[m] and v[0] >= 0 and len(set(v.tolist())) == m + 1:
                np.testing.assert_array_equal(v, pub.best_route(m))
                compared += 1
    assert compared > 100


@pytest.mark.slow
def test_calibration_never_leaks(streetlearn_dir, tmp_path):
    """A calibration area holding the evaluated panoramas (the area itself, or a copy) is refused."""
    import shutil

    copy = tmp_path / "backup_of_union"
    shutil.copytree(streetlearn_dir / "unionsquare5k", copy)
    for calib in (streetlearn_dir / "unionsquare5k", copy):
        task, _ = dataset_task(streetlearn_dir / "unionsquare5k", "bsd:resnet18", "binary", 5,
                               options={"calibration": str(calib)})
        with pytest.raises(DataError, match="leaks"):
            task_model(task)
    # the copy is itself an unseen folder: its default is the fit that left its panoramas out
    task, _ = dataset_task(copy, "bsd:resnet18", "binary", 5)
    assert task_calibration(task, "bsd:resnet18").areas == ("wallstreet5k",)


@pytest.mark.slow
def test_missing_source_and_fused_sources(streetlearn_dir):
    with pytest.raises(DataError, match="bsd:nonet"):
        dataset_task(streetlearn_dir / "unionsquare5k", "bsd:nonet", "binary", 5)
    task, _ = dataset_task(streetlearn_dir / "unionsquare5k", "fused:bsd:resnet18+es:s1", "binary", 20)
    models, obs, info = task_model(task)
    assert len(models) == 2 and len(obs) == 2
    payload = evaluate_task(task, "bayes", "unionsquare5k", "fused").payload
    assert payload["top1"][-1] > 0.8
