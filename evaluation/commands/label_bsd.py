"""``mapfilter label-bsd``: training labels for ``train-bsd`` from the map, at each GPS fix of recorded routes.

The labelling is :mod:`evaluation.robots.labels`'s; the map is the trial's
dense map of the same definition (the same defaults), so a model trained on
these labels learns the bits ``trial`` compares against.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from evaluation.arguments import (
    add_setting_arguments,
    cache_dir,
    existing_file,
    output_dir,
    positive_float,
    settings_from_args,
    text,
)
from evaluation.dense.design import CHOSEN
from evaluation.dense.inputs import default_cache_dir
from evaluation.robots.labels import LAYOUTS, MAX_ROAD_DISTANCE_M, label_fixes, summary, write_labels
from maps.atomic import write_json
from maps.definition import MapDefinition
from maps.errors import DataError
from maps.osm import parse_bbox

NAME = "label-bsd"
HELP = ("Label the views of recorded routes (images + GPS) with our map's BSD at each fix: the layout train-bsd "
        "reads, a table of every fix's distance to the road, the fixes too far from a road dropped.")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter label-bsd``."""
    p.add_argument("--sequence", type=existing_file, nargs="+", action="extend", required=True, metavar="FILE",
                   help="recorded routes with image columns and lat/lon (docs/sequences.md); several files after "
                        "one flag, or the flag repeated")
    p.add_argument("--osm", type=existing_file, required=True, help="OpenStreetMap extract covering the routes")
    p.add_argument("--out", type=output_dir, required=True, metavar="DIR",
                   help="the training folder to write (labels.csv + images/, or the four class folders)")
    p.add_argument("--layout", default="csv", choices=LAYOUTS,
                   help="csv: labels.csv and images/ (default); folders: junctions/ non_junctions/ gaps/ non_gaps/")
    p.add_argument("--max-road-distance", type=positive_float, default=MAX_ROAD_DISTANCE_M, metavar="M",
                   help=f"drop fixes with no map state heading their way within M metres (default "
                        f"{MAX_ROAD_DISTANCE_M:g})")
    # the trial's map definition (the chosen design's map): labels of the map the trial compares against
    add_setting_arguments(p.add_argument_group("map definition (default: the trial's)"), MapDefinition, CHOSEN.map)
    p.add_argument("--bbox", type=text, default=None, metavar="W,S,E,N",
                   help="the map's extent (default: the fixes, 150 m around)")
    p.add_argument("--cache-dir", type=cache_dir, default=str(default_cache_dir()),
                   help=f"dense-map cache (default {default_cache_dir()})")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    """Read the routes, build (or load) the map, label, write the layout, the table and the summary."""
    import numpy as np

    from evaluation.dense.inputs import dense_map
    from evaluation.dense.sequence_files import read_sequences
    from evaluation.robots.labels import check_labelled_routes

    t0 = time.perf_counter()
    definition, _ = settings_from_args(args, CHOSEN.map)
    bbox = parse_bbox(args.bbox) if args.bbox else None
    seqs = read_sequences(args.sequence)
    check_labelled_routes(seqs)
    fixes = np.concatenate([s.truth_latlon for s in seqs])
    margin = 150.0
    if bbox is not None:
        w, s_, e, n = bbox
        fixes, margin = np.array([[s_, w], [n, e]]), 0.0
    dense = dense_map(fixes, args.osm, definition, args.cache_dir, margin_m=margin, progress=not args.quiet)
    labels = label_fixes(seqs, dense.graph, args.max_road_distance)
    record = summary(labels, args.max_road_distance)
    if not record["labelled"]:
        raise DataError(f"--sequence: none of the {record['fixes']} fixes lies within --max-road-distance "
                        f"{args.max_road_distance:g} m of a road heading its way on {Path(args.osm).name}")
    out = Path(args.out)
    n_views = write_labels(labels, out, args.layout)
    record.update({"sequence_files": [str(p) for p in args.sequence], "osm": str(args.osm), "layout": args.layout,
                   "map": {"n_states": dense.graph.n_states, "definition": definition.as_dict(),
                           "source": dense.graph.source},
                   "views": n_views, "seconds": round(time.perf_counter() - t0, 2)})
    write_json(out / "labels.json", record)
    _print(record, args, n_views)
    return 0


def _print(record: dict, args: argparse.Namespace, n_views: int) -> None:
    for name, source in record["heading"].items():
        if source != "heading_deg column":
            print(f"{name}: no heading_deg column: headings from the GPS track (the direction between fixes)")
    drop = record["dropped"]
    print(f"labelled {record['labelled']} of {record['fixes']} fixes ({n_views} views) -> {args.out} "
          f"({args.layout} layout)")
    if drop["count"]:
        print(f"dropped {drop['count']} fixes: {drop['why']} (farthest {drop['max_road_distance_m']} m from a road)")
    print("| distance to road | fixes | labelled | front = 1 | right = 1 | back = 1 | left = 1 |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for b in record["distance_bands"]:
        band = f"{b['from_m']:g}–{b['to_m']:g} m" if b["to_m"] is not None else f">= {b['from_m']:g} m"
        print(f"| {band} | {b['fixes']} | {b['labelled']} | {b['front_ones']} | {b['right_ones']} | "
              f"{b['back_ones']} | {b['left_ones']} |")
    c = record["views_per_class"]
    print(f"views: {c['junctions']} junctions, {c['non_junctions']} non-junctions, {c['gaps']} gaps, "
          f"{c['non_gaps']} non-gaps; table: {Path(args.out) / 'fixes.csv'}")
