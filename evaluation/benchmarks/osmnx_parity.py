"""Parity check: a map built through ``maps.from_osmnx`` against one built by our own OSM reader.

For bbox cuts of the shared extracts (written as OSM XML by
``maps.networkx_io.osm_to_xml``), builds the 10 m map three ways: our reader
(``read_osm`` + ``build_location_graph``), osmnx's unsimplified graph and its
default simplified graph (``ox.graph_from_xml`` + ``from_osmnx``), and prints
state counts, the total-variation distance between the 16-pattern BSD
histograms, the largest per-bit rate difference and the times.

Usage::

    python -m evaluation.benchmarks.osmnx_parity [--osm-dir ../shared/data/osm] [--json OUT]
"""

from __future__ import annotations

import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from evaluation.arguments import CommandParser, existing_dir, output_file, positive_float
from evaluation.exits import script
from evaluation.outputs import OutputPlan

CUTS = {
    "manhattan_lower_financial_district.osm.pbf": (-74.0120, 40.7040, -74.0040, 40.7100),
    "london_fitzrovia_marylebone.osm.pbf": (-0.1420, 51.5195, -0.1330, 51.5250),
    "leeds_university_its.osm.pbf": (-1.5612, 53.8063, -1.5498, 53.8093),
}
DEFAULT_DIR = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "osm"


def _compare(pbf: Path, bbox: tuple[float, float, float, float], spacing: float, work: Path) -> dict:
    import osmnx as ox

    from maps import from_osmnx
    from maps.build import build_location_graph
    from maps.networkx_io import osm_to_xml
    from maps.osm import read_osm
    from maps.plot import pattern_histogram

    xml = osm_to_xml(pbf, work / f"{pbf.stem}.osm", bbox)
    t0 = time.perf_counter()
    ours = read_osm(xml)
    ref = build_location_graph(ours.roads, ours.buildings, spacing=spacing)
    out: dict = {"extract": pbf.name, "bbox": list(bbox), "spacing_m": spacing, "ours_states": ref.n_states,
                 "ours_s": round(time.perf_counter() - t0, 2)}
    h_ref = pattern_histogram(ref.bsd) / ref.n_states
    for simplify in (False, True):
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            G = ox.graph_from_xml(xml, retain_all=True, simplify=simplify)
            B = ox.features_from_xml(xml, tags={"building": True})
        g = from_osmnx(G, B, spacing=spacing)
        tag = "simplified" if simplify else "unsimplified"
        h = pattern_histogram(g.bsd) / g.n_states
        out[tag] = {"states": g.n_states, "state_diff_pct": round(100 * (g.n_states - ref.n_states) / ref.n_states, 2),
                    "histogram_tv": round(float(0.5 * np.abs(h - h_ref).sum()), 4),
                    "max_bit_rate_diff": round(float(np.abs(g.bsd.mean(0) - ref.bsd.mean(0)).max()), 4),
                    "seconds": round(time.perf_counter() - t0, 2)}
    return out


@script("python -m evaluation.benchmarks.osmnx_parity")
def main(argv: list[str] | None = None) -> int:
    """Run the comparison and print/write the results."""
    p = CommandParser(description=__doc__.splitlines()[0])
    p.add_argument("--osm-dir", type=existing_dir, default=DEFAULT_DIR, help="folder of the shared .osm.pbf extracts")
    p.add_argument("--spacing", type=positive_float, default=10.0)
    p.add_argument("--json", type=output_file, help="write the results here")
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        plan.input(args.osm_dir, "--osm-dir")  # also the default
        rows = []
        with tempfile.TemporaryDirectory() as tmp:
            plan.cache(tmp, "the work folder")  # the cuts, as OSM XML
            for name, bbox in CUTS.items():
                pbf = Path(args.osm_dir) / name
                if not pbf.is_file():
                    print(f"skip {name}: not in {args.osm_dir}")
                    continue
                row = _compare(pbf, bbox, args.spacing, Path(tmp))
                rows.append(row)
                print(json.dumps(row))
        if args.json:
            from maps.atomic import write_json

            write_json(args.json, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
