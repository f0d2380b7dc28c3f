"""``all``: build the city maps from OSM extracts (cached) and run the whole set, with a one-page summary.

Maps are built with :mod:`maps.osm` / :mod:`maps.build` into ``OUT/maps/<city>.npz``
and reused when present. ``features`` runs on every city; the other experiments
on London (the thesis's main map). ``summary.md`` is written last.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

from evaluation.arguments import (
    classifier_accuracy,
    existing_dir,
    int_in,
    output_dir,
    positive_float,
    positive_int,
    seed,
    text,
)
from evaluation.experiments.runner import check_alpha
from evaluation.outputs import declare_cache
from maps.atomic import atomic_open
from maps.errors import DataError

NAME = "all"
FIGURE = "all"
HELP = "Build London, both Manhattan extracts, Monaco, Boston, Helsinki and run every experiment; summary.md."

CITIES: dict[str, str] = {
    "london": "london_fitzrovia_marylebone.osm.pbf",
    "manhattan-midtown": "manhattan_midtown_chelsea.osm.pbf",
    "manhattan-lower": "manhattan_lower_financial_district.osm.pbf",
    "monaco": "monaco_2023-01-07.osm.pbf",
    "boston": "boston_back_bay.osm.pbf",
    "helsinki": "helsinki_centre.osm.pbf",
}
MAIN_CITY = "london"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--osm-dir", type=existing_dir, required=True,
                   help="folder with the OSM extracts (e.g. ../shared/data/osm)")
    p.add_argument("--out", type=output_dir, required=True, help="output folder (city maps are cached in OUT/maps)")
    p.add_argument("--cities", type=text, default=",".join(CITIES), help=f"comma-separated, from {','.join(CITIES)}")
    p.add_argument("--experiments", type=text, default="accuracy-sweep,features,turns,routes,hotspots,compare",
                   help="which experiments to run")
    p.add_argument("--spacing", type=positive_float, default=10.0, help="metres between map locations (default 10)")
    p.add_argument("--alpha", type=classifier_accuracy, default=0.75)
    p.add_argument("--routes", type=positive_int, default=200)
    p.add_argument("--length", type=int_in(2), default=40)
    p.add_argument("--route-counts", type=text, default="100,200,300,400,500", help="test-route counts of the routes experiment")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--workers", type=positive_int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--scheduler", type=text, default=None, help="dask.distributed scheduler address")


def build_city_map(osm_dir: Path, city: str, out: Path, spacing: float) -> Path:
    """``out/maps/<city>.npz``, built from the OSM extract unless already there (the cache)."""
    from maps.build import build_location_graph
    from maps.osm import read_osm

    target = out / "maps" / f"{city}.npz"
    if target.is_file():
        return target
    src = osm_dir / CITIES[city]
    if not src.is_file():
        raise DataError(f"{src}: OSM extract of {city!r} not found in --osm-dir")
    osm = read_osm(src, name=city)
    graph = build_location_graph(osm.roads, osm.buildings, spacing=spacing, name=city, source=osm.source,
                                 progress=True)
    graph.save(target)
    return target


def _ns(**kw: Any) -> argparse.Namespace:
    return argparse.Namespace(**kw)


def run(args: argparse.Namespace) -> dict[str, Any]:
    from evaluation.experiments import get_experiment

    cities = [c for c in args.cities.split(",") if c]
    unknown = [c for c in cities if c not in CITIES]
    if unknown or not cities:
        raise DataError(f"--cities: unknown city {unknown}; expected some of {sorted(CITIES)}")
    check_alpha(args.alpha)
    names = [e for e in args.experiments.split(",") if e]
    for e in names:
        if e == NAME:
            raise DataError("--experiments: 'all' cannot run itself")
        get_experiment(e)
    osm_dir, out = Path(args.osm_dir), Path(args.out)
    if not osm_dir.is_dir():
        raise DataError(f"--osm-dir {osm_dir}: not a folder")
    try:
        counts = [int(c) for c in args.route_counts.split(",") if c.strip()]
    except ValueError as exc:
        raise DataError(f"--route-counts {args.route_counts!r}: expected comma-separated integers") from exc
    if not counts or min(counts) < 1:
        raise DataError(f"--route-counts {args.route_counts!r}: expected positive integers")
    declare_cache(out / "maps", "--out")  # built city maps are reused by the next run, even after a failure
    maps = {c: build_city_map(osm_dir, c, out, args.spacing) for c in cities}
    main = maps.get(MAIN_CITY, maps[cities[0]])
    common = dict(option=[], routes=args.routes, length=args.length, seed=args.seed, workers=args.workers,
                  scheduler=args.scheduler)
    plans: dict[str, argparse.Namespace] = {
        "accuracy-sweep": _ns(map=str(main), out=str(out / "accuracy-sweep"), turns="lr", methods="thesis",
                              alphas="0.5,0.6,0.7,0.8,0.9,1.0", **common),
        "features": _ns(map=[str(m) for m in maps.values()], out=str(out / "features"), turns="lr",
                        methods="thesis", alphas="1.0,0.8,0.6", **common),
        "turns": _ns(map=str(main), out=str(out / "turns"), alpha=args.alpha, methods="thesis", **common),
        "routes": _ns(map=str(main), out=str(out / "routes"), alpha=args.alpha, turns="lr", methods="thesis",
                      counts=args.route_counts, **common),
        "hotspots": _ns(map=str(main), out=str(out / "hotspots"), alpha=args.alpha, turns="lr",
                        snapshots="2,24,48", route_index=0, gif_fps=4.0,
                        **{**common, "routes": min(20, args.routes), "length": max(50, args.length)}),
        "compare": _ns(map=str(main), out=str(out / "compare"), alpha=args.alpha, turns="lr", methods=None,
                       **{**common, "workers": 1}),
    }
    results: dict[str, Any] = {}
    timings: dict[str, float] = {}
    for e in names:
        t0 = time.perf_counter()
        results[e] = get_experiment(e).run(plans[e])
        timings[e] = time.perf_counter() - t0
    write_summary(out, maps, results, timings, args)
    return {"experiment": NAME, "maps": {c: str(p) for c, p in maps.items()}, "ran": names}


def write_summary(out: Path, maps: dict[str, Path], results: dict[str, Any], timings: dict[str, float],
                  args: argparse.Namespace) -> None:
    """One-page Markdown summary with the plots."""
    lines = ["# mapfilter experiments", "",
             f"Maps (OpenStreetMap © OpenStreetMap contributors, ODbL), spacing {args.spacing:g} m: "
             + ", ".join(f"`{c}`" for c in maps) + ".", "",
             f"α = {args.alpha:g}, seed {args.seed}; *localised* = bootstrapping criterion fired "
             "(best routes overlap ≥ 80 % for 5 successive steps) and the estimate is correct.", ""]
    if "accuracy-sweep" in results:
        curves = results["accuracy-sweep"]["curves"]
        lines += ["## Fig 5.15 — accuracy sweep", "", "| α | localised L=10 | L=20 | L=40 |", "|---|---|---|---|"]
        for label, c in curves.items():
            loc = c["localised"]
            lines.append(f"| {label} | " + " | ".join(f"{100 * loc[min(L, len(loc)) - 1]:.1f}" for L in (10, 20, 40))
                         + " |")
        lines += ["", "![accuracy sweep](accuracy-sweep/accuracy-sweep.png)", ""]
    if "features" in results:
        lines += ["## Fig 5.16 — features per city", ""]
        lines += [f"![{c}](features/{v['png']})" for c, v in results["features"]["maps"].items()] + [""]
    for e, title, png in (("turns", "Fig 6.10 — turns", "turns/turns.png"),
                          ("routes", "Fig 6.11 — number of test routes", "routes/routes.png"),
                          ("hotspots", "Fig 6.12 — posterior hotspots", "hotspots/hotspots.png")):
        if e in results:
            lines += [f"## {title}", "", f"![{e}]({png})", ""]
    if "compare" in results:
        from evaluation.experiments.compare import table_markdown

        lines += ["## Filters vs exhaustive search", "", table_markdown(results["compare"]["curves"]),
                  "![compare](compare/compare.png)", ""]
    lines += ["## Run times", "", " · ".join(f"{e} {t:.0f} s" for e, t in timings.items()), ""]
    with atomic_open(out / "summary.md") as fh:
        fh.write("\n".join(lines))
