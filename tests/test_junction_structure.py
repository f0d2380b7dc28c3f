"""The junction-structure diagnostic: its crossings are the pairwise chain's, and its counts are right."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evaluation.benchmarks import bench_scale as B
from evaluation.benchmarks import junction_structure as J


@pytest.fixture(scope="module")
def dense_pair():
    """A 2 m synthetic city's exact odometry filter along the roads, and the same on its pairwise chain."""
    graph = B.build_map({"kind": "synthetic", "states": 2000, "spacing": B.DENSE_SPACING_M, "seed": 0})
    return (B.make_filter(graph, "odometry", B.ACCURACY, exact=True),
            B.make_filter(graph, "odometry", B.ACCURACY, exact=True, pairs=True))


def test_the_crossings_are_the_pairwise_chains_moves_off_the_runs(dense_pair):
    """Every move of the pairwise chain that is not one of a run's kernel moves, with its codes, and no other."""
    along, pairs = dense_pair
    t = along.setup.road_tables
    cx = J.crossings(t)
    c = pairs.setup.chain
    src = np.repeat(np.arange(c.n_states), np.diff(c.indptr))
    dst = c.indices
    run_of = np.searchsorted(t.run_start, np.arange(c.n_states), side="right") - 1
    reach = (t.kern_ptr[t.run_kernel + 1] - t.kern_ptr[t.run_kernel])[run_of[src]]
    in_run = (run_of[src] == run_of[dst]) & (dst >= src) & (dst - src < reach)
    ev, cond = pairs.setup.trans.fwd["evidence"], pairs.setup.trans.fwd["conditional"]
    expected = sorted(zip(src[~in_run], dst[~in_run], ev[~in_run], cond[~in_run], strict=True))
    source = t.run_start[cx["run"] + 1] - 1 - cx["m"]
    got = sorted(zip(source, cx["far"], cx["ev"], cx["cond"], strict=True))
    assert len(got) == along.setup.road.n_crossing > 1000
    assert [tuple(map(int, x)) for x in got] == [tuple(map(int, x)) for x in expected]
    assert np.all(cx["j"] >= 0) and np.all(cx["m"] >= 0)
    assert np.all(t.run_start[cx["target_run"]] + cx["j"] == cx["far"])


def _cx(rows):
    a = np.asarray(rows, dtype=np.int64)
    return {"run": a[:, 0], "target_run": a[:, 1], "m": a[:, 2], "j": a[:, 3], "ev": a[:, 4], "cond": a[:, 5],
            "far": a[:, 3]}


def test_the_blocks_are_counted_by_their_codes():
    cx = _cx([
        # block (0, 1): codes a function of m + j, one evidence code: Hankel
        (0, 1, 0, 0, 7, 10), (0, 1, 1, 0, 7, 20), (0, 1, 0, 1, 7, 20), (0, 1, 1, 1, 7, 30),
        # block (0, 2): m + j = 1 at codes 20 and 23 (spread 3)
        (0, 2, 0, 0, 7, 10), (0, 2, 1, 0, 7, 20), (0, 2, 0, 1, 7, 23),
        # block (3, 1): Hankel codes but two evidence codes
        (3, 1, 0, 0, 1, 5), (3, 1, 1, 0, 2, 9),
    ])
    s = J.structure(cx)
    assert s["crossings"] == 9 and s["blocks"] == 3 and s["blocks_one_evidence"] == 2
    assert s["hankel_blocks"] == 1 and s["hankel_crossings"] == 4 and s["hankel_share"] == pytest.approx(4 / 9)
    assert s["offsets_differing"] == 1 and s["code_spread"]["2-3"] == 1 and sum(s["code_spread"].values()) == 1
    assert J.structure(_cx(np.zeros((0, 6))))["crossings"] == 0


def test_junction_structure_end_to_end(tmp_path, capsys):
    out = tmp_path / "js"
    assert J.main(["--states", "1500", "--out", str(out)]) == 0
    result = json.loads((out / "junction_structure.json").read_text())
    assert result["crossings"] > 0 and 0.0 <= result["hankel_share"] <= 1.0
    assert result["hankel_crossings"] <= result["crossings"] and result["states"] > 500
    assert "Hankel blocks" in capsys.readouterr().out and (out / "junction_structure.md").exists()


def test_junction_structure_refuses_bad_input(tmp_path, capsys):
    out = tmp_path / "out"
    assert J.main(["--states", "10", "--out", str(out)]) == 2
    assert "--states" in capsys.readouterr().err and not out.exists()
    assert J.main(["--osm", str(tmp_path / "missing.pbf"), "--out", str(out)]) == 2
    assert "--osm" in capsys.readouterr().err and not out.exists()
