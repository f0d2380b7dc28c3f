"""Which road network and junction definition makes the CNN bits agree best with our own map (issue 11).

The CNN bits of the StreetLearn panoramas were trained on labels from an
older map. This study builds the dense map of the *calibration* area under
every candidate definition (:func:`candidate_grid`: road network, pedestrian
ways, sidewalks, junction definition, junction radius, gap-ray length),
matches each panorama to the nearest dense state heading its way
(:func:`evaluation.dense.inputs.matched_states`) and scores how well the map
bits explain the CNN bits. The choice is made by a criterion fixed before
looking (:data:`CRITERION`), on the calibration area only; it is then applied
unchanged to the *test* area, whose numbers are reported and never used.

It also fits, on the calibration area, the confusion of the CNN bits
conditioned on the raw map measurement behind each bit (distance to the
junction, run of free rays), chooses its bins there by the same kind of
held-out likelihood, and reports the mean log-likelihood per bit of the test
area's CNN bits under a fixed q = 0.75, the plain per-bit confusion and the
raw-conditioned ones, all fitted on the calibration area, and the last two
with their shape kept and their level scaled to a mean accuracy of 0.75
(the CNN of another area may be less accurate than the calibration area's).

Run::

    python -m evaluation.studies.bit_agreement \\
        --calibrate-on ../shared/data/streetlearn/unionsquare5k ../shared/data/osm/manhattan_midtown_chelsea.osm.pbf \\
        --test ../shared/data/streetlearn/wallstreet5k ../shared/data/osm/manhattan_lower_financial_district.osm.pbf \\
        --json results/bit_agreement.json --plot results/bit_agreement.png
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from evaluation.arguments import (
    CommandParser,
    cache_dir,
    deprecated_alias,
    existing_path,
    non_negative_float,
    output_figure,
    output_file,
    positive_float,
    text,
)
from evaluation.calibration.leakage import refuse_leakage
from evaluation.dense.inputs import DenseMap, default_cache_dir, dense_map, matched_states
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from evaluation.routes.validate_bsd import validate_bsd
from evaluation.studies import bit_scores as bs
from maps.atomic import write_json
from maps.definition import MapDefinition
from maps.errors import DataError
from maps.geodesy import degree_scale, margin_degrees
from maps.location_graph import BSD_BIT_NAMES
from maps.osm import read_osm
from maps.streetlearn import StreetLearnArea

MAIN_NET = "resnet18"
CRITERION = ("mean over the 4 bits of the held-out log-likelihood per panorama of the resnet18 CNN bits on the "
             "calibration area: a per-bit 2x2 confusion fitted on all spatial folds (square blocks) but one scores "
             "the one left out; panoramas without a matched dense state are scored by the bits' marginal rates; "
             "candidates within {tie} nats of the best are tied, and the tie goes to the fewest changes from "
             "today's map")
TIE_NATS = 1e-3
Q_FIXED = 0.75


# ------------------------------------------------------------------------ candidates
@dataclass(frozen=True)
class MapCandidate:
    """One candidate map definition: the fields of :class:`maps.definition.MapDefinition` the study varies."""

    network: str = "drive"
    extra_highways: tuple[str, ...] = ()
    sidewalks: bool = True
    junctions: str = "degree"
    junction_radius_m: float | None = None  # None: the BSD radius
    ray_length_m: float | None = None  # None: the BSD radius

    @property
    def label(self) -> str:
        """Short name, e.g. ``drive+pedestrian j=degree+turn jr=35 ray=35`` (defaults left out)."""
        roads = self.network + "".join(f"+{h}" for h in self.extra_highways) + ("" if self.sidewalks else "-sidewalks")
        parts = [roads]
        if self.junctions != "degree":
            parts.append(f"j={self.junctions}")
        if self.junction_radius_m is not None:
            parts.append(f"jr={self.junction_radius_m:g}")
        if self.ray_length_m is not None:
            parts.append(f"ray={self.ray_length_m:g}")
        return " ".join(parts)

    @property
    def n_changes(self) -> int:
        """How many fields differ from today's map (:data:`OLD`)."""
        return sum(getattr(self, f.name) != getattr(OLD, f.name) for f in dataclasses.fields(self))

    def definition(self, spacing_m: float, radius_m: float) -> MapDefinition:
        """The map definition of this candidate at a spacing and BSD radius."""
        return MapDefinition(spacing_m=spacing_m, radius_m=radius_m, network=self.network,
                             extra_highways=self.extra_highways, sidewalks=self.sidewalks, junctions=self.junctions,
                             junction_radius_m=self.junction_radius_m, ray_length_m=self.ray_length_m)

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"label": self.label, **dataclasses.asdict(self)}


OLD = MapCandidate()
ROAD_NETWORKS: dict[str, dict[str, Any]] = {
    "drive": {},
    "drive_service": {"network": "drive_service"},
    "drive+pedestrian": {"extra_highways": ("pedestrian",)},
    "drive_service+pedestrian": {"network": "drive_service", "extra_highways": ("pedestrian",)},
    "walk": {"network": "walk"},
    "walk-sidewalks": {"network": "walk", "sidewalks": False},
}
JUNCTION_CHOICES = ("degree", "name", "degree+name", "degree+turn", "ways")


def candidate_grid(size: str = "full") -> list[MapCandidate]:
    """The candidates: every road network × junction definition × junction radius (30, 35) × ray length (30, 35).

    ``size="small"`` is a 4-candidate grid for tests.
    """
    if size == "small":
        return [OLD, MapCandidate(junctions="degree+turn"), MapCandidate(extra_highways=("pedestrian",)),
                MapCandidate(ray_length_m=35.0)]
    if size != "full":
        raise DataError(f"grid {size!r}: expected 'full' or 'small'")
    out = []
    for roads, junctions, jr, ray in itertools.product(ROAD_NETWORKS.values(), JUNCTION_CHOICES, (None, 35.0),
                                                       (None, 35.0)):
        out.append(MapCandidate(junctions=junctions, junction_radius_m=jr, ray_length_m=ray, **roads))
    return out


# ---------------------------------------------------------------------- one area
@dataclass
class AreaData:
    """A StreetLearn area, its OSM extract, and the panoramas the study uses (inside the extract)."""

    area: StreetLearnArea
    osm: Path
    inside: np.ndarray  # (N,) bool: at least edge_margin_m inside the extract
    folds: np.ndarray  # (n_inside,) spatial fold of each used panorama
    nets: list[str]
    fold_blocks_m: float = 200.0

    @property
    def used(self) -> np.ndarray:
        """Indices of the panoramas used."""
        return np.flatnonzero(self.inside)

    def observed(self, net: str) -> np.ndarray:
        """(n_inside, 4) CNN bits of ``net`` at the used panoramas."""
        return self.area.observations(f"bsd:{net}").query[self.inside]

    @property
    def published(self) -> np.ndarray:
        """(n_inside, 4) the published map bits (``BSDs``) at the used panoramas."""
        return self.area.graph.bsd[self.inside]


def load_area(folder: str | Path, osm: str | Path, edge_margin_m: float, nets: Sequence[str] | None = None,
              n_folds: int = 5, block_m: float = 200.0) -> AreaData:
    """Read an area and keep the panoramas at least ``edge_margin_m`` inside its extract (roads are cut there)."""
    from maps.osm import file_bbox

    area = StreetLearnArea(folder)
    if area.latlon is None:
        raise DataError(f"{area.folder}: the study needs coords.csv (each panorama's lat/lon)")
    osm = Path(osm)
    if not osm.is_file():
        raise DataError(f"{osm}: OSM file not found")
    have = area.bsd_networks()
    nets = list(have if nets is None else nets)
    missing = [n for n in nets if n not in have]
    if missing or not nets:
        raise DataError(f"--nets {missing or nets}: {area.name} has CNN bits of {have}")
    box = file_bbox(osm)
    ll = area.latlon
    if box is None:
        inside = np.ones(len(ll), dtype=bool)
    else:
        dlat, dlon = margin_degrees(edge_margin_m, float(ll[:, 0].mean()))
        inside = ((ll[:, 1] >= box[0] + dlon) & (ll[:, 1] <= box[2] - dlon) & (ll[:, 0] >= box[1] + dlat)
                  & (ll[:, 0] <= box[3] - dlat))
    if inside.sum() < 50:
        raise DataError(f"{area.name}: only {int(inside.sum())} panoramas lie {edge_margin_m:g} m inside {osm.name}; "
                        "expected an extract that covers the area")
    xy = (ll[inside] * degree_scale(float(ll[:, 0].mean())))[:, ::-1]  # metres (east, north) up to an offset: enough for square blocks
    return AreaData(area=area, osm=osm, inside=inside, folds=bs.spatial_folds(xy, n_folds, block_m), nets=nets,
                    fold_blocks_m=block_m)


def check_no_leakage(calib: AreaData, test: AreaData) -> None:
    """Refuse a calibration area that is the test area or holds its panoramas (the one leakage rule)."""
    refuse_leakage(test.area, calib.area, "--calibrate-on")


def build(data: AreaData, cand: MapCandidate, spacing: float, radius: float, cache: Path | None) -> DenseMap:
    """The dense map of ``data``'s extract under ``cand`` (cached)."""
    assert data.area.latlon is not None
    return dense_map(data.area.latlon, data.osm, cand.definition(spacing, radius), cache, progress=False)


def matched_table(data: AreaData, dense: DenseMap) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For the used panoramas: matched (bool), map bits (zeros where unmatched), raw (n, 4), matched state."""
    match = matched_states(data.area, dense)[data.inside]
    ok = match >= 0
    state = np.where(ok, match, 0)
    bits = np.where(ok[:, None], dense.graph.bsd[state], 0).astype(np.uint8)
    raw = np.column_stack([np.asarray(dense.graph.raw[k], dtype=np.float64)[state] for k in bs.RAW_KEYS])
    raw[~ok] = np.nan
    return ok, bits, raw, match


def score_candidate(data: AreaData, dense: DenseMap) -> dict[str, Any]:
    """Agreement and held-out log-likelihood of every net's CNN bits (and of the published bits) against the map."""
    ok, bits, _, _ = matched_table(data, dense)
    out: dict[str, Any] = {"n_used": int(len(ok)), "n_matched": int(ok.sum()),
                           "map_bit_rate": _r(bits[ok].mean(axis=0)), "nets": {}}
    for net in data.nets:
        obs = data.observed(net)
        ll = bs.cv_log_likelihood(bits, obs, ok, data.folds)
        base = bs.marginal_cv_log_likelihood(obs, data.folds)
        out["nets"][net] = {"agreement": _r(bs.agreement(bits[ok], obs[ok])),
                            "cv_log_likelihood": _r(ll.mean(axis=0), 5),
                            "cv_log_likelihood_mean": round(float(ll.mean()), 5),
                            "gain_over_marginal": round(float(ll.mean() - base.mean()), 5),
                            "_per_panorama": ll.mean(axis=1)}
    out["published"] = {"agreement": _r(bs.agreement(bits[ok], data.published[ok]))}
    return out


def choose(scores: list[dict[str, Any]], candidates: list[MapCandidate], tie: float = TIE_NATS) -> int:
    """Index of the chosen candidate under :data:`CRITERION`."""
    crit = np.array([s["nets"][MAIN_NET]["cv_log_likelihood_mean"] for s in scores])
    tied = np.flatnonzero(crit >= crit.max() - tie)
    return int(min(tied, key=lambda i: (candidates[i].n_changes, -crit[i])))


# ------------------------------------------------------------------ raw-conditioned
BIN_CHOICES: tuple[bs.RawBins, ...] = (
    bs.LEAD_BINS,
    bs.RawBins("junction to 100 m, lead gap bins", (5, 10, 15, 20, 25, 30, 35, 40, 50, 60, 80, 100),
               bs.LEAD_BINS.gap_edges),
    bs.RawBins("junction to 100 m coarse, lead gap bins", (10, 20, 30, 35, 45, 60, 100), bs.LEAD_BINS.gap_edges),
    bs.RawBins("lead junction bins, fine gap bins", bs.LEAD_BINS.junction_edges,
               (0.5, 2.5, 5.5, 10.5, 20.5, 30.5, 40.5, 43.5, 46.5)),
    bs.RawBins("junction to 100 m, fine gap bins", (5, 10, 15, 20, 25, 30, 35, 40, 50, 60, 80, 100),
               (0.5, 2.5, 5.5, 10.5, 20.5, 30.5, 40.5, 43.5, 46.5)),
    bs.RawBins("junction to 100 m coarse, fine gap bins", (10, 20, 30, 35, 45, 60, 100),
               (0.5, 2.5, 5.5, 10.5, 20.5, 30.5, 40.5, 43.5, 46.5)),
)


def likelihood_comparison(calib: AreaData, calib_dense: DenseMap, test: AreaData, test_dense: DenseMap,
                          net: str = MAIN_NET) -> dict[str, Any]:
    """Bins chosen on the calibration area by held-out likelihood; every model fitted there, scored on the test area."""
    c_ok, c_bits, c_raw, _ = matched_table(calib, calib_dense)
    t_ok, t_bits, t_raw, _ = matched_table(test, test_dense)
    c_obs, t_obs = calib.observed(net)[c_ok], test.observed(net)[t_ok]
    c_bits, c_raw, c_folds = c_bits[c_ok], c_raw[c_ok], calib.folds[c_ok]
    t_bits, t_raw = t_bits[t_ok], t_raw[t_ok]
    cv_plain = bs.cv_log_likelihood(c_bits, c_obs, np.ones(len(c_bits), dtype=bool), c_folds).mean(axis=0)
    cv = {b.name: bs.cv_raw_log_likelihood(c_bits, c_raw, c_obs, c_folds, b).mean(axis=0) for b in BIN_CHOICES}
    best = max(BIN_CHOICES, key=lambda b: float(cv[b.name].mean()))
    plain = bs.fit_confusion(c_bits, c_obs)
    raw_best = bs.fit_raw_confusion(c_bits, c_raw, c_obs, best)
    # shape fitted on the calibration area, level set to the thesis' q (nothing of the test area used)
    plain_scale = bs.accuracy_scale(bs.confusion_p_one(plain, c_bits), c_bits, Q_FIXED)
    raw_scale = bs.accuracy_scale(bs.raw_p_one(raw_best, c_bits, c_raw, best), c_bits, Q_FIXED)
    models = {
        f"fixed q={Q_FIXED:g}": bs.fixed_q_p_one(t_bits, Q_FIXED),
        "per-bit confusion (calibration area)": bs.confusion_p_one(plain, t_bits),
        f"raw-conditioned, {bs.LEAD_BINS.name} (calibration area)":
            bs.raw_p_one(bs.fit_raw_confusion(c_bits, c_raw, c_obs, bs.LEAD_BINS), t_bits, t_raw, bs.LEAD_BINS),
        f"raw-conditioned, chosen bins: {best.name} (calibration area)": bs.raw_p_one(raw_best, t_bits, t_raw, best),
        f"per-bit confusion scaled to mean accuracy {Q_FIXED:g}":
            bs.scale_p_one(bs.confusion_p_one(plain, t_bits), plain_scale),
        f"raw-conditioned, chosen bins, scaled to mean accuracy {Q_FIXED:g}":
            bs.scale_p_one(bs.raw_p_one(raw_best, t_bits, t_raw, best), raw_scale),
    }
    test_ll = {name: bs.bernoulli_log_likelihood(p, t_obs).mean(axis=0) for name, p in models.items()}
    return {
        "net": net, "n_calibration": int(c_ok.sum()), "n_test": int(t_ok.sum()),
        "calibration_cv_log_likelihood": {"per-bit confusion": _r(cv_plain, 5),
                                          **{k: _r(v, 5) for k, v in cv.items()}},
        "chosen_bins": dataclasses.asdict(best),
        "test_log_likelihood": {k: {"per_bit": _r(v, 5), "mean": round(float(v.mean()), 5)}
                                for k, v in test_ll.items()},
        "plain_confusion_calibration": {"p_obs1_given_map0": _r(plain[0]), "p_obs1_given_map1": _r(plain[1])},
        "raw_table_calibration": {"bins": dataclasses.asdict(best), "p_obs1": np.round(raw_best, 4).tolist(),
                                  f"scale_to_q{Q_FIXED:g}": _r(raw_scale)},
        "bin_rates_calibration": bs.bin_rates(c_bits, c_raw, c_obs, best),
        "bin_rates_test": bs.bin_rates(t_bits, t_raw, t_obs, best),
    }


# ----------------------------------------------------------------------- the study
def validate(data: AreaData, cand: MapCandidate, radius: float) -> dict[str, Any]:
    """``validate-bsd`` of the area under ``cand`` (our bits at the panoramas versus the published ones)."""
    definition = cand.definition(MapDefinition().spacing_m, radius)  # validate-bsd samples at the panoramas
    osm = read_osm(data.osm, **definition.osm_options())
    rep = validate_bsd(data.area.folder, osm, radius=radius, n_examples=0, **definition.build_options())
    return {"n_locations": rep["n_locations"], "agreement": _r(rep["agreement"]),
            "all_bits_agreement": round(rep["all_bits_agreement"], 4), "confusion": rep["confusion"]}


def run_study(calib: AreaData, test: AreaData, candidates: list[MapCandidate], spacing: float = 2.0,
              radius: float = 30.0, cache: Path | None = None, progress: bool = True) -> dict[str, Any]:
    """Score every candidate on ``calib``, choose one, apply it and today's map to ``test`` (module docstring)."""
    check_no_leakage(calib, test)
    t0 = time.perf_counter()
    osm_log = logging.getLogger("maps.osm")
    level = osm_log.level
    osm_log.setLevel(logging.ERROR)  # the same dropped-geometry warning for every candidate; validate-bsd shows it
    try:
        scores = []
        for cand in tqdm(candidates, desc=f"candidates on {calib.area.name}", unit="map", disable=not progress):
            s = score_candidate(calib, build(calib, cand, spacing, radius, cache))
            scores.append(s)
        pick = choose(scores, candidates)
        chosen = candidates[pick]
        old_i = candidates.index(OLD) if OLD in candidates else None
        if old_i is None:
            candidates, scores = candidates + [OLD], scores + [score_candidate(calib, build(calib, OLD, spacing,
                                                                                             radius, cache))]
            old_i = len(candidates) - 1
        diff = scores[pick]["nets"][MAIN_NET]["_per_panorama"] - scores[old_i]["nets"][MAIN_NET]["_per_panorama"]
        per_area: dict[str, Any] = {}
        for role, data in (("calibration", calib), ("test", test)):
            # the CNN against the very labels it was trained to reproduce: the ceiling no map definition passes
            per_area[role] = {"area": data.area.name, "osm": str(data.osm), "n_used": int(data.inside.sum()),
                              "cnn_vs_published": {n: _r(bs.agreement(data.published, data.observed(n)))
                                                   for n in data.nets}}
            for tag, cand in (("old", OLD), ("chosen", chosen)):
                dense = build(data, cand, spacing, radius, cache)
                per_area[role][tag] = {**_public(score_candidate(data, dense)),
                                       "validate_bsd": validate(data, cand, radius),
                                       "n_states": dense.graph.n_states}
        likelihood = {tag: likelihood_comparison(calib, build(calib, cand, spacing, radius, cache), test,
                                                 build(test, cand, spacing, radius, cache))
                      for tag, cand in (("old", OLD), ("chosen", chosen))}
    finally:
        osm_log.setLevel(level)
    return {
        "criterion": CRITERION.format(tie=TIE_NATS), "main_net": MAIN_NET, "spacing_m": spacing, "radius_m": radius,
        "folds": {"n": int(len(np.unique(calib.folds))), "block_m": calib.fold_blocks_m},
        "edge_margin_note": "panoramas at least edge_margin_m inside the extract's box (roads are cut at the box)",
        "calibration_area": calib.area.name, "test_area": test.area.name,
        "candidates": [{**c.as_dict(), **_public(s)} for c, s in zip(candidates, scores)],
        "chosen": chosen.as_dict(), "old": OLD.as_dict(),
        "chosen_minus_old_calibration": {"cv_log_likelihood_mean": round(float(diff.mean()), 5),
                                         "standard_error_over_folds": round(bs.block_standard_error(diff, calib.folds),
                                                                            5)},
        "areas": per_area, "likelihood": likelihood, "bit_names": list(BSD_BIT_NAMES),
        "test_area_note": ("the test area's cv_log_likelihood and gain_over_marginal are held-out measures within "
                           "that area of how much the map bits tell about the CNN bits (a diagnostic, like a mutual "
                           "information); nothing fitted there is chosen or used"),
        "seconds": round(time.perf_counter() - t0, 1),
    }


def _public(score: dict[str, Any]) -> dict[str, Any]:
    """A score without its per-panorama arrays."""
    out = dict(score)
    out["nets"] = {n: {k: v for k, v in d.items() if not k.startswith("_")} for n, d in score["nets"].items()}
    return out


def _r(values: Any, digits: int = 4) -> list[float]:
    return [round(float(v), digits) for v in np.asarray(values, dtype=np.float64)]


# ------------------------------------------------------------------------- command
def build_parser() -> argparse.ArgumentParser:
    """Arguments of ``python -m evaluation.studies.bit_agreement``."""
    p = CommandParser(prog="python -m evaluation.studies.bit_agreement",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--calibrate-on", dest="calibrate", nargs=2, type=existing_path, metavar=("DATASET", "OSM"),
                   help="calibration area and its extract: every choice is made here (required)")
    p.add_argument("--calibrate", dest="calibrate", nargs=2, type=existing_path,
                   action=deprecated_alias("--calibrate-on"), help=argparse.SUPPRESS)
    p.add_argument("--test", nargs=2, type=existing_path, required=True, metavar=("DATASET", "OSM"),
                   help="test area and its extract: only reported")
    p.add_argument("--spacing", type=positive_float, default=2.0, help="dense map spacing in metres (default 2)")
    p.add_argument("--radius", type=positive_float, default=30.0, help="BSD radius in metres (default 30)")
    p.add_argument("--edge-margin", type=non_negative_float, default=30.0,
                   help="use panoramas at least this far inside the extract's box, metres (default 30)")
    p.add_argument("--nets", nargs="+", type=text, default=None, help="CNN nets to score (default: all the area has)")
    p.add_argument("--grid", default="full", choices=("full", "small"), help="candidate grid (default full)")
    p.add_argument("--cache-dir", type=cache_dir, default=None, help=f"dense-map cache (default {default_cache_dir()})")
    p.add_argument("--json", type=output_file, required=True, help="write the results here")
    p.add_argument("--plot", type=output_figure, help="write the figure here (PNG)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


@script("python -m evaluation.studies.bit_agreement")
def main(argv: Sequence[str] | None = None) -> int:
    """Run the study; exit code 2 with one line on bad input."""

    args = build_parser().parse_args(argv)
    if args.calibrate is None:
        raise DataError("--calibrate-on DATASET OSM: required (the area every choice is made on)")
    nets = args.nets
    if nets is not None and MAIN_NET not in nets:
        raise DataError(f"--nets {nets}: the criterion needs {MAIN_NET}")
    with OutputPlan() as plan:
        plan.declare_args(args)
        calib = load_area(*args.calibrate, edge_margin_m=args.edge_margin, nets=nets)
        test = load_area(*args.test, edge_margin_m=args.edge_margin, nets=calib.nets)
        cache = Path(args.cache_dir) if args.cache_dir else plan.cache(default_cache_dir(), "--cache-dir")
        result = run_study(calib, test, candidate_grid(args.grid), args.spacing, args.radius, cache,
                           progress=not args.quiet)
        result["edge_margin_m"] = args.edge_margin
        result["grid"] = args.grid
        write_json(args.json, result)
        if args.plot:
            from evaluation.studies.bit_agreement_plot import plot_bit_agreement

            plot_bit_agreement(result, args.plot)
    print_summary(result)
    return 0


def print_summary(r: dict[str, Any]) -> None:
    """The chosen definition and the headline numbers."""
    def pct(v: Sequence[float]) -> str:
        return " / ".join(f"{100 * x:.1f}" for x in v)

    print(f"criterion: {r['criterion']}")
    best = sorted(r["candidates"], key=lambda c: -c["nets"][MAIN_NET]["cv_log_likelihood_mean"])[:5]
    print(f"top candidates on {r['calibration_area']} (of {len(r['candidates'])}):")
    for c in best:
        n = c["nets"][MAIN_NET]
        print(f"  {c['label']:45s} LL {n['cv_log_likelihood_mean']:.4f}  agree {pct(n['agreement'])}")
    d = r["chosen_minus_old_calibration"]
    print(f"chosen: {r['chosen']['label']} (held-out LL {d['cv_log_likelihood_mean']:+.4f} ± "
          f"{d['standard_error_over_folds']:.4f} nats/bit over today's map on {r['calibration_area']})")
    for role in ("calibration", "test"):
        a = r["areas"][role]
        print(f"  {a['area']:14s} {MAIN_NET} against the published labels (no map): "
              f"{pct(a['cnn_vs_published'][MAIN_NET])}")
        for tag in ("old", "chosen"):
            s = a[tag]
            print(f"  {a['area']:14s} {tag:6s} {MAIN_NET} agree (F/R/B/L %) {pct(s['nets'][MAIN_NET]['agreement'])}; "
                  f"published {pct(s['published']['agreement'])}; validate-bsd {pct(s['validate_bsd']['agreement'])}")
    for tag in ("old", "chosen"):
        lk = r["likelihood"][tag]
        print(f"  log-likelihood per bit on {r['test_area']} ({tag} map, {lk['n_test']} panoramas):")
        for name, v in lk["test_log_likelihood"].items():
            print(f"    {v['mean']:.4f}  {name}")


if __name__ == "__main__":
    raise SystemExit(main())
