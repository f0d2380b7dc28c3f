"""The dense trial's design, chosen on the development area one choice at a time (issue 11).

The development (calibration) area is unionsquare5k, the routes inside the
midtown extract, its bits' models fitted on wallstreet5k; wallstreet5k (the
test area) is never run here. Every variant changes **one** thing from the
chosen design (:data:`evaluation.dense.design.CHOSEN`), so each row says
what that choice is worth there:

1. the bits' observation model (q = 0.75, per-bit / raw-conditioned / joint
   confusion, each as fitted or scaled to the thesis' mean accuracy 0.75,
   tempered, with an uninformative off-map component, with the errors' runs
   modelled as a per-bit Markov chain);
2. motion: junction areas (turns anywhere inside a junction), two-way travel,
   the jump probability, the filter's odometry and turn errors, the lr threshold;
3. re-localisation: the jump component, counted as routes that lost a held
   track and found it again (``recovery``);
4. the map definition (today's against the calibrated one of
   :mod:`evaluation.studies.bit_agreement`);
5. the estimate (the best mode's radius);
6. heading sensors (a simulated compass, heading change) and the particle filter;

plus the ORACLE rows (our map's bits at the matched states instead of the
CNN bits): what the filter and the map can do with perfect bits.

The rule fixed before looking: the headline is the share of routes within
5 m at L = 40 (bayes, lr turns, no compass); a change is adopted only when it
beats the chosen design by more than one standard error of that share,
otherwise the simpler choice stays. Standard errors are binomial over the
routes; variants are paired (same routes, same simulated sensors), so
differences are less noisy than the errors suggest, but not by much.

Run (about 20 minutes on 2 busy cores)::

    python -m evaluation.studies.trial_design \\
        --dataset ../shared/data/streetlearn/unionsquare5k --osm ../shared/data/osm/manhattan_midtown_chelsea.osm.pbf \\
        --calibrate-on ../shared/data/streetlearn/wallstreet5k \\
            ../shared/data/osm/manhattan_lower_financial_district.osm.pbf \\
        --json results/trial_design.json
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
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
from evaluation.dense.design import BEFORE, CHOSEN, TrialDesign, TrialSetup
from evaluation.dense.inputs import TrialInputs, default_cache_dir, prepare
from evaluation.dense.run import run_trial
from evaluation.dense.scores import headline, standard_error_pct
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from maps.atomic import write_json
from maps.definition import MapDefinition
from maps.errors import DataError

TEST_AREAS = ("wallstreet5k",)  # never run here: the design is chosen without them


@dataclass(frozen=True)
class Variant:
    """One row: a name, the group it belongs to, and what it changes (setup and/or design fields)."""

    name: str
    group: str
    design: dict[str, Any] = field(default_factory=dict)
    setup: dict[str, Any] = field(default_factory=dict)
    method: str = "bayes"

    def build(self, base_setup: TrialSetup, base: TrialDesign) -> tuple[TrialSetup, TrialDesign]:
        return dataclasses.replace(base_setup, **self.setup), dataclasses.replace(base, **self.design)


def variants(size: str = "full") -> list[Variant]:
    """The rows of the study (``size="small"``: three rows, for tests)."""
    if size == "small":
        return [Variant("chosen", "reference"), Variant("bits q=0.75", "bits", {"bits": "q"}),
                Variant("oracle, chosen", "oracle", setup={"oracle_bits": True})]
    if size != "full":
        raise DataError(f"size {size!r}: expected 'full' or 'small'")
    before = BEFORE.changes_from(CHOSEN)
    return [
        Variant("chosen", "reference"),
        Variant("before the study (q=0.75, no junction areas, eps 0.05)", "reference", before),
        # 1. bits
        *[Variant(f"bits {b}", "bits", {"bits": b})
          for b in ("q", "confusion", "confusion-scaled", "raw", "raw-scaled", "joint")],
        Variant("bits tempered 0.7", "bits", {"temperature": 0.7}),
        Variant("bits + uninformative 0.05 (off-map)", "bits", {"uninformative": 0.05}),
        Variant("bits + error runs (per-bit Markov chain of the errors)", "bits", {"error_runs": True}),
        # 2. motion
        *[Variant(f"junction area {r:g} m", "motion", {"junction_area_m": r})
          for r in (0.0, 2.0, 3.0, 4.0, 6.0, 10.0) if r != CHOSEN.junction_area_m],
        Variant("two-way travel", "motion", {"map": dataclasses.replace(CHOSEN.map, two_way=True)}),
        *[Variant(f"jump {p:g}", "motion", {"jump_probability": p}) for p in (1e-4, 1e-2)],
        Variant("filter odometry 0.10, 1 m", "motion", {"odometry_sigma_rel": 0.10, "odometry_sigma_min_m": 1.0}),
        Variant("filter odometry 0.20, 3 m", "motion", {"odometry_sigma_rel": 0.20, "odometry_sigma_min_m": 3.0}),
        *[Variant(f"turn eps {e:g}", "motion", {"turn_eps": e}) for e in (0.05, 0.3)],
        *[Variant(f"lr threshold {t:g} deg", "motion", setup={"turn_threshold_deg": t}) for t in (30.0, 45.0)],
        # 4. map definition
        Variant("map: today's definition (drive, junctions within 30 m)", "map",
                {"map": MapDefinition(spacing_m=CHOSEN.map.spacing_m, radius_m=CHOSEN.map.radius_m)}),
        # 5. estimate
        *[Variant(f"mode radius {r:g} m", "estimate", {"mode_radius_m": r}) for r in (4.0, 20.0)],
        # 6. heading sensors and the particle filter
        Variant("compass 15", "sensors", setup={"compass_deg": 15.0}),
        *[Variant(f"heading change 10, outlier weight {w:g}", "sensors", {"heading_change_outlier": w},
                  setup={"heading_change_deg": 10.0}) for w in (0.0, 0.05, 0.2)],
        Variant("particle", "sensors", method="particle"),
        Variant("particle, compass 15", "sensors", setup={"compass_deg": 15.0}, method="particle"),
        # oracle
        Variant("oracle, chosen", "oracle", setup={"oracle_bits": True}),
        Variant("oracle, before the study", "oracle", before, setup={"oracle_bits": True}),
        Variant("oracle, bits q=0.95", "oracle", {"bits": "q", "q": 0.95}, setup={"oracle_bits": True}),
        Variant("oracle, compass 15", "oracle", setup={"oracle_bits": True, "compass_deg": 15.0}),
    ]


def _setup_key(setup: TrialSetup) -> str:
    d = dataclasses.asdict(setup)
    return repr(sorted((k, repr(v)) for k, v in d.items()))


def run_study(dataset: str, osm: str, calibrate_on: tuple[str, str], rows: Sequence[Variant], base_setup: TrialSetup,
              base: TrialDesign = CHOSEN, particles: int = 20_000, cache_dir: Any = None,
              progress: bool = True) -> dict[str, Any]:
    """Run every variant on the development area; one prepared input per distinct setup."""
    from tqdm import tqdm

    prepared: dict[str, TrialInputs] = {}
    out_rows = []
    for v in tqdm(rows, desc="variants", unit="variant", disable=not progress):
        setup, design = v.build(base_setup, base)
        key = _setup_key(setup) + repr(design.map)
        if key not in prepared:
            prepared[key] = prepare(setup, dataset, osm, calibrate_on, cache_dir, progress=False,
                                    map_definition=design.map)
        inputs = prepared[key]
        if inputs.area.name in TEST_AREAS:
            raise DataError(f"{inputs.area.name} is a test area: the design is chosen on the development area only")
        t0 = time.perf_counter()
        result = run_trial(inputs, design, v.method, particles, setup.seed, smooth=False, progress=False)
        row = headline(result.payload)
        n = result.payload["n_routes"]
        out_rows.append({"name": v.name, "group": v.group, "method": v.method,
                         "design_changes": design.differences(base),
                         "setup_changes": {k: (dict(x) if isinstance(x, dict) else x) for k, x in v.setup.items()},
                         **row, "se_within_5m": standard_error_pct(row["within_5m"], n),
                         "median_along_near_m": result.payload["at_route_length"]["median_along_road_near_m"],
                         "median_across_near_m": result.payload["at_route_length"]["median_across_road_near_m"],
                         "recovery": result.payload["recovery"], "n_routes": n,
                         "bits_model": result.payload["bits_model"]["repr"],
                         "seconds": round(time.perf_counter() - t0, 1)})
        if progress:
            tqdm.write(f"{v.name:60s} " + " ".join(f"{row[k]:5.1f}" for k in
                                                   ("within_5m", "within_10m", "within_25m", "within_50m",
                                                    "ever_localised")))
    return {"development_area": dataset, "osm": osm, "calibrated_on": list(calibrate_on),
            "base_design": base.as_dict(), "base_setup": {k: v for k, v in dataclasses.asdict(base_setup).items()
                                                          if not k.startswith("user_")},
            "criterion": "within 5 m at L = 40 (bayes, lr, no compass); adopt a change only when it beats the "
                         "chosen design by more than one standard error",
            "columns": ["within_5m", "within_10m", "within_25m", "within_50m", "ever_localised"],
            "rows": out_rows}


def markdown_table(study: dict[str, Any]) -> str:
    """The rows as a Markdown table (% of routes at L = 40)."""
    lines = ["| variant | ≤ 5 m | ≤ 10 m | ≤ 25 m | ≤ 50 m | ever localised | lost / found again |",
             "|---|---|---|---|---|---|---|"]
    for r in study["rows"]:
        lines.append(f"| {r['name']} | {r['within_5m']:.1f} ± {r['se_within_5m']:.1f} | {r['within_10m']:.1f} | "
                     f"{r['within_25m']:.1f} | {r['within_50m']:.1f} | {r['ever_localised']:.1f} | "
                     f"{r['recovery']['lost']} / {r['recovery']['recovered']} |")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = CommandParser(prog="python -m evaluation.studies.trial_design", description=__doc__.split("\n")[0])
    p.add_argument("--dataset", type=existing_dir, required=True, help="the DEVELOPMENT area (never the test area)")
    p.add_argument("--osm", type=existing_file, required=True)
    p.add_argument("--calibrate-on", nargs=2, type=existing_path, required=True, metavar=("DATASET", "OSM"))
    p.add_argument("--routes", type=positive_int, default=None)
    p.add_argument("--size", default="full", choices=("full", "small"))
    p.add_argument("--particles", type=positive_int, default=20_000)
    p.add_argument("--cache-dir", type=cache_dir, default=None)
    p.add_argument("--json", type=output_file, required=True)
    p.add_argument("--markdown", type=output_file, default=None, help="also write the table as Markdown here")
    p.add_argument("--quiet", action="store_true")
    return p


@script("python -m evaluation.studies.trial_design")
def main(argv: Sequence[str] | None = None) -> int:
    from maps.atomic import atomic_open

    args = build_parser().parse_args(argv)
    setup = TrialSetup(n_routes=args.routes)
    with OutputPlan() as plan:
        plan.declare_args(args)
        cache = args.cache_dir or plan.cache(default_cache_dir(), "--cache-dir")
        study = run_study(args.dataset, args.osm, tuple(args.calibrate_on), variants(args.size), setup,
                          particles=args.particles, cache_dir=cache, progress=not args.quiet)
        write_json(args.json, study)
        table = markdown_table(study)
        if args.markdown:
            with atomic_open(args.markdown, "w") as f:
                f.write(table + "\n")
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
