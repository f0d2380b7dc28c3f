"""Command-line options that define the map: which roads, which nodes are junctions, how the bits are measured.

Shared by ``build-map`` and ``validate-bsd`` (and any command that builds a map):
:func:`add_map_definition_arguments` adds them, :func:`map_definition` checks
them and splits them into the keyword arguments of :func:`maps.osm.read_osm`
and of :func:`maps.build.build_location_graph` / :func:`maps.bsd.compute_bsd`.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from evaluation.arguments import float_in, positive_float
from maps.errors import DataError
from maps.osm import NETWORK_HIGHWAYS
from maps.roads import JUNCTION_DEFINITIONS

# Bounds of --spacing and --radius (issue 19): a typical city road between two junctions is about 100 m long, so a
# spacing above 100 m cannot place a location on it by the spacing (every segment would get one, at its centre,
# whatever the number), and a BSD radius above 100 m reaches past the next junction; a junction bit counts
# junctions from 1 m (maps.bsd's min_junction_m) to the radius, so a radius below 1 m can never set one.
MAX_SPACING_M = 100.0
RADIUS_RANGE_M = (1.0, 100.0)
spacing_m = float_in(0.0, MAX_SPACING_M, lo_open=True,
                     what=f"a positive number of metres up to {MAX_SPACING_M:g} (a typical road between two junctions "
                          f"is about {MAX_SPACING_M:g} m long; a wider spacing places no location on it)")
radius_m = float_in(*RADIUS_RANGE_M,
                    what=f"metres in [{RADIUS_RANGE_M[0]:g}, {RADIUS_RANGE_M[1]:g}] (junctions count from 1 m; beyond "
                         f"{RADIUS_RANGE_M[1]:g} m the radius reaches past the next junction of a typical road)")


def add_map_definition_arguments(p: argparse.ArgumentParser, network: bool = True) -> None:
    """Add ``--network``, ``--extra-highways``, ``--no-sidewalks``, ``--junctions``, ``--junction-turn``,
    ``--junction-radius``, ``--junction-search``, ``--ray-length`` and ``--depth-jump`` to ``p``."""
    if network:
        p.add_argument("--network", default="drive", choices=sorted(NETWORK_HIGHWAYS),
                       help="which roads (default drive)")
    p.add_argument("--extra-highways", default="",
                   help="further OSM highway classes read as roads, comma-separated (e.g. pedestrian)")
    p.add_argument("--no-sidewalks", action="store_true",
                   help="leave out footways tagged sidewalk/crossing/traffic_island (walk network)")
    p.add_argument("--junctions", default="degree", choices=JUNCTION_DEFINITIONS,
                   help="which road nodes are junctions: degree >= 3 (default), a change of street name, "
                        "either, or degree >= 3 plus ways meeting at a turn (the published StreetLearn code)")
    p.add_argument("--junction-turn", type=float_in(0.0, 180.0, hi_open=True, what="an angle in [0, 180) degrees"),
                   default=10.0,
                   help="smallest turn (degrees) at which two ways meeting end to end make a junction "
                        "(--junctions degree+turn; default 10)")
    p.add_argument("--junction-radius", type=positive_float, default=None,
                   help="a junction bit is 1 for a junction within this many metres (default: the radius)")
    p.add_argument("--junction-search", type=positive_float, default=None,
                   help="how far the raw junction distances are searched, metres (default 100)")
    p.add_argument("--ray-length", type=positive_float, default=None,
                   help="length of the gap rays in metres (default: the radius; the published code used 35)")
    p.add_argument("--depth-jump", type=positive_float, default=None,
                   help="also count a depth jump of this many metres between two non-touching buildings as a gap")


def map_definition(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, Any]]:
    """Check the map-definition options; return (``read_osm`` keyword arguments, build keyword arguments).

    The build keyword arguments hold ``junctions`` / ``junction_turn_deg`` and
    the :func:`maps.bsd.compute_bsd` options that differ from their defaults.

    Raises
    ------
    DataError
        On a non-positive or non-finite distance or angle.
    """
    for flag, value in (("--junction-radius", args.junction_radius), ("--junction-search", args.junction_search),
                        ("--ray-length", args.ray_length), ("--depth-jump", args.depth_jump)):
        if value is not None and (not np.isfinite(value) or value <= 0):
            raise DataError(f"{flag} {value}: expected a positive distance in metres")
    if not np.isfinite(args.junction_turn) or not 0 <= args.junction_turn < 180:
        raise DataError(f"--junction-turn {args.junction_turn}: expected an angle in [0, 180) degrees")
    extra = tuple(h.strip() for h in args.extra_highways.split(",") if h.strip())
    osm_kwargs: dict[str, Any] = {"network": getattr(args, "network", "drive"), "extra_highways": extra,
                                  "sidewalks": not args.no_sidewalks}
    build: dict[str, Any] = {"junctions": args.junctions}
    if args.junctions == "degree+turn":
        build["junction_turn_deg"] = float(args.junction_turn)
    for key, value in (("junction_radius_m", args.junction_radius), ("junction_search_m", args.junction_search),
                       ("ray_length_m", args.ray_length), ("depth_jump_m", args.depth_jump)):
        if value is not None:
            build[key] = float(value)
    return osm_kwargs, build
