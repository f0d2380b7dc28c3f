"""Benchmark: the dense trial's filter step along the roads against the pairwise chain, in turn, in one process.

The trial's own filter (:func:`evaluation.dense.filters.make_filter`, the
chosen design: junction areas, jump, the reach of the longest measured step)
is built twice on the same inputs — ``OdometryMotion`` stepped along the roads
(the default) and on its pairwise chain (``along_road=False``) — and the two
step through the first ``--step-routes`` routes observation by observation,
in turn, so both see the same machine state. Printed: the median time of a
step of each, their ratio, and the largest L1 distance between their
posteriors.

Run::

    python -m evaluation.benchmarks.bench_dense_trial --dataset ../shared/data/streetlearn/wallstreet5k \\
        --osm ../shared/data/osm/manhattan_lower_financial_district.osm.pbf \\
        --calibrate-on ../shared/data/streetlearn/unionsquare5k ../shared/data/osm/manhattan_midtown_chelsea.osm.pbf
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from evaluation.arguments import CommandParser, existing_dir, existing_file, existing_path, output_file, positive_int
from evaluation.exits import script
from evaluation.outputs import OutputPlan


@script("python -m evaluation.benchmarks.bench_dense_trial")
def main(argv: Sequence[str] | None = None) -> int:
    from evaluation.dense.design import CHOSEN, TrialSetup
    from evaluation.dense.filters import build_filter
    from evaluation.dense.inputs import default_cache_dir, prepare
    from mapfilter import HistogramFilter
    from maps.atomic import write_json

    p = CommandParser(prog="python -m evaluation.benchmarks.bench_dense_trial",
                                description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=existing_dir, required=True)
    p.add_argument("--osm", type=existing_file, required=True)
    p.add_argument("--calibrate-on", nargs=2, type=existing_path, required=True, metavar=("DATASET", "OSM"))
    p.add_argument("--routes", type=positive_int, default=200,
                   help="routes prepared (their longest step sets the reach)")
    p.add_argument("--step-routes", type=positive_int, default=5, help="routes stepped by both filters")
    p.add_argument("--json", type=output_file, default=None)
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        cache = plan.cache(default_cache_dir(), "the dense-map cache")
        inputs = prepare(TrialSetup(n_routes=args.routes), args.dataset, args.osm, tuple(args.calibrate_on),
                         cache, progress=False)
        seqs = inputs.routes.sequences
        filt, models = build_filter(inputs.dense.graph, seqs, inputs.setup, CHOSEN, inputs.calibration,
                                    inputs.simulated_observations)
        s = filt.setup
        pairs_motion = type(s.motion)(max_distance_m=s.motion.max_distance_m,
                                      jump_probability=s.motion.jump_probability,
                                      junction_area_m=s.motion.junction_area_m, along_road=False)
        pairs = HistogramFilter(inputs.dense.graph, s.obs.models, s.trans.models, pairs_motion)
        times = {"along": [], "pairs": []}
        worst = 0.0
        for seq in seqs[:args.step_routes]:
            filt.reset(), pairs.reset()
            for m in range(seq.length):
                obs = [o[m] for o in seq.observations]
                between = None if m == 0 else [b[m - 1] for b in seq.between]
                o = obs[0] if len(obs) == 1 else obs
                t = time.perf_counter()
                a = filt.step(o, between)
                times["along"].append(time.perf_counter() - t)
                t = time.perf_counter()
                b = pairs.step(o, between)
                times["pairs"].append(time.perf_counter() - t)
                worst = max(worst, float(np.abs(a.probabilities - b.probabilities).sum()))
        med = {k: float(np.median(v[2:])) for k, v in times.items()}
        result = {"map_states": inputs.dense.graph.n_states, "motion": models["motion"], "steps": len(times["along"]),
                  "along_roads_ms": round(1e3 * med["along"], 3), "pairs_ms": round(1e3 * med["pairs"], 3),
                  "speedup": round(med["pairs"] / med["along"], 2), "l1_max": worst,
                  "crossing_share": round(s.road.n_crossing / s.road.n_moves, 3) if s.road is not None else None}
        print(f"{inputs.area.name} ({result['map_states']:,} states, {result['motion']}): step along the roads "
              f"{result['along_roads_ms']} ms, pairs {result['pairs_ms']} ms (median of {result['steps']} steps in "
              f"turn): {result['speedup']}x; L1 max {worst:.1e}")
        if args.json:
            write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
