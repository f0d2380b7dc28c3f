"""Calibrations that ship with the project, and the rule that they never leak.

The observation models of the six StreetLearn CNNs (``bsd:<net>``: a per-bit
confusion, plain and conditioned on the raw map measurement) and the scales
of the learned embeddings (``es:`` / ``mes:``) are fitted on the benchmark
areas and shipped as package data (``observation_models/calibrations/
streetlearn.json``): one fit per area, and one pooled over all of them. Every
fit records which panoramas it saw.

On an area to evaluate, the fit used is one that saw none of that area's
panoramas (:mod:`evaluation.calibration.leakage`): on a benchmark area,
the other area's fit; on any other area, the pooled fit. Commands print and
record which fit was used and where it was fitted. A calibration area given
explicitly (``--calibrate-on``) that shares panoramas with the evaluated area
is refused.

Regenerate the file with::

    python -m evaluation.calibration ../shared/data/streetlearn/unionsquare5k ../shared/data/streetlearn/wallstreet5k
"""

from __future__ import annotations

import argparse
import functools
import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.calibration.leakage import leaks, refuse_leakage
from evaluation.exits import script
from maps.atomic import atomic_open
from maps.errors import DataError
from maps.streetlearn import StreetLearnArea
from observation_models.bsd import ConfusionBSDModel, RawConfusionBSDModel
from observation_models.embedding import EmbeddingModel

FORMAT = "mapfilter-streetlearn-calibration/1"
SHIPPED = "streetlearn.json"


@dataclass(frozen=True)
class Calibration:
    """One fit: where it was fitted, and per source its parameters."""

    name: str
    areas: tuple[str, ...]
    fingerprints: tuple[dict[str, Any], ...]
    bsd: dict[str, dict[str, Any]]
    embedding_scale: dict[str, float]
    origin: str

    def leaks_into(self, area: StreetLearnArea) -> bool:
        """True when this fit saw any panorama of ``area``."""
        return any(leaks(area, fp) for fp in self.fingerprints)

    def raw_confusion(self, source: str) -> RawConfusionBSDModel:
        return RawConfusionBSDModel(np.asarray(self._bsd(source)["raw_p1"]))

    def confusion(self, source: str) -> ConfusionBSDModel:
        entry = self._bsd(source)
        return ConfusionBSDModel(np.asarray(entry["tpr"]), np.asarray(entry["tnr"]))

    def _bsd(self, source: str) -> dict[str, Any]:
        net = source.partition(":")[2]
        if net not in self.bsd:
            raise DataError(f"calibration {self.name!r} ({self.origin}) has no fit for {source!r}; "
                            f"it has bsd:{', bsd:'.join(sorted(self.bsd))}")
        return self.bsd[net]

    def describe(self) -> str:
        return f"{self.name} (fitted on {', '.join(self.areas)}; {self.origin})"


def fit_area_calibration(areas: list[StreetLearnArea], name: str) -> dict[str, Any]:
    """One fit (as stored) on the given areas pooled: every BSD network and embedding they all provide."""
    nets = sorted(set.intersection(*(set(a.bsd_networks()) for a in areas)))
    bsd = {}
    for net in nets:
        pairs = [(a.graph, a.observations(f"bsd:{net}").query) for a in areas]
        raw = RawConfusionBSDModel.fit_pooled(pairs)
        plain = ConfusionBSDModel.fit(np.concatenate([g.bsd for g, _ in pairs]),
                                      np.concatenate([q for _, q in pairs]))
        bsd[net] = {"raw_p1": np.round(raw.p1, 6).tolist(), "tpr": np.round(plain.tpr, 6).tolist(),
                    "tnr": np.round(plain.tnr, 6).tolist()}
    scales = {}
    emb = sorted(set.intersection(*({s for s in a.sources() if not s.startswith("bsd:")} for a in areas)))
    for source in emb:
        tables = [a.observations(source) for a in areas]
        query = np.concatenate([t.query for t in tables])
        values = np.concatenate([t.map_values for t in tables])  # type: ignore[misc]
        scales[source] = round(EmbeddingModel.fit_scale(query, values), 8)
    return {"name": name, "areas": [a.name for a in areas], "bsd": bsd, "embedding_scale": scales}


def fit_calibrations(folders: list[str | Path]) -> dict[str, Any]:
    """The shipped file's content: one fit per area and one pooled over all, with every area's fingerprint."""
    areas = [StreetLearnArea(f) for f in folders]
    if len({a.name for a in areas}) != len(areas):
        raise DataError("calibration: give each area once")
    fits = [fit_area_calibration([a], a.name) for a in areas]
    if len(areas) > 1:
        fits.append(fit_area_calibration(areas, "all"))
    return {"format": FORMAT, "fingerprints": {a.name: a.fingerprint() for a in areas}, "fits": fits,
            "how": "python -m evaluation.calibration " + " ".join(a.name for a in areas)}


def parse_calibrations(content: dict[str, Any], origin: str) -> list[Calibration]:
    if content.get("format") != FORMAT:
        raise DataError(f"{origin}: not a calibration file (format {content.get('format')!r}, expected {FORMAT!r})")
    prints = content["fingerprints"]
    return [Calibration(name=f["name"], areas=tuple(f["areas"]), fingerprints=tuple(prints[a] for a in f["areas"]),
                        bsd=f["bsd"], embedding_scale=f["embedding_scale"], origin=origin) for f in content["fits"]]


@functools.lru_cache(maxsize=1)
def shipped_calibrations() -> tuple[Calibration, ...]:
    """The fits shipped with the package."""
    path = resources.files("observation_models") / "calibrations" / SHIPPED
    try:
        content = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"the shipped calibration {path} cannot be read ({exc}); reinstall mapfilter") from exc
    return tuple(parse_calibrations(content, f"shipped with mapfilter ({SHIPPED})"))


def choose_calibration(area: StreetLearnArea, source: str) -> Calibration:
    """The shipped fit to use on ``area`` for ``source``: one that saw none of its panoramas, the widest first."""
    usable = [c for c in shipped_calibrations() if not c.leaks_into(area)]
    kind = source.partition(":")[0]
    usable = [c for c in usable if (source.partition(":")[2] in c.bsd if kind == "bsd" else source in c.embedding_scale)]
    if not usable:
        raise DataError(f"no shipped calibration of {source!r} leaves out the panoramas of {area.name}: "
                        "give --calibrate-on with another area, or --q")
    return max(usable, key=lambda c: (len(c.areas), c.name))


def calibration_on(folder: str | Path, evaluated: StreetLearnArea) -> Calibration:
    """A fit on an explicitly given area, refused when it shares panoramas with the evaluated area."""
    other = StreetLearnArea(folder)
    refuse_leakage(evaluated, other, "--calibrate-on")
    fit = fit_area_calibration([other], other.name)
    return Calibration(name=fit["name"], areas=tuple(fit["areas"]), fingerprints=(other.fingerprint(),),
                       bsd=fit["bsd"], embedding_scale=fit["embedding_scale"], origin=f"fitted on {other.folder}")


@script("python -m evaluation.calibration")
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Fit the shipped StreetLearn calibrations (one per area + pooled).")
    p.add_argument("areas", nargs="+", help="StreetLearn area folders")
    p.add_argument("--out", default=str(Path(__file__).resolve().parents[2] / "observation_models" / "calibrations"
                                        / SHIPPED))
    args = p.parse_args(argv)
    content = fit_calibrations(args.areas)
    with atomic_open(args.out) as fh:  # compact: the fingerprints are long lists of integers
        json.dump(content, fh, separators=(",", ":"))
    print(f"wrote {len(content['fits'])} fits ({', '.join(f['name'] for f in content['fits'])}) to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
