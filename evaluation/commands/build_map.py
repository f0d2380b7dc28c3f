"""``mapfilter build-map``: an OpenStreetMap extract → a location graph with BSDs (``MAP.npz``)."""

from __future__ import annotations

import argparse
import time

import numpy as np

from evaluation.arguments import (
    add_setting_arguments,
    existing_file,
    not_a_path,
    output_figure,
    output_file,
    settings_from_args,
    text,
)
from maps.build import build_location_graph
from maps.definition import MapDefinition
from maps.descriptors import pattern_labels
from maps.errors import DataError
from maps.location_graph import LocationGraph
from maps.osm import parse_bbox, read_osm, read_place
from maps.plot import pattern_histogram, plot_map

NAME = "build-map"
HELP = "Build a BSD location graph from an OpenStreetMap file (.osm, .osm.bz2, .osm.pbf) or a place name."


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter build-map``."""
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--osm", type=existing_file,
                     help="OpenStreetMap file: .osm.pbf (pyosmium), .osm or .osm.bz2 (osmnx)")
    src.add_argument("--place", type=text,
                     help='place name to download with osmnx, e.g. "Fitzrovia, London" (needs internet)')
    p.add_argument("--bbox", type=_bbox, help="cut to W,S,E,N (degrees)")
    add_setting_arguments(p.add_argument_group("map definition"), MapDefinition, MapDefinition())
    p.add_argument("--allow-uturns", action="store_true", help="allow U-turns at every node (default: dead ends only)")
    p.add_argument("--name", type=text, help="area name stored in the map (default: the file name)")
    p.add_argument("--out", type=output_file, required=True, help="output map .npz")
    p.add_argument("--plot", type=output_figure,
                   help="write the map coloured by BSD pattern and the pattern histogram here (PNG)")
    p.add_argument("--geojson", type=output_file,
                   help="write the map as GeoJSON here: states (heading, BSD pattern), roads, buildings")
    p.add_argument("--geojson-states", action="store_true",
                   help="with --geojson: include every state (large for dense maps; roads and buildings always)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


@not_a_path
def _bbox(text: str) -> str:
    """Argparse type of ``--bbox``: checked here, parsed again by :func:`maps.osm.parse_bbox` in :func:`run`."""
    try:
        parse_bbox(text)
    except DataError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix(f"--bbox {text!r}: ")) from exc
    return text


def run(args: argparse.Namespace) -> int:
    """Read the map, build the graph, save it and print its summary."""
    definition, _ = settings_from_args(args, MapDefinition())
    bbox = parse_bbox(args.bbox) if args.bbox else None
    t0 = time.perf_counter()
    if args.osm:
        osm = read_osm(args.osm, bbox=bbox, name=args.name, **definition.osm_options())
    else:
        osm = read_place(args.place, name=args.name, **definition.osm_options())
    t1 = time.perf_counter()
    graph = build_location_graph(definition.roads(osm.roads), osm.buildings, spacing=definition.spacing_m,
                                 radius=definition.radius_m, allow_uturns=args.allow_uturns,
                                 name=args.name or osm.roads.name, source=f"{osm.source} {osm.selection}",
                                 progress=not args.quiet, **definition.build_options())
    t2 = time.perf_counter()
    graph.save(args.out)
    km = osm.roads.total_length_m() / 1000.0
    n_junctions = len(osm.roads.junction_xy(definition=definition.junctions, turn_deg=definition.junction_turn_deg))
    print(f"{graph.name}: {osm.roads.n_edges} road segments, {km:.2f} km of road, "
          f"{n_junctions} junctions ({definition.junctions}), {len(osm.buildings)} buildings")
    dropped = {k: v for k, v in osm.stats.items() if v and ("dropped" in k or "missing" in k or "clipped" in k)}
    if dropped:
        print("dropped/clipped: " + ", ".join(f"{k}={v}" for k, v in dropped.items()))
    n_loc = _n_locations(graph)
    print(f"{n_loc} locations, {graph.n_states} states (one per direction of travel), {graph.n_edges} transitions; "
          f"spacing {definition.spacing_m:g} m, radius {definition.radius_m:g} m")
    hist = pattern_histogram(graph.bsd)
    print("BSD pattern [F R B L]: " + "  ".join(f"{lab}:{c}" for lab, c in zip(pattern_labels(), hist)))
    print(f"bit rates: front {graph.bsd[:, 0].mean():.3f}  right {graph.bsd[:, 1].mean():.3f}  "
          f"back {graph.bsd[:, 2].mean():.3f}  left {graph.bsd[:, 3].mean():.3f}")
    print(f"read {t1 - t0:.2f} s, build {t2 - t1:.2f} s -> {args.out}")
    if args.plot:
        plot_map(graph, args.plot, roads=osm.roads, buildings=osm.buildings)
        print(f"plot -> {args.plot}")
    if args.geojson:
        from maps.basemap import Basemap
        from maps.geojson import map_collection, write_geojson

        states = args.geojson_states or graph.n_states <= 50_000  # a dense city's every state is a big file
        write_geojson(args.geojson, map_collection(graph, Basemap.from_osm(osm), states=states))
        print(f"geojson -> {args.geojson} ({'with' if states else 'without'} the {graph.n_states} states)")
    return 0


def _n_locations(graph: LocationGraph) -> int:
    """Distinct locations: states of both directions at one place count once."""
    return int(np.unique(np.round(graph.xy, 3), axis=0).shape[0])
