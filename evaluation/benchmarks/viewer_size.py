"""Size and write time of a trial-viewer page and of the GeoJSON outputs on real data.

A StreetLearn test route (converted to a sequence file) over the OSM map of
its extract, with a posterior of ``--points`` scattered points per step (the
page keeps the heaviest 300): the page size, how much of the base map it
kept, and the sizes of the route's and the 10 m map's GeoJSON files.

Usage::

    python -m evaluation.benchmarks.viewer_size [--dataset DIR] [--osm FILE] [--route 5]
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from evaluation.arguments import CommandParser, existing_dir, existing_file, non_negative_int, positive_int
from evaluation.exits import script

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"


@script("python -m evaluation.benchmarks.viewer_size")
def main(argv: list[str] | None = None) -> int:
    """Write the page and the GeoJSON files into a temporary folder and print their sizes."""
    from evaluation.dense.sequence_files import read_sequence, streetlearn_to_sequences
    from evaluation.dense.viewer import TrialView, write_trial_html
    from maps.basemap import Basemap
    from maps.build import build_location_graph
    from maps.geojson import map_collection, track_collection, write_geojson
    from maps.osm import read_osm
    from maps.streetlearn import StreetLearnArea

    p = CommandParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=existing_dir, default=SHARED / "streetlearn" / "wallstreet5k")
    p.add_argument("--osm", type=existing_file, default=SHARED / "osm" / "manhattan_lower_financial_district.osm.pbf")
    p.add_argument("--route", type=non_negative_int, default=5)
    p.add_argument("--points", type=positive_int, default=1000, help="posterior points per step before the cap")
    args = p.parse_args(argv)
    osm = read_osm(args.osm)
    area = StreetLearnArea(args.dataset)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        seq = read_sequence(streetlearn_to_sequences(area, "bsd:resnet18", tmp, routes=[args.route])[0])
        n = seq.n_steps
        post = [seq.truth_latlon[i] + rng.normal(0.0, 2e-4, (args.points, 2)) for i in range(n)]
        weights = [rng.dirichlet(np.full(args.points, 0.3)) for _ in range(n)]
        view = TrialView(estimate_latlon=seq.truth_latlon, truth_latlon=seq.truth_latlon, posterior_latlon=post,
                         posterior_weight=weights, observed_bits=seq.bits, map_bits=seq.bits, error_m=np.zeros(n),
                         time_s=seq.time_s, title=seq.name)
        base = Basemap.from_osm(osm)
        t0 = time.perf_counter()
        page = Path(tmp) / "route.html"
        write_trial_html(page, view, base)
        t_page = time.perf_counter() - t0
        track = Path(tmp) / "route.geojson"
        write_geojson(track, track_collection(seq.truth_latlon, seq.truth_latlon, error_m=np.zeros(n),
                                              posterior={n - 1: (post[-1][:300], weights[-1][:300])}))
        t0 = time.perf_counter()
        graph = build_location_graph(osm.roads, osm.buildings, spacing=10.0)
        mapfile = Path(tmp) / "map.geojson"
        write_geojson(mapfile, map_collection(graph, base))
        t_map = time.perf_counter() - t0
        print(json.dumps({
            "route": seq.name, "steps": n, "posterior_points_given": args.points,
            "page_bytes": page.stat().st_size, "page_write_s": round(t_page, 3),
            "osm_buildings": len(base.buildings), "osm_roads": len(base.roads),
            "route_geojson_bytes": track.stat().st_size,
            "map_states_10m": graph.n_states, "map_geojson_bytes": mapfile.stat().st_size,
            "map_build_and_write_s": round(t_map, 2)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
