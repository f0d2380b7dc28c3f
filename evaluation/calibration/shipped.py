"""Calibrations of the StreetLearn sources: the fits that ship, calibration files, and how a fit is chosen.

A fit holds, for one calibration area (or several pooled):

* the *counted* models: per BSD network the per-bit confusion, plain and
  conditioned on the raw map measurement; per embedding the mean distance
  between a panorama and its own tile (a starting scale) and whether the
  kernel reads distances relative to the panorama's nearest tile
  (``embedding_distance``; absent: absolute, as every file before it);
* the fits *through the filter* (:mod:`evaluation.calibration.streetlearn_fit`):
  per source its free parameters (the BSD temperature, the embedding's
  distance scale), per shipped combination the joint exponents of its
  sources, and the turn sensor's error rate, each maximising the log score
  of the true state at every step on the area's published test routes, with
  the filter ``evaluate --method bayes`` runs; each with its score and
  whether it converged.

Every fit records which panoramas it saw. On an area to evaluate, the fit
used is one that saw none of them (:mod:`evaluation.calibration.leakage`):
on a benchmark area, the other area's; on any other area, the pooled fit.
Commands print and record which fit was used and where it was fitted.

Files: format ``mapfilter-streetlearn-calibration/2`` (``/1``, the counted
models alone, is still read: its sources get no fit through the filter, and
say so). The shipped one is ``observation_models/calibrations/streetlearn.json``;
``python -m evaluation.calibration streetlearn AREA...`` regenerates it and
``python -m evaluation.calibration fit --dataset AREA ...`` writes one that
``evaluate --calibration-file`` takes.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.calibration.leakage import leaks
from maps.errors import DataError
from maps.streetlearn import StreetLearnArea
from observation_models.bsd import ConfusionBSDModel, RawConfusionBSDModel

FORMAT = "mapfilter-streetlearn-calibration/2"
FORMAT_V1 = "mapfilter-streetlearn-calibration/1"
SHIPPED = "streetlearn.json"
#: an embedding kernel's distance: as measured, or relative to the query's nearest tile
DISTANCES = ("absolute", "relative")
#: the shipped fits' kernel: as measured (the relative kernel's scale transfers between areas, but it ranks a
#: little worse: docs/calibration.md, "Embedding distances relative to the nearest tile")
EMBEDDING_DISTANCE = "absolute"


def joint_key(sources: list[str] | tuple[str, ...]) -> str:
    """The name a joint fit of several sources is stored under: the sources sorted, joined by ``+``."""
    return "+".join(sorted(sources))


@dataclass(frozen=True)
class Calibration:
    """One fit: where it was fitted, its counted models and its fits through the filter.

    Attributes
    ----------
    through_filter
        ``{"setup": ..., "turns": {"parameters": ..., "fit": ...}, "sources": {source: {"parameters": ...,
        "fit": ...}}, "joint": {joint_key: {"spec", "exponents": {source: w}, "fit": ...}}}``; empty for a
        counted-only (format 1) fit.
    """

    name: str
    areas: tuple[str, ...]
    fingerprints: tuple[dict[str, Any], ...]
    bsd: dict[str, dict[str, Any]]
    embedding_scale: dict[str, float]
    origin: str
    through_filter: dict[str, Any] = field(default_factory=dict)
    #: per embedding source its kernel's distance, ``"absolute"`` or ``"relative"`` (to the query's nearest
    #: tile); a source absent (every file before the relative kernel) is absolute
    embedding_distance: dict[str, str] = field(default_factory=dict)

    def leaks_into(self, area: StreetLearnArea) -> bool:
        """True when this fit saw any panorama of ``area``."""
        return any(leaks(area, fp) for fp in self.fingerprints)

    def raw_confusion(self, source: str) -> RawConfusionBSDModel:
        return RawConfusionBSDModel(np.asarray(self._bsd(source)["raw_p1"]))

    def confusion(self, source: str) -> ConfusionBSDModel:
        entry = self._bsd(source)
        return ConfusionBSDModel(np.asarray(entry["tpr"]), np.asarray(entry["tnr"]))

    def relative_embedding(self, source: str) -> bool:
        """Whether this fit's scale of embedding ``source`` is of distances relative to the nearest tile."""
        return self.embedding_distance.get(source, "absolute") == "relative"

    def has(self, source: str) -> bool:
        """Whether this fit holds a counted model of ``source``."""
        kind, _, name = source.partition(":")
        return name in self.bsd if kind == "bsd" else source in self.embedding_scale

    def _bsd(self, source: str) -> dict[str, Any]:
        net = source.partition(":")[2]
        if net not in self.bsd:
            raise DataError(f"calibration {self.name!r} ({self.origin}) has no fit for {source!r}; "
                            f"it has bsd:{', bsd:'.join(sorted(self.bsd))}")
        return self.bsd[net]

    def source_fit(self, source: str) -> dict[str, Any] | None:
        """The fit through the filter of one source (``parameters``, ``fit``), or None."""
        return self.through_filter.get("sources", {}).get(source)

    def joint_fit(self, sources: list[str]) -> dict[str, Any] | None:
        """The joint fit (``exponents`` by source) of a combination of sources, or None."""
        return self.through_filter.get("joint", {}).get(joint_key(sources))

    def turn_fit(self) -> dict[str, Any] | None:
        """The turn sensor's fit (``parameters``: ``eps``), or None."""
        return self.through_filter.get("turns")

    def where(self, *path: str) -> str:
        """How a message names an entry of this fit: the file and the path to it."""
        return f"{self.origin}: fits[{self.name}]" + "".join(f".{p}" for p in path)

    def describe(self) -> str:
        return f"{self.name} (fitted on {', '.join(self.areas)}; {self.origin})"


def _finite_numbers(value: Any, where: str) -> None:
    """Every number in ``value`` (nested dicts and lists) finite, else a DataError naming where."""
    if isinstance(value, dict):
        for k, v in value.items():
            _finite_numbers(v, f"{where}.{k}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _finite_numbers(v, f"{where}[{i}]")
    elif isinstance(value, bool) or value is None or isinstance(value, str):
        return
    elif isinstance(value, (int, float)):
        if not math.isfinite(value):
            raise DataError(f"{where} = {value!r}: expected a finite number")
    else:
        raise DataError(f"{where}: expected numbers, got {type(value).__name__}")


def _check_through_filter(tf: Any, where: str) -> dict[str, Any]:
    if not isinstance(tf, dict):
        raise DataError(f"{where}: expected an object")
    for key in ("sources", "joint"):
        if not isinstance(tf.get(key, {}), dict):
            raise DataError(f"{where}.{key}: expected an object")
    for source, entry in tf.get("sources", {}).items():
        if not isinstance(entry, dict) or not isinstance(entry.get("parameters"), dict):
            raise DataError(f"{where}.sources.{source}.parameters: expected an object of parameter values")
        _finite_numbers(entry["parameters"], f"{where}.sources.{source}.parameters")
    for key, entry in tf.get("joint", {}).items():
        if not isinstance(entry, dict) or not isinstance(entry.get("exponents"), dict):
            raise DataError(f"{where}.joint.{key}.exponents: expected an object of exponents by source")
        if sorted(entry["exponents"]) != sorted(key.split("+")):
            raise DataError(f"{where}.joint.{key}.exponents: expected one exponent per source of {key}, got "
                            f"{sorted(entry['exponents'])}")
        _finite_numbers(entry["exponents"], f"{where}.joint.{key}.exponents")
    if "turns" in tf:
        if not isinstance(tf["turns"], dict) or not isinstance(tf["turns"].get("parameters"), dict):
            raise DataError(f"{where}.turns.parameters: expected an object of parameter values")
        _finite_numbers(tf["turns"]["parameters"], f"{where}.turns.parameters")
    return tf


def parse_calibrations(content: Any, origin: str) -> list[Calibration]:
    """The fits of a calibration file's content; a DataError naming ``origin`` and the field when malformed.

    Parameter values are checked to be finite numbers here; their ranges and
    names are checked against the models when the models are built.
    """
    if not isinstance(content, dict) or content.get("format") not in (FORMAT, FORMAT_V1):
        got = content.get("format") if isinstance(content, dict) else type(content).__name__
        raise DataError(f"{origin}: not a calibration file (format {got!r}, expected {FORMAT!r})")
    prints, fits = content.get("fingerprints"), content.get("fits")
    if not isinstance(prints, dict) or not isinstance(fits, list) or not fits:
        raise DataError(f"{origin}: expected 'fingerprints' (an object) and 'fits' (a list of fits)")
    out = []
    for i, f in enumerate(fits):
        where = f"{origin}: fits[{i}]"
        if not isinstance(f, dict) or not {"name", "areas", "bsd", "embedding_scale"} <= set(f):
            raise DataError(f"{where}: expected name, areas, bsd and embedding_scale")
        missing = [a for a in f["areas"] if a not in prints]
        if missing:
            raise DataError(f"{where}: no fingerprint of area(s) {missing}: which panoramas it saw is unknown")
        _finite_numbers(f["embedding_scale"], f"{origin}: fits[{f['name']}].embedding_scale")
        for net, entry in f["bsd"].items():
            _finite_numbers(entry, f"{origin}: fits[{f['name']}].bsd.{net}")
        tf = _check_through_filter(f.get("through_filter", {}), f"{origin}: fits[{f['name']}].through_filter")
        distance = f.get("embedding_distance", {})
        if not isinstance(distance, dict) or any(v not in DISTANCES for v in distance.values()):
            raise DataError(f"{origin}: fits[{f['name']}].embedding_distance: expected an object of "
                            f"{' or '.join(map(repr, DISTANCES))} by source, got {distance!r}")
        out.append(Calibration(name=f["name"], areas=tuple(f["areas"]),
                               fingerprints=tuple(prints[a] for a in f["areas"]), bsd=f["bsd"],
                               embedding_scale=f["embedding_scale"], origin=origin, through_filter=tf,
                               embedding_distance=dict(distance)))
    return out


def read_calibrations(path: str | Path) -> list[Calibration]:
    """The fits of a calibration file (``evaluate --calibration-file``)."""
    path = Path(path)
    try:
        content = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: not a readable calibration file ({exc})") from exc
    return parse_calibrations(content, str(path))


@functools.lru_cache(maxsize=1)
def shipped_calibrations() -> tuple[Calibration, ...]:
    """The fits shipped with the package."""
    path = resources.files("observation_models") / "calibrations" / SHIPPED
    try:
        content = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"the shipped calibration {path} cannot be read ({exc}); reinstall mapfilter") from exc
    return tuple(parse_calibrations(content, f"shipped with mapfilter ({SHIPPED})"))


def choose_calibration(area: StreetLearnArea, source: str, calibrations: tuple[Calibration, ...] | list[Calibration]
                       | None = None) -> Calibration:
    """The fit to use on ``area`` for ``source``: one that saw none of its panoramas, the widest first.

    ``calibrations``: the fits of a calibration file (default: the shipped ones).
    """
    given = calibrations is not None
    pool = list(calibrations) if given else list(shipped_calibrations())
    usable = [c for c in pool if not c.leaks_into(area) and c.has(source)]
    if not usable:
        origin = pool[0].origin if pool else "the calibration file"
        what = "in " + origin if given else "shipped"
        raise DataError(f"no calibration of {source!r} {what} leaves out the panoramas of {area.name}: "
                        "give --calibrate-on with another area, or --q")
    return max(usable, key=lambda c: (len(c.areas), c.name))
