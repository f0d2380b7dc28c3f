"""Diagnostic: how many of a dense map's crossings a junction kernel could carry exactly.

The along-road step (:mod:`mapfilter.along_road`) moves the mass within a run
as a convolution with the run's kernel, but every *crossing* (a move through a
junction) is read from its row, two bytes per crossing, with its own lookup of
the conditional table: at 10⁶ states the crossings are most of the step's
work. A crossing from run ``r`` (its source ``m`` states before the run's end)
into run ``q`` (``j`` states after its start) could instead be one more
convolution, with a *junction kernel* shared by the pair of runs, if its codes
depended on ``m + j`` alone (a Hankel block, one evidence code). This command
builds a map and the bench's exact odometry filter
(:func:`evaluation.benchmarks.bench_scale.make_filter`), lists every crossing
from the along-road tables, groups them by ``(r, q)`` and counts the blocks
(and their crossings) for which that holds, and how far the codes at equal
``m + j`` differ where it does not (pieces of different spacing put the
crossings at different distances). Run from the repository root::

    python -m evaluation.benchmarks.junction_structure --states 1e5 --out /tmp/js
    python -m evaluation.benchmarks.junction_structure --osm ../shared/data/osm/manhattan_lower_financial_district.osm.pbf

Writes ``junction_structure.json`` and ``.md`` under ``--out``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from itertools import pairwise
from typing import Any

import numpy as np
from numba import njit

from evaluation.exits import script
from mapfilter._road_kernel import _cond, _ev, _far

#: the code differences tabulated (in the conditional model's code units), the last bin open
DIFF_BINS = (1, 2, 4, 8, 16, 64)


@njit(cache=True)
def _listed_crossings(run_start, tier_lo, tree_ptr, other, ev, own_lo, own_hi, row_base, row_ptr, codes, exc_owner,
                  exc_ptr, exc):
    """Every crossing of the exits' view: (source run, far state, the source's states to its run's end, evidence
    code, conditional code), rows and exceptions alike."""
    n = codes.shape[0] + exc.shape[0]
    run = np.empty(n, dtype=np.int64)
    far = np.empty(n, dtype=np.int64)
    m = np.empty(n, dtype=np.int64)
    e = np.empty(n, dtype=np.int64)
    c = np.empty(n, dtype=np.int64)
    k = 0
    n_runs = run_start.shape[0] - 1
    r = 0
    for x in range(exc_owner.shape[0]):  # exceptions: owner s, packed crossings
        s = exc_owner[x]
        while run_start[r + 1] <= s:
            r += 1
        for y in range(exc_ptr[x], exc_ptr[x + 1]):
            v = exc[y]
            run[k], far[k], m[k] = r, _far(v), run_start[r + 1] - 1 - s
            e[k], c[k] = _ev(v), _cond(v)
            k += 1
    for r in range(n_runs):
        tb = tree_ptr[r]
        for s in range(own_lo[r], own_hi[r]):
            i = row_base[r] + s - own_lo[r]
            pos = 0
            for t in range(tier_lo.shape[0]):
                a, b = row_ptr[t, i], row_ptr[t, i + 1]
                for y in range(a, b):
                    run[k], far[k], m[k] = r, other[tb + pos + y - a], run_start[r + 1] - 1 - s
                    e[k], c[k] = ev[tb + pos + y - a], codes[y]
                    k += 1
                pos += b - a
    return run[:k], far[:k], m[:k], e[:k], c[:k]


def crossings(tables: Any) -> dict[str, np.ndarray]:
    """Every crossing of ``tables`` (:class:`~mapfilter._road_kernel.RoadTables`) as arrays: ``run`` (source
    run), ``far`` (target state), ``target_run``, ``m`` (the source's states to its run's end), ``j`` (the
    target's states from its run's start), ``ev``, ``cond``."""
    from mapfilter import _road_kernel as RK

    x = RK.exits(tables)
    run, far, m, ev, cond = _listed_crossings(tables.run_start, tables.tier_lo, x.tree_ptr, x.other, x.ev, x.own_lo,
                                          x.own_hi, x.row_base, x.row_ptr, x.codes, x.exc_owner, x.exc_ptr, x.exc)
    q = np.searchsorted(tables.run_start, far, side="right") - 1
    return {"run": run, "far": far, "target_run": q, "m": m, "j": far - tables.run_start[q], "ev": ev, "cond": cond}


def structure(cx: dict[str, np.ndarray]) -> dict[str, Any]:
    """The blocks of crossings by (source run, target run): how many, how many have one evidence code, how many
    are Hankel (one evidence code, and one conditional code at each ``m + j``) and the share of the crossings in
    those; and, over the offsets ``m + j`` of the other blocks where codes differ, how far apart they lie
    (the largest minus the smallest code), binned by :data:`DIFF_BINS`."""
    n = cx["run"].shape[0]
    if n == 0:
        return {"crossings": 0, "blocks": 0, "blocks_one_evidence": 0, "hankel_blocks": 0, "hankel_crossings": 0,
                "hankel_share": 1.0, "offsets_differing": 0, "code_spread": {}}
    n_runs = int(max(cx["run"].max(), cx["target_run"].max())) + 1
    block = cx["run"] * n_runs + cx["target_run"]
    offset = cx["m"] + cx["j"]
    blocks, b_of = np.unique(block, return_inverse=True)
    # one evidence code per block
    ev_lo = np.full(blocks.size, np.iinfo(np.int64).max)
    ev_hi = np.full(blocks.size, np.iinfo(np.int64).min)
    np.minimum.at(ev_lo, b_of, cx["ev"])
    np.maximum.at(ev_hi, b_of, cx["ev"])
    one_ev = ev_lo == ev_hi
    # one conditional code per (block, offset)
    groups, g_of = np.unique(np.stack([b_of, offset]), axis=1, return_inverse=True)
    g_of = g_of.reshape(-1)
    c_lo = np.full(groups.shape[1], np.iinfo(np.int64).max)
    c_hi = np.full(groups.shape[1], np.iinfo(np.int64).min)
    np.minimum.at(c_lo, g_of, cx["cond"])
    np.maximum.at(c_hi, g_of, cx["cond"])
    spread = c_hi - c_lo
    bad_block = np.zeros(blocks.size, dtype=bool)
    bad_block[groups[0][spread > 0]] = True
    hankel = one_ev & ~bad_block
    in_hankel = hankel[b_of]
    differing = spread[spread > 0]
    edges = [*DIFF_BINS, np.inf]
    bins = {}
    for lo, hi in pairwise(edges):
        label = f"{lo}" if hi == lo + 1 else (f"{lo}-{int(hi) - 1}" if np.isfinite(hi) else f"{lo}+")
        bins[label] = int(((differing >= lo) & (differing < hi)).sum())
    return {"crossings": int(n), "blocks": int(blocks.size), "blocks_one_evidence": int(one_ev.sum()),
            "hankel_blocks": int(hankel.sum()), "hankel_crossings": int(in_hankel.sum()),
            "hankel_share": float(in_hankel.mean()), "offsets_differing": int(differing.size), "code_spread": bins}


def table(label: str, n_states: int, s: dict[str, Any]) -> str:
    """The result as a markdown table."""
    spread = ", ".join(f"{k}: {v:,}" for k, v in s["code_spread"].items())
    caption = (f"Crossings of the exact odometry filter along the roads on {label} ({n_states:,} states), by (source"
               " run, target run):")
    header = ("| crossings | blocks | one evidence code | Hankel blocks | crossings in them | offsets whose codes"
              " differ | their spread (code units: offsets) |")
    row = (f"| {s['crossings']:,} | {s['blocks']:,} | {s['blocks_one_evidence']:,} | {s['hankel_blocks']:,} |"
           f" {s['hankel_crossings']:,} ({100 * s['hankel_share']:.1f} %) | {s['offsets_differing']:,} | {spread} |")
    return f"{caption}\n\n{header}\n|---|---|---|---|---|---|---|\n{row}"


@script("python -m evaluation.benchmarks.junction_structure")
def main(argv: Sequence[str] | None = None) -> int:
    from evaluation.arguments import CommandParser, existing_file, float_in, integer, output_dir
    from evaluation.benchmarks import bench_scale as B
    from evaluation.benchmarks import planned_results, write_results
    from evaluation.outputs import OutputPlan
    from maps.errors import DataError

    p = CommandParser(prog="python -m evaluation.benchmarks.junction_structure", description=__doc__.splitlines()[0])
    p.add_argument("--states", type=float_in(100.0, None, what="at least 100 states"), default=1e5,
                   help="states of the 2 m synthetic city (default 10⁵; ignored with --osm)")
    p.add_argument("--osm", type=existing_file, default=None, help="an OSM extract instead of the synthetic city")
    p.add_argument("--spacing", type=float_in(0.5, 20.0, what="metres between locations"), default=B.DENSE_SPACING_M,
                   help="metres between locations (default %(default)s)")
    p.add_argument("--seed", type=integer, default=0, help="the synthetic city's seed")
    p.add_argument("--out", type=output_dir, default=None, help="folder for junction_structure.json and .md")
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        out = planned_results(plan, args.out, "junction_structure")
        spec = ({"kind": "osm", "path": str(args.osm), "spacing": args.spacing} if args.osm is not None else
                {"kind": "synthetic", "states": args.states, "spacing": args.spacing, "seed": args.seed})
        graph = B.build_map(spec)
        tables = B.make_filter(graph, "odometry", B.ACCURACY, exact=True).setup.road_tables
        if tables is None:
            raise DataError("the map's odometry motion is not stepped along the roads (no runs): nothing to count")
        result = structure(crossings(tables))
        text = table(B.spec_label(spec), graph.n_states, result)
        print(text)
        write_results(out, "junction_structure", {"map": spec, "states": graph.n_states, **result}, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
