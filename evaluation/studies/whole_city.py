"""The dense trial on a whole city: every shipped extract merged, at 2 m, against the map of the area alone (issue 18).

The trial's map is the extract *around* the test area (a 150 m margin). A
user does not know where they are: the map is the city. This merges the
shipped extracts (OpenStreetMap data of lower Manhattan and of midtown;
:func:`merge_extracts`, duplicates at the seams removed by libosmium), builds
the dense map of their whole union at the trial's definition, and localises
the same routes with the chosen design on both maps, side by side: accuracy,
time, the map's size. What changes is the prior: spread over every state of
the city instead of the area's.

Run::

    python -m evaluation.studies.whole_city --dataset ../shared/data/streetlearn/wallstreet5k \\
        --osm ../shared/data/osm/manhattan_lower_financial_district.osm.pbf \\
              ../shared/data/osm/manhattan_midtown_chelsea.osm.pbf \\
        --calibrate-on ../shared/data/streetlearn/unionsquare5k ../shared/data/osm/manhattan_midtown_chelsea.osm.pbf \\
        --routes 50 --json whole_city.json --markdown whole_city.md

The first ``--osm`` extract is the area's own (the small map); the merged
extract is cached beside the dense maps (``--cache-dir``, default the
trial's cache).
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from evaluation.arguments import (
    CommandParser,
    cache_dir,
    existing_dir,
    existing_file,
    existing_path,
    output_file,
    positive_int,
)
from evaluation.exits import script
from maps.errors import DataError

#: the scores reported per map (at route length 40), from :func:`evaluation.dense.scores.headline`
COLUMNS = ("within_5m", "within_10m", "within_25m", "within_50m", "ever_localised", "median_error_m")


def merge_extracts(paths: Sequence[Path], cache_dir: Path) -> tuple[Path, tuple[float, float, float, float]]:
    """One ``.osm.pbf`` holding every object of ``paths`` once (cached by their names, sizes and times), and the
    union of their header boxes (W, S, E, N)."""
    import osmium

    from maps.atomic import atomic_path
    from maps.osm import file_bbox

    boxes = []
    for p in paths:
        box = file_bbox(p)
        if box is None:
            raise DataError(f"{p}: the extract has no bounding box in its header; the union of the extracts needs one")
        boxes.append(box)
    union = (min(b[0] for b in boxes), min(b[1] for b in boxes), max(b[2] for b in boxes), max(b[3] for b in boxes))
    key = hashlib.sha256(repr([(p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in paths]).encode()).hexdigest()
    target = cache_dir / f"merged-{'+'.join(p.name.split('.')[0] for p in paths)}-{key[:16]}.osm.pbf"
    if not target.is_file():
        cache_dir.mkdir(parents=True, exist_ok=True)
        reader = osmium.MergeInputReader()
        for p in paths:
            reader.add_file(str(p))
        with atomic_path(target, suffix=".osm.pbf") as tmp:
            tmp.unlink()  # libosmium opens a new file only
            try:
                writer = osmium.WriteHandler(str(tmp))
                reader.apply(writer, simplify=True)  # sorted, one version of each object
                writer.close()
            except RuntimeError as exc:  # libosmium reports unreadable input and failed writes so
                raise DataError(f"merging {', '.join(map(str, paths))} into {target}: {exc}") from exc
    return target, union


def _row(name: str, payload: dict[str, Any], seconds: float) -> dict[str, Any]:
    from evaluation.dense.scores import headline

    return {"map": name, "n_states": payload["map"]["n_states"], "n_routes": payload["n_routes"],
            "motion": payload["filter"]["motion"], **headline(payload),
            "seconds_filtering": payload["seconds_filtering"], "seconds_per_route": payload["seconds_per_route"],
            "seconds_map": payload["map"]["seconds_to_build"], "seconds_command": round(seconds, 1)}


def markdown(rows: Sequence[dict[str, Any]]) -> str:
    """The side-by-side table."""
    head = ("| map | states | within 5 m | within 10 m | within 25 m | within 50 m | ever localised | median error m |"
            " filtering s (per route) |")
    lines = [head, "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['map']} | {r['n_states']:,} | {r['within_5m']} % | {r['within_10m']} % | "
                     f"{r['within_25m']} % | {r['within_50m']} % | {r['ever_localised']} % | {r['median_error_m']} |"
                     f" {r['seconds_filtering']} ({r['seconds_per_route']}) |")
    return "\n".join(lines)


@script("python -m evaluation.studies.whole_city")
def main(argv: Sequence[str] | None = None) -> int:
    p = CommandParser(prog="python -m evaluation.studies.whole_city", description=__doc__.split("\n")[0])
    p.add_argument("--dataset", type=existing_dir, required=True, help="the StreetLearn test area")
    p.add_argument("--osm", nargs="+", type=existing_file, required=True,
                   help="the extracts of the city; the first holds the area")
    p.add_argument("--calibrate-on", nargs=2, type=existing_path, required=True, metavar=("DATASET", "OSM"))
    p.add_argument("--routes", type=positive_int, default=50)
    p.add_argument("--cache-dir", type=cache_dir, default=None)
    p.add_argument("--json", type=output_file, required=True)
    p.add_argument("--markdown", type=output_file, default=None)
    args = p.parse_args(argv)
    from evaluation.dense.design import CHOSEN, TrialSetup
    from evaluation.dense.inputs import default_cache_dir, prepare
    from evaluation.dense.run import run_trial
    from evaluation.outputs import OutputPlan
    from maps.atomic import atomic_open, write_json

    extracts = [Path(x) for x in args.osm]
    cache = Path(args.cache_dir) if args.cache_dir else default_cache_dir()
    with OutputPlan() as plan:
        plan.declare_args(args)  # every input and output checked before the first map is built
        if args.cache_dir is None:
            plan.cache(cache, "--cache-dir")
        rows, payloads = [], {}
        t0 = time.perf_counter()
        small = prepare(TrialSetup(n_routes=args.routes), args.dataset, extracts[0], tuple(args.calibrate_on),
                        cache, progress=False)
        payloads["area"] = run_trial(small, CHOSEN, progress=False).payload
        rows.append(_row(f"{extracts[0].name} around the area", payloads["area"], time.perf_counter() - t0))
        t0 = time.perf_counter()
        merged, union = merge_extracts(extracts, cache)
        city = prepare(TrialSetup(n_routes=args.routes, bbox=union), args.dataset, merged,
                       tuple(args.calibrate_on), cache, progress=False)
        payloads["city"] = run_trial(city, CHOSEN, progress=False).payload
        rows.append(_row(f"{' + '.join(x.name for x in extracts)}, whole", payloads["city"],
                         time.perf_counter() - t0))
        table = markdown(rows)
        result = {"dataset": args.dataset, "extracts": [str(x) for x in extracts], "union_bbox": list(union),
                  "merged_extract": str(merged), "design": CHOSEN.as_dict(), "rows": rows, "payloads": payloads}
        write_json(args.json, result)
        if args.markdown is not None:
            with atomic_open(args.markdown) as fh:
                fh.write(table + "\n")
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
