"""``mapfilter validate-bsd``: our BSD from an OSM extract versus the published StreetLearn map BSDs."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from evaluation.arguments import (
    existing_dir,
    existing_file,
    non_negative_float,
    non_negative_int,
    output_figure,
    output_file,
)
from evaluation.commands.map_options import add_map_definition_arguments, map_definition, radius_m
from evaluation.validate_bsd import validate_bsd
from maps.atomic import write_json
from maps.errors import DataError
from maps.location_graph import BSD_BIT_NAMES
from maps.osm import read_osm

NAME = "validate-bsd"
HELP = "Compare BSDs computed from an OSM file with the published BSDs of a StreetLearn area, bit by bit."


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mapfilter validate-bsd``."""
    p.add_argument("--dataset", type=existing_dir, required=True,
                   help="StreetLearn area folder (coords.csv, graph.mat, bsd_<net>.mat)")
    p.add_argument("--osm", type=existing_file, required=True, help="OpenStreetMap file covering the area")
    p.add_argument("--radius", type=radius_m, default=30.0, help="BSD radius in metres (default 30)")
    p.add_argument("--margin", type=non_negative_float, default=None,
                   help="keep locations at least this far inside the extract (metres, default: the radius)")
    add_map_definition_arguments(p)
    p.add_argument("--examples", type=non_negative_int, default=5, help="disagreements listed per bit in the JSON")
    p.add_argument("--json", type=output_file, help="write the report here")
    p.add_argument("--plot", type=output_figure, help="write a map of the disagreements here (PNG)")


def run(args: argparse.Namespace) -> int:
    """Run the comparison and print per-bit agreement."""
    if not np.isfinite(args.radius) or args.radius <= 0:
        raise DataError(f"--radius {args.radius}: expected a positive distance in metres")
    osm_kwargs, opts = map_definition(args)
    osm = read_osm(args.osm, **osm_kwargs)
    report = validate_bsd(args.dataset, osm, radius=args.radius, margin_m=args.margin, n_examples=args.examples,
                          **opts)
    print(f"{Path(args.dataset).name} vs {Path(args.osm).name} ({osm.selection}, junctions {args.junctions}): "
          f"{report['n_locations']} locations inside the extract "
          f"({report['n_outside']} outside or within {report['margin_m']:g} m of its edge)")
    for name, a, c, ro, rp in zip(BSD_BIT_NAMES, report["agreement"], report["confusion"], report["bit_rate_ours"],
                                  report["bit_rate_published"]):
        print(f"  {name:15s} agreement {a * 100:5.1f} %   ours=1: {ro * 100:5.1f} %  published=1: {rp * 100:5.1f} %  "
              f"(tp {c['tp']}, fp {c['fp']}, fn {c['fn']}, tn {c['tn']})")
    jd = report["junction_distance"]
    print(f"  all 4 bits equal {report['all_bits_agreement'] * 100:.1f} %; junction distance MAE "
          f"{jd['mae_m']:.2f} m over {jd['n']} quadrants where both see a junction within {args.radius:g} m")
    if args.json:
        write_json(args.json, report)
    if args.plot:
        _plot(report, args.plot)
    return 0


def _plot(report: dict, target: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from maps.atomic import save_figure

    fig, ax = plt.subplots(figsize=(7, 4))
    x = np.arange(4)
    ax.bar(x - 0.2, np.array(report["bit_rate_published"]) * 100, 0.4, label="published = 1")
    ax.bar(x + 0.2, np.array(report["bit_rate_ours"]) * 100, 0.4, label="ours = 1")
    for i, a in enumerate(report["agreement"]):
        ax.text(i, 2, f"{a * 100:.1f} %\nagree", ha="center", fontsize=8, color="white")
    ax.set_xticks(x, list(BSD_BIT_NAMES))
    ax.set_ylabel("locations (%)")
    ax.set_title(f"{Path(report['dataset']).name}: {report['n_locations']} locations")
    ax.legend()
    fig.tight_layout()
    save_figure(fig, target, dpi=130)
    plt.close(fig)
