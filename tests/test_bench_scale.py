"""The city-scale benchmark runs end to end (tiny maps; the speed targets are checked by running it, not here)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from evaluation.benchmarks import bench_scale


@pytest.mark.slow
def test_bench_scale_end_to_end(tmp_path, capsys):
    out = tmp_path / "bench"
    assert bench_scale.main(["--sizes", "600", "--dense-sizes", "1500", "--osm", "", "--out", str(out)]) == 0
    payload = json.loads((out / "bench_scale.json").read_text())
    sparse, dense = payload["results"]
    assert sparse["spec"]["spacing"] == 10.0 and dense["spec"]["spacing"] == bench_scale.DENSE_SPACING_M
    assert set(sparse["methods"]) == {"uniform", "no-uturn"}
    assert set(dense["methods"]) == {"uniform", "no-uturn", "odometry"}
    # the particle filter is timed beside the uniform motion (and odometry on the dense map)
    assert "particle" in sparse["methods"]["uniform"] and "particle" in dense["methods"]["odometry"]
    assert dense["methods"]["odometry"]["particle"]["seconds_per_step"] > 0
    for r in (sparse, dense):
        assert r["n_states"] > 300 and r["build_s"] > 0 and r["build_peak_mib"] >= r["rss_before_build_mib"] > 0
        for name, m in r["methods"].items():
            assert m["seconds_per_step"] > 0 and m["exact_seconds_per_step"] > 0, name
            if "bound_s" in m:
                assert 0 < m["bound_s"] and m["bound_bytes"] >= 8 * r["n_states"]
    printed = capsys.readouterr().out
    assert printed.count("synthetic 10 m") >= 2 and printed.count("synthetic 2 m") >= 2  # rows of both maps in every table
    assert (out / "bench_scale.md").read_text().strip() in printed
    assert (out / "bench_scale.png").stat().st_size > 10_000


def test_bench_scale_bad_sizes(capsys):
    assert bench_scale.main(["--sizes", "ten", "--out", "/nonexistent/never-written"]) == 2
    assert "--sizes" in capsys.readouterr().err


def test_the_bound_reads_every_byte_as_words():
    """The bound streams each array's bytes as 8-byte words, whatever its type (numpy reduces two-byte codes far
    slower than memory speed), and counts every byte."""
    codes = np.arange(9, dtype=np.uint16)
    words = bench_scale._words(codes)
    assert words.dtype == np.uint64 and words.size == 2
    assert words.tobytes() == codes.tobytes()[:16]
    assert bench_scale._words(np.zeros((3, 4), dtype=np.int64)[:, 1]).size == 3  # a strided view is copied first
    seconds, n_bytes = bench_scale.stream_seconds([codes, np.ones(5)])
    assert n_bytes == 18 + 40 and seconds > 0


@pytest.mark.slow
def test_bench_memory_end_to_end(tmp_path, capsys):
    from evaluation.benchmarks import bench_memory

    out = tmp_path / "bm"
    assert bench_memory.main(["--states", "1500", "--runs", "2", "--out", str(out)]) == 0
    now = json.loads((out / "bench_memory.json").read_text())
    assert all(s in now for s in bench_memory.STAGES) and now["n_states"] > 1000
    assert now["representation"] == "along the roads" and now["twin_shares_tables"]
    for run in now["runs"]:  # each run in its own process, its figures consistent
        assert run["process peak"] >= run["map"] + run["build peak"] - 1e-6 and run["build peak"] > 0
    assert len(now["runs"]) == 2
    for s in bench_memory.STAGES:  # the median of the runs, within their range
        lo, hi = now["range"][s]
        assert lo <= now[s] <= hi and [lo, hi] == sorted(r[s] for r in now["runs"])
    assert "the median of 2 runs" in capsys.readouterr().out
    # the before of a comparison: printed as before → now
    assert bench_memory.main(["--states", "1500", "--runs", "1", "--before", str(out / "bench_memory.json")]) == 0
    assert "→" in capsys.readouterr().out


def test_bench_memory_refuses_bad_input(tmp_path, capsys):
    from evaluation.benchmarks import bench_memory

    bad = tmp_path / "not.json"
    bad.write_text("{")
    out = tmp_path / "never"
    assert bench_memory.main(["--before", str(bad), "--out", str(out)]) == 2
    assert "--before" in capsys.readouterr().err and not out.exists()
    assert bench_memory.main(["--tree", str(tmp_path), "--out", str(out)]) == 2
    assert "--tree" in capsys.readouterr().err and not out.exists()
    assert bench_memory.main(["--states", "10"]) == 2
    assert "--states" in capsys.readouterr().err
    # an output that would overwrite the input --before: refused before any work
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "bench_memory.json").write_text('{"a": 1}')
    assert bench_memory.main(["--before", str(kept / "bench_memory.json"), "--out", str(kept)]) == 2
    assert "overwrite" in capsys.readouterr().err and (kept / "bench_memory.json").read_text() == '{"a": 1}'


def test_bench_dense_step_end_to_end(tmp_path, capsys):
    """This tree against itself: the same results at every step, and the JSON, table and plot written."""
    from evaluation.benchmarks import bench_dense_step

    repo = Path(bench_dense_step.__file__).resolve().parents[2]
    out = tmp_path / "bds"
    assert bench_dense_step.main(["--tree", str(repo), "--states", "2000", "--routes", "1", "--steps", "6",
                                  "--reps", "1", "--quiet", "--out", str(out)]) == 0
    result = json.loads((out / "bench_dense_step.json").read_text())
    assert len(result["steps"]) == 4 and result["states"] > 1000
    assert all(s["serial_identical"] and s["threaded_identical"] for s in result["steps"])
    assert result["summary"][-1]["live"] == "all steps" and result["summary"][-1]["steps"] == 4
    assert "identical at every step" in capsys.readouterr().out
    assert (out / "bench_dense_step.md").exists() and (out / "bench_dense_step.png").stat().st_size > 0


def test_bench_dense_step_loads_each_tree_as_a_package_of_its_own():
    """Each tree's mapfilter under its own name, importing itself (not the library): its own kernels, compiled
    without a cache (numba keeps one cache per file: a module loaded from a file of the library's put its classes
    in the index of the library's cache, which the library's import could then not read); afterwards the copies,
    their modules and their path are gone, and ``njit`` is numba's own again."""
    import sys

    import numba
    from numba.core.caching import NullCache

    from evaluation.benchmarks import bench_dense_step

    repo = Path(bench_dense_step.__file__).resolve().parents[2]
    njit, path = numba.njit, list(sys.path)
    with bench_dense_step.trees_as_packages({"mapfilter_for_the_test": repo}) as loaded:
        pkg = loaded["mapfilter_for_the_test"]
        folder = Path(pkg.__file__).parents[1]
        assert pkg.HistogramFilter.__module__.startswith("mapfilter_for_the_test.")
        assert pkg._histogram_kernel.predict_dense is pkg._road_kernel.predict_dense
        kernels = [v for v in vars(pkg._road_kernel).values() if isinstance(v, numba.core.registry.CPUDispatcher)]
        assert len(kernels) > 10 and all(isinstance(k._cache, NullCache) for k in kernels)
        assert numba.njit is njit
    assert not folder.exists() and sys.path == path
    assert not any(name.startswith("mapfilter_for_the_test") for name in sys.modules)
    from mapfilter import _road_kernel

    assert not isinstance(_road_kernel.predict_dense._cache, NullCache)


def test_bench_dense_step_refuses_bad_input(tmp_path, capsys):
    from evaluation.benchmarks import bench_dense_step

    out = tmp_path / "out"
    assert bench_dense_step.main(["--tree", str(tmp_path), "--out", str(out)]) == 2  # not a checkout
    assert "--tree" in capsys.readouterr().err and not out.exists()
    assert bench_dense_step.main(["--tree", str(tmp_path), "--steps", "2"]) == 2
    assert "--steps" in capsys.readouterr().err
    assert bench_dense_step.main(["--tree", str(tmp_path), "--routes", "5"]) == 2  # bench_scale simulates 4
    assert "--routes" in capsys.readouterr().err


def test_the_heaps_settings_are_recorded(monkeypatch):
    """glibc's MALLOC_* settings change what a build leaves resident: the benchmarks record them and say so."""
    import os

    from evaluation.benchmarks import bench_memory

    for key in [k for k in os.environ if k.startswith("MALLOC_")]:
        monkeypatch.delenv(key)
    monkeypatch.setenv("MALLOC_MMAP_THRESHOLD_", "4194304")
    assert bench_scale.allocator_env() == {"MALLOC_MMAP_THRESHOLD_": "4194304"}
    now = {s: 1.0 for s in bench_memory.STAGES} | {"setup_s": 1.0, "n_states": 1000, "libraries_mib": 100.0,
                                                   "twin_shares_tables": True,
                                                   "allocator": bench_scale.allocator_env()}
    assert "MALLOC_MMAP_THRESHOLD_=4194304" in bench_memory.table(now, None).splitlines()[0]
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_")
    assert "C heap" not in bench_memory.table(now | {"allocator": bench_scale.allocator_env()}, None)


def test_bench_class_index_end_to_end(tmp_path, capsys):
    """Both index types on the same beliefs: identical results on both kernels, and the JSON and table written."""
    from evaluation.benchmarks import bench_class_index

    out = tmp_path / "bci"
    assert bench_class_index.main(["--states", "2000", "--routes", "1", "--steps", "5", "--reps", "1",
                                   "--out", str(out)]) == 0
    rows = json.loads((out / "bench_class_index.json").read_text())["rows"]
    assert [r["motion"] for r in rows] == ["odometry", "no-uturn"]
    assert all(r["identical"] and r["steps"] == 3 and r["states"] > 1000 and r["ratio"] > 0 for r in rows)
    assert "identical" in capsys.readouterr().out and (out / "bench_class_index.md").exists()


def test_bench_class_index_refuses_bad_input(tmp_path, capsys):
    from evaluation.benchmarks import bench_class_index

    out = tmp_path / "out"
    assert bench_class_index.main(["--states", "10", "--out", str(out)]) == 2
    assert "--states" in capsys.readouterr().err and not out.exists()
    assert bench_class_index.main(["--steps", "2"]) == 2
    assert "--steps" in capsys.readouterr().err
    assert bench_class_index.main(["--routes", "5", "--out", str(out)]) == 2  # bench_scale simulates 4
    assert "--routes" in capsys.readouterr().err and not out.exists()


def test_bench_pull_step_end_to_end(tmp_path, capsys):
    """This tree against itself: the same pull at every step of both motions, and the JSON, table and plot."""
    from evaluation.benchmarks import bench_pull_step

    repo = Path(bench_pull_step.__file__).resolve().parents[2]
    out = tmp_path / "bps"
    assert bench_pull_step.main(["--tree", str(repo), "--states", "2000", "--routes", "1", "--steps", "6",
                                 "--reps", "1", "--quiet", "--out", str(out)]) == 0
    result = json.loads((out / "bench_pull_step.json").read_text())
    assert [row["motion"] for row in result["summary"]] == ["uniform", "no-uturn"]
    for row in result["summary"]:
        assert row["steps"] == 4 and row["identical"] and row["l1_max"] == 0.0 and row["bound_ms"] > 0.0
    assert all(len(m["records"]) == 4 for m in result["motions"].values())
    assert "| uniform |" in capsys.readouterr().out
    assert (out / "bench_pull_step.md").exists() and (out / "bench_pull_step.png").stat().st_size > 0


def test_bench_pull_step_refuses_bad_input(tmp_path, capsys):
    from evaluation.benchmarks import bench_pull_step

    out = tmp_path / "out"
    assert bench_pull_step.main(["--tree", str(tmp_path), "--out", str(out)]) == 2  # not a checkout
    assert "--tree" in capsys.readouterr().err and not out.exists()
    assert bench_pull_step.main(["--tree", str(tmp_path), "--motions", "odometry"]) == 2
    assert "--motions" in capsys.readouterr().err
