"""``evaluate`` and ``trial`` on a Dask cluster (``--scheduler``): the routes spread over workers, the results those
of the local run; an unreachable scheduler is one line and exit 2."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from _trial_sequences import virtual_sequences

from evaluation.cli import main
from evaluation.dense.run import localise_all, localise_sequence
from evaluation.parallel import Runner, chunk_slices
from evaluation.routes.evaluate import simulated_task_on_graph
from evaluation.routes.fanout import run_method, task_chunk
from evaluation.routes.methods import get_method
from mapfilter import HistogramFilter, OdometryMotion, ParticleFilter
from maps.synthetic import synthetic_city
from observation_models.bsd import BSDModel
from observation_models.odometry import OdometryModel
from observation_models.turns import TurnModel

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as c:
        yield c


def test_chunks_cover_every_route_once():
    for n, k in [(1, 8), (10, 3), (500, 8), (7, 7)]:
        slices = chunk_slices(n, k)
        assert np.concatenate([np.arange(n)[s] for s in slices]).tolist() == list(range(n))
        assert len(slices) == min(n, k)


@pytest.mark.parametrize("method", ["bayes", "particle", "viterbi", "hamming"])
def test_methods_on_chunks_equal_the_whole_task(method, cluster):
    g = synthetic_city(seed=1)
    task = simulated_task_on_graph(g, 0.8, "binary", 13, 15, seed=3, options={"particles": 300, "progress": False})
    whole = get_method(method)(task)
    with Runner(scheduler=cluster.scheduler_address) as runner:
        assert runner.distributed and runner.n_workers == 2
        spread = run_method(task, method, runner)
    np.testing.assert_array_equal(spread.estimates, whole.estimates)
    if whole.best_routes is not None:
        np.testing.assert_array_equal(spread.best_routes, whole.best_routes)
    assert task_chunk(task, slice(4, 9)).options["first_route"] == 4


def test_evaluate_with_a_scheduler_matches_the_local_run(tmp_path: Path, cluster):
    g = synthetic_city(seed=0)
    dataclasses.replace(g, source="synthetic_city(seed=0)").save(tmp_path / "city.npz")
    argv = ["evaluate", "--map", str(tmp_path / "city.npz"), "--method", "particle", "--particles", "500",
            "--routes", "9", "--length", "12", "--turns", "binary"]
    assert main([*argv, "--scheduler", cluster.scheduler_address, "--json", str(tmp_path / "dask.json")]) == 0
    assert main([*argv, "--json", str(tmp_path / "local.json")]) == 0
    dask, local = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("dask", "local"))
    assert dask["top1"] == local["top1"] and dask["n_routes"] == local["n_routes"] == 9
    assert dask["reinitialised_steps"] == local["reinitialised_steps"]


@pytest.mark.parametrize("method", ["bayes", "particle"])
def test_trial_routes_on_a_cluster_equal_the_local_runs(method, cluster):
    g = synthetic_city(seed=2, spacing=2.0)
    seqs = virtual_sequences(g, 6, 12, np.random.default_rng(0))
    motion = OdometryMotion(max_distance_m=30.0, jump_probability=1e-3)
    trans = [OdometryModel(0.15, 2.0), TurnModel("lr", 0.05, 60.0)]
    filt = (HistogramFilter(g, BSDModel(0.9), trans, motion) if method == "bayes"
            else ParticleFilter(g, BSDModel(0.9), 2000, trans, motion, seed=0))
    local = [localise_sequence(filt, s, keep_top=20 if k == 2 else 0) for k, s in enumerate(seqs)]
    with Runner(scheduler=cluster.scheduler_address) as runner:
        spread = localise_all(filt, seqs, runner, keep_top=20, keep_index=2, progress=False)
    assert len(spread) == len(local)
    for a, b in zip(local, spread):
        np.testing.assert_array_equal(a.estimate_latlon, b.estimate_latlon)
        np.testing.assert_array_equal(a.estimate_state, b.estimate_state)
        np.testing.assert_array_equal(a.mode_mass, b.mode_mass)
        assert a.reinitialised == b.reinitialised and (a.posterior_top is None) == (b.posterior_top is None)
    np.testing.assert_array_equal(spread[2].posterior_top[-1][0], local[2].posterior_top[-1][0])


@pytest.mark.parametrize("command", ["evaluate", "trial"])
def test_unreachable_scheduler_is_one_line_and_exit_2(command, tmp_path: Path, capsys):
    g = synthetic_city(seed=0)
    g.save(tmp_path / "city.npz")
    (tmp_path / "area").mkdir()
    (tmp_path / "x.osm.pbf").write_bytes(b"")
    argv = {"evaluate": ["evaluate", "--map", str(tmp_path / "city.npz"), "--json", str(tmp_path / "o.json")],
            "trial": ["trial", "--dataset", str(tmp_path / "area"), "--osm", str(tmp_path / "x.osm.pbf"),
                      "--json", str(tmp_path / "o.json")]}[command]
    assert main([*argv, "--scheduler", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--scheduler tcp://127.0.0.1:9: cannot reach the Dask scheduler" in err[0]
    assert not (tmp_path / "o.json").exists()
