"""The Dask path: the same experiment on a local dask.distributed cluster gives the same curves."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from evaluation.cli import main
from evaluation.parallel import Runner
from maps.errors import DataError
from maps.synthetic import synthetic_city

distributed = pytest.importorskip("distributed")


def test_dask_local_cluster_matches_local_run(tmp_path: Path) -> None:
    g = synthetic_city(seed=0)
    dataclasses.replace(g, source="synthetic_city(seed=0)").save(tmp_path / "city.npz")
    argv = ["experiment", "accuracy-sweep", "--map", str(tmp_path / "city.npz"), "--alphas", "0.7,1.0",
            "--routes", "10", "--length", "20"]
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        assert main([*argv, "--scheduler", cluster.scheduler_address, "--out", str(tmp_path / "dask")]) == 0
    assert main([*argv, "--workers", "1", "--out", str(tmp_path / "local")]) == 0
    dask = json.loads((tmp_path / "dask" / "accuracy-sweep.json").read_text())["curves"]
    local = json.loads((tmp_path / "local" / "accuracy-sweep.json").read_text())["curves"]
    for label in local:
        assert dask[label]["top1"] == local[label]["top1"]
        assert dask[label]["localised"] == local[label]["localised"]


def test_unreachable_scheduler_is_a_data_error() -> None:
    with pytest.raises(DataError, match="cannot reach"):
        Runner(scheduler="tcp://127.0.0.1:9", connect_timeout=1.0)
