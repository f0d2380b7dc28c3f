"""Benchmark: per-observation latency of live localisation (``mapfilter localise``) on a dense OSM map.

The stream is a StreetLearn area's test routes as a robot would send them
(the real CNN bits, odometry with 10 % noise, the turn code), one JSON line
per observation through :func:`evaluation.dense.live.run_stream`, on the 2 m map
of the extract around the area (built or loaded from the trial's cache).
Printed: median, 95th percentile and maximum latency per observation, for the
histogram filter, and the time of the JSON decoding and encoding around it.

Run::

    python -m evaluation.benchmarks.bench_localise --dataset ../shared/data/streetlearn/wallstreet5k \\
        --osm ../shared/data/osm/manhattan_lower_financial_district.osm.pbf
"""

from __future__ import annotations

import io
import json
import time

import numpy as np

from evaluation.arguments import CommandParser, existing_dir, existing_file, output_file, positive_int
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from maps.definition import MapDefinition


@script("python -m evaluation.benchmarks.bench_localise")
def main(argv: list[str] | None = None) -> int:
    from evaluation.dense.inputs import default_cache_dir, dense_map, streetlearn_sequences
    from evaluation.dense.live import LiveLocaliser, run_stream
    from mapfilter import HistogramFilter, OdometryMotion
    from maps.streetlearn import StreetLearnArea
    from observation_models import ConfusionBSDModel, TurnModel
    from observation_models.odometry import OdometryModel

    p = CommandParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=existing_dir, required=True)
    p.add_argument("--osm", type=existing_file, required=True)
    p.add_argument("--routes", type=positive_int, default=10)
    p.add_argument("--json", type=output_file, default=None)
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        cache = plan.cache(default_cache_dir(), "the dense-map cache")
        area = StreetLearnArea(args.dataset)
        dense = dense_map(area.latlon, args.osm, MapDefinition(spacing_m=2.0), cache, progress=False)
        rng = np.random.default_rng(0)
        routes = streetlearn_sequences(area, "bsd:resnet18", dense, [],
                                       [OdometryModel(0.1, 0.0), TurnModel("lr", 0, 60)], rng, args.routes)
        lines = []
        for s in routes.sequences:
            for k in range(s.length):
                row = {"time": float(k), "observation": s.observations[0][k].tolist()}
                if k:
                    row["between"] = [float(s.between[0][k - 1]), int(s.between[1][k - 1])]
                lines.append(json.dumps(row))
        filt = HistogramFilter(dense.graph, ConfusionBSDModel(np.full(4, 0.75), np.full(4, 0.75)),
                               [OdometryModel(0.15, 2.0), TurnModel("lr", 0.05, 60.0)],
                               OdometryMotion(max_distance_m=60.0, jump_probability=1e-3))
        live = LiveLocaliser(filt, dense.graph, odometry_index=0)
        run_stream(live, lines[:3], io.StringIO(), io.StringIO())  # compile the kernels
        per_route = routes.sequences[0].length
        out = io.StringIO()
        t0 = time.perf_counter()
        latencies = []
        for r in range(len(routes.sequences)):
            live.reset()
            buf = io.StringIO()
            run_stream(live, lines[r * per_route:(r + 1) * per_route], buf, io.StringIO())
            latencies += [json.loads(x)["latency_ms"] for x in buf.getvalue().splitlines()]
            out.write(buf.getvalue())
        wall = time.perf_counter() - t0
        lat = np.array(latencies)
        result = {"map_states": dense.graph.n_states, "observations": int(lat.size),
                  "latency_ms": {"median": round(float(np.median(lat)), 3),
                                 "p95": round(float(np.percentile(lat, 95)), 3), "max": round(float(lat.max()), 3)},
                  "wall_ms_per_line_including_json": round(1e3 * wall / lat.size, 3)}
        print(f"{area.name} 2 m map ({dense.graph.n_states} states): {lat.size} observations; latency per observation "
              f"median {result['latency_ms']['median']} ms, p95 {result['latency_ms']['p95']} ms, "
              f"max {result['latency_ms']['max']} ms; {result['wall_ms_per_line_including_json']} ms per line with "
              "JSON")
        if args.json:
            from maps.atomic import write_json

            write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
