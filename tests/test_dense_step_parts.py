"""The dense step's parts: the terms it counts are the pairwise chain's, its traffic kernel is checked, it runs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evaluation.benchmarks import bench_scale as B
from evaluation.benchmarks import dense_step_parts as P
from mapfilter import _histogram_kernel as HK
from mapfilter import _road_kernel as RK


@pytest.fixture(scope="module")
def dense_pair():
    """A 2 m synthetic city's exact odometry filter along the roads, and the same on its pairwise chain."""
    graph = B.build_map({"kind": "synthetic", "states": 2000, "spacing": B.DENSE_SPACING_M, "seed": 0})
    return (B.make_filter(graph, "odometry", B.ACCURACY, exact=True),
            B.make_filter(graph, "odometry", B.ACCURACY, exact=True, pairs=True))


def _exception_terms(owner, ptr, exc, keep, cond_limit):
    """Crossings listed as exceptions (not in rows) of the owners ``keep`` holds, within the cut-off."""
    n = 0
    for k, s in enumerate(owner):
        if keep[s]:
            n += int(np.sum((exc[ptr[k]:ptr[k + 1]] & 0xFFFF) <= cond_limit))
    return n


def test_the_terms_counted_are_the_pairwise_chains_moves_within_the_cut_off(dense_pair):
    """Kernel terms: the moves within a moving run; exit-row terms: the moves off the runs of moving sources;
    entry-row terms: those into runs whose entry tree holds a moving source — all within the odometry's
    cut-off, and not listed as exceptions."""
    along, pairs = dense_pair
    t = along.setup.road_tables
    rng = np.random.default_rng(3)
    b = rng.random(len(t.inv_count)) * (rng.random(len(t.inv_count)) < 0.3)  # most sources do not move
    ev, cond, _ = along._step_tables([12.0, 0])  # 12 m of odometry, no turn
    cond_limit = HK._last_nonzero(cond)
    kc_u, _, zp = RK._kernel_tables(t, ev, cond, cond_limit)
    g, live = np.zeros(len(b)), np.zeros(len(t.run_start) - 1, dtype=np.bool_)
    RK._weights(t.run_start, t.run_kernel, t.kern_ptr, t.inv_count, t.tier_lo, t.x_own_lo, t.x_own_hi, t.x_row_base,
                t.x_row_ptr, t.x_codes, t.x_exc_owner, t.x_exc_ptr, t.x_exc, kc_u, zp, b, 1.0, 0.0, True, cond,
                cond_limit, g, live, 0, len(live))
    got = P.term_counts(t, g, live, kc_u, cond_limit)

    c = pairs.setup.chain
    src = np.repeat(np.arange(c.n_states), np.diff(c.indptr))
    dst, code = c.indices, pairs.setup.trans.fwd["conditional"]
    run_of = np.searchsorted(t.run_start, np.arange(c.n_states), side="right") - 1
    reach = (t.kern_ptr[t.run_kernel + 1] - t.kern_ptr[t.run_kernel])[run_of[src]]
    in_run = (run_of[src] == run_of[dst]) & (dst >= src) & (dst - src < reach)
    within = code <= cond_limit
    moving = g != 0.0
    assert moving.sum() > 100 and (~moving).sum() > 100
    assert got["kernel"] == int(np.sum(in_run & within & live[run_of[src]]))
    exc_x = _exception_terms(t.x_exc_owner, t.x_exc_ptr, t.x_exc, moving, cond_limit)
    assert got["exits"] == int(np.sum(~in_run & within & moving[src])) - exc_x > 0
    fed = np.zeros(len(live), dtype=bool)
    for r in range(len(live)):
        fed[r] = moving[t.e_other[t.e_tree_ptr[r]:t.e_tree_ptr[r + 1]]].any()
    exc_e = _exception_terms(t.e_exc_owner, t.e_exc_ptr, t.e_exc, fed[run_of], cond_limit)
    assert got["entries"] == int(np.sum(~in_run & within & fed[run_of[dst]])) - exc_e > 0


def test_the_traffic_kernel_moves_the_belief_by_the_likelihood(dense_pair):
    """The serial and threaded builds write ``b · scale · lik[at]`` and return its sum, chunk by chunk alike."""
    t = dense_pair[0].setup.road_tables
    n = len(t.inv_count)
    rng = np.random.default_rng(0)
    b, lik, at = rng.random(n), rng.random(16), rng.integers(0, 16, n).astype(np.uint8)
    outs = []
    for fn in (P._traffic_serial, P._traffic_threaded):
        g, nb = np.zeros(n), np.zeros(n)
        total = fn(t.run_start, b, 0.5, lik, at, g, nb, 7)
        np.testing.assert_array_equal(nb, 0.5 * b * lik[at])
        assert total == pytest.approx(nb.sum(), rel=1e-12)
        outs.append(total)
    assert outs[0] == outs[1]


def test_dense_step_parts_end_to_end(tmp_path, capsys):
    out = tmp_path / "dsp"
    assert P.main(["--states", "3000", "--routes", "1", "--steps", "5", "--reps", "1", "--quiet",
                   "--out", str(out)]) == 0
    result = json.loads((out / "dense_step_parts.json").read_text())
    assert result["states"] > 1000 and len(result["steps"]) == 3
    assert all(r["serial_equals_threaded"] for r in result["steps"])
    for rec in result["steps"]:
        assert set(rec["ms"]) == set(P.PARTS) and all(v > 0 for v in rec["ms"].values())
        assert rec["terms"]["kernel"] > 0 and 0.0 < rec["live"] <= 1.0
    assert result["summary"][-1]["live"] == "all steps" and result["summary"][-1]["steps"] == 3
    printed = capsys.readouterr().out
    assert "part by part" in printed and "ns per term" in printed and (out / "dense_step_parts.md").exists()


def test_dense_step_parts_refuses_bad_input(tmp_path, capsys):
    out = tmp_path / "out"
    assert P.main(["--states", "10", "--out", str(out)]) == 2
    assert "--states" in capsys.readouterr().err and not out.exists()
    assert P.main(["--steps", "2", "--out", str(out)]) == 2
    assert "--steps" in capsys.readouterr().err and not out.exists()
    assert P.main(["--routes", "5", "--out", str(out)]) == 2  # bench_scale simulates 4
    assert "--routes" in capsys.readouterr().err and not out.exists()
