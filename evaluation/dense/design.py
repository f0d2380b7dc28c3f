"""The dense trial's design as data: what the filter assumes and which map it runs on, each field declared once.

* :class:`TrialDesign` — the filter's assumptions (the bits' observation model
  and where it is fitted, the motion, the filter's odometry and turn errors,
  the estimate) and the map definition (:class:`maps.definition.MapDefinition`).
  Every field is a :func:`maps.fields.setting`: its ``mapfilter trial`` flag,
  its check and its JSON entry come from that one declaration. A trial writes
  the block (``"design"`` in its JSON); ``trial --design FILE.json`` reads it
  back and reproduces the run, ``--set KEY=VALUE`` (``map.spacing_m=4``)
  changes one field and is recorded.
* :data:`CHOSEN` — the design chosen on the development area by
  :mod:`evaluation.studies.trial_design`, shipped as data
  (``evaluation/dense/chosen_design.json``); :data:`BEFORE` — the trial as it
  ran before that study.
* :class:`TrialSetup` — what is observed: the CNN source, the simulated
  sensors (odometry noise, turns, compass, heading change), the routes, the
  seed, the ORACLE switch (the command's everyday flags).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from maps.definition import MapDefinition
from maps.errors import DataError
from maps.fields import changed, check_settings, setting, settings_dict, settings_from_dict
from maps.turns import check_turn_mode, default_turn_threshold
from observation_models.base import ObservationModel

#: the bits' observation models a design may name, and what each is
BITS_MODELS: dict[str, str] = {
    "q": "every bit right with probability q (the thesis' model)",
    "confusion": "per-bit 2x2 confusion fitted on the calibration area",
    "confusion-scaled": "per-bit confusion fitted on the calibration area, each bit's mean accuracy set to q",
    "raw": "per-bit confusion conditioned on the raw map measurement (junction distance, free-ray run) fitted on "
           "the calibration area",
    "raw-scaled": "raw-conditioned confusion fitted on the calibration area, each bit's mean accuracy set to q",
    "joint": "16x16 confusion of the 4-bit pattern (correlated bit errors) fitted on the calibration area",
    "joint-scaled": "16x16 pattern confusion fitted on the calibration area, shrunk to mean bit accuracy q",
}
METHODS = ("bayes", "particle")
CHOSEN_FILE = "chosen_design.json"


def _unit(v: float) -> bool:
    return 0.0 <= v < 1.0


@dataclass(frozen=True)
class TrialDesign:
    """What the filter assumes, and the map it runs on (every field a ``mapfilter trial`` flag; see the module).

    Attributes
    ----------
    bits
        The bits' observation model, one of :data:`BITS_MODELS`.
    q
        Accuracy of ``bits="q"``, and the mean accuracy the ``*-scaled`` models are set to.
    temperature
        Power of the bits' likelihood (1: as modelled; < 1 discounts correlated errors).
    uninformative
        Weight of an uninformative component mixed into the bits' likelihood (a panorama off the map).
    junction_area_m
        Radius of a junction's area, in which the walker turns from any state to any state of another road
        (:class:`mapfilter.odometry.OdometryMotion`; 0: turns only at the road node).
    jump_probability
        Per step, the mass spread over the whole map (re-localisation after a lost track).
    odometry_sigma_rel, odometry_sigma_min_m
        The filter's odometry error (relative, floor in metres); the simulated sensor's is a setup field.
    turn_eps
        The filter's probability that an observed turn code is wrong.
    heading_change_turn_eps
        The same beside a heading-change sensor (None: ``turn_eps``). The turn code and the heading change are
        read off the same headings, so with both the fit weighs them together: a product of the two counts
        what they share twice (:mod:`evaluation.dense.fit`).
    heading_change_outlier
        Weight of the uniform component of the filter's heading-change model (a change the map does not explain).
    compass_outlier
        Weight of the uniform component of the filter's compass model (a heading no road explains: off the map,
        across a square, a magnetic disturbance).
    compass_map_deg, heading_change_map_deg
        The map's own heading error against a compass / a heading-change sensor (a state's heading is its
        road's, not the walker's): the filter's σ is the sensor's and this added in quadrature. A fit on the
        development area sets them (:mod:`evaluation.dense.fit`).
    mode_radius_m
        The estimate: the posterior mean of the states within this radius of the most probable one.
    error_runs
        Add :class:`observation_models.bit_errors.BitErrorRunModel` (fitted on the calibration area): the
        bits' errors as a per-bit Markov chain, a correction per move to the independent bits' model.
    error_runs_exponent
        Power of that correction's likelihood (fitted through the filter beside the bits' temperature).
    map
        The dense map's definition (spacing, radius, roads, junctions, bits).
    """

    bits: str = setting("joint-scaled", "--bits", "observation model of the bits", choices=tuple(BITS_MODELS))
    q: float = setting(0.75, "--q", "accuracy of --bits q, and the mean accuracy the *-scaled models are set to",
                       check=lambda v: 0.5 < v < 1.0, expected="an accuracy in (0.5, 1)")
    temperature: float = setting(1.0, "--temperature", "power of the bits' likelihood",
                                 check=lambda v: 0.0 < v <= 1.0, expected="a power in (0, 1]")
    uninformative: float = setting(0.0, "--uninformative",
                                   "weight of an uninformative component in the bits' likelihood (off-map panoramas)",
                                   check=_unit, expected="a weight in [0, 1)")
    junction_area_m: float = setting(3.0, "--junction-area",
                                     "radius of a junction's area in which the walker may turn (0: only at the road "
                                     "node)", check=lambda v: v >= 0, expected="a radius >= 0 m", metavar="M")
    jump_probability: float = setting(1e-3, "--jump", "per-step probability of a jump anywhere on the map",
                                      check=_unit, expected="a probability in [0, 1)", metavar="P")
    odometry_sigma_rel: float = setting(0.15, "--filter-odometry-rel",
                                        "the filter's odometry error, relative to the distance",
                                        check=lambda v: v >= 0, expected="a relative error >= 0")
    odometry_sigma_min_m: float = setting(2.0, "--filter-odometry-min", "the filter's odometry error floor, metres",
                                          check=lambda v: v > 0, expected="a distance > 0 m")
    turn_eps: float = setting(0.15, "--turn-eps", "the filter's turn-code error rate",
                              check=_unit, expected="an error rate in [0, 1)")
    heading_change_turn_eps: float | None = setting(
        None, "--heading-change-turn-eps", "the filter's turn-code error rate beside a heading-change sensor "
        "(fitted with it; default: --turn-eps)", check=_unit, expected="an error rate in [0, 1)")
    heading_change_outlier: float = setting(0.05, "--heading-change-outlier",
                                            "weight of the uniform component of the filter's heading-change model",
                                            check=_unit, expected="a weight in [0, 1)", metavar="W")
    compass_outlier: float = setting(0.0, "--compass-outlier",
                                     "weight of the uniform component of the filter's compass model",
                                     check=_unit, expected="a weight in [0, 1)", metavar="W")
    compass_map_deg: float = setting(0.0, "--compass-map-error",
                                     "the map's heading error against a compass, degrees: added in quadrature to "
                                     "the sensor's --compass in the filter", check=lambda v: v >= 0,
                                     expected="degrees >= 0", metavar="DEG")
    heading_change_map_deg: float = setting(0.0, "--heading-change-map-error",
                                            "the map's heading-change error, degrees: added in quadrature to the "
                                            "sensor's --heading-change in the filter", check=lambda v: v >= 0,
                                            expected="degrees >= 0", metavar="DEG")
    mode_radius_m: float = setting(10.0, "--mode-radius", "the estimate: mean of the best mode within this radius",
                                   check=lambda v: v >= 0, expected="a radius >= 0 m", metavar="M")
    error_runs: bool = setting(False, "--error-runs",
                               "model the bits' errors as a per-bit Markov chain fitted on --calibrate-on")
    error_runs_exponent: float = setting(1.0, "--error-runs-exponent",
                                         "power of the --error-runs correction's likelihood",
                                         check=lambda v: 0.0 < v <= 1.0, expected="a power in (0, 1]")
    map: MapDefinition = setting(MapDefinition(spacing_m=2.0), "--map", "the dense map's definition")

    def compass_sigma(self, sensor_deg: float) -> float:
        """The filter's compass σ for a sensor of ``sensor_deg``: the map's heading error added in quadrature."""
        return float(np.hypot(sensor_deg, self.compass_map_deg))

    def turn_eps_for(self, heading_change: bool) -> float:
        """The filter's turn-code error rate, beside a heading-change sensor or not."""
        if heading_change and self.heading_change_turn_eps is not None:
            return float(self.heading_change_turn_eps)
        return float(self.turn_eps)

    def heading_change_sigma(self, sensor_deg: float) -> float:
        """The filter's heading-change σ for a sensor of ``sensor_deg`` (the map's error added in quadrature)."""
        return float(np.hypot(sensor_deg, self.heading_change_map_deg))

    def check(self) -> TrialDesign:
        """Raise :class:`DataError` (naming the flag) on a value the filter cannot use; return ``self``."""
        check_settings(self)
        return self

    @property
    def needs_calibration(self) -> bool:
        """True when the bits' model is fitted (on a calibration area)."""
        return self.bits != "q"

    def as_dict(self) -> dict[str, Any]:
        """The JSON form (the ``"design"`` block of a trial's JSON)."""
        return settings_dict(self)

    def changes_from(self, other: TrialDesign) -> dict[str, Any]:
        """The top-level fields that differ from ``other``: {field: value here}."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if getattr(self, f.name) != getattr(other, f.name)}

    def differences(self, other: TrialDesign) -> dict[str, Any]:
        """{dotted key: value here} for every setting that differs from ``other`` (``map.spacing_m`` too)."""
        return changed(self, other)

    @classmethod
    def from_dict(cls, block: dict[str, Any], origin: str) -> TrialDesign:
        """A design from its JSON form; every key checked (unknown keys, types, ranges), naming ``origin``."""
        return settings_from_dict(cls, block, origin)

    @classmethod
    def from_file(cls, path: str | Path, option: str = "--design") -> TrialDesign:
        """The design of a JSON file: a trial's output (its ``"design"`` block) or the block alone (given as ``option``).

        Raises
        ------
        DataError
            Naming the file: unreadable, not JSON, not a design, or a field that its check refuses.
        """
        try:
            content = json.loads(Path(path).read_text())
        except (OSError, UnicodeDecodeError) as exc:
            raise DataError(f"{option} {path}: cannot be read ({exc})") from exc
        except json.JSONDecodeError as exc:
            raise DataError(f"{option} {path}: not JSON ({exc.msg} at line {exc.lineno})") from exc
        except (RecursionError, ValueError) as exc:  # nested too deeply, an integer of more than 4300 digits
            raise DataError(f"{option} {path}: not JSON this parser can read ({type(exc).__name__})") from None
        if not isinstance(content, dict):
            raise DataError(f"{option} {path}: expected a JSON object (a trial's JSON or its design block)")
        block = content.get("design", content)
        if not isinstance(block, dict):
            raise DataError(f"{option} {path}: \"design\" is not an object")
        return cls.from_dict(block, f"{option} {path}")


def _load_chosen() -> tuple[TrialDesign, str]:
    path = resources.files("evaluation.dense") / CHOSEN_FILE
    try:
        content = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:  # a broken install, not bad input
        raise DataError(f"the shipped design {path} cannot be read ({exc}); reinstall mapfilter") from exc
    return TrialDesign.from_dict(content["design"], f"shipped design {CHOSEN_FILE}"), str(content["chosen_on"])


#: the design chosen on the development area (unionsquare5k inside the midtown extract, bits calibrated on
#: wallstreet5k) by evaluation.studies.trial_design; see docs/trials.md
CHOSEN, CHOSEN_ON = _load_chosen()
#: the trial as it ran before the design study (q = 0.75, turns only at road nodes, eps 0.05, nothing fitted)
BEFORE = dataclasses.replace(CHOSEN, bits="q", junction_area_m=0.0, turn_eps=0.05, heading_change_turn_eps=None,
                             heading_change_outlier=0.0, compass_outlier=0.0,
                             temperature=1.0, odometry_sigma_rel=0.15, compass_map_deg=0.0, heading_change_map_deg=0.0)


#: the StreetLearn areas the chosen design was developed and tested on (its record names them)
STREETLEARN_AREAS = ("unionsquare5k", "wallstreet5k")
#: what the trial says of the chosen design on any other area (a user's recording, another city)
CHOSEN_ELSEWHERE = "design chosen on the StreetLearn development area; see docs/trials.md"


def design_origin(design: TrialDesign, source: str | None = None, area: str | None = None) -> str:
    """Where ``design`` comes from, in words: the chosen design, or what differs from it.

    ``area`` is the evaluated StreetLearn area's name (None: a recording or
    another area): on the StreetLearn development and test areas the chosen
    design's record (which names them) is given, elsewhere
    :data:`CHOSEN_ELSEWHERE`, since those names mean nothing there.
    """
    if design == CHOSEN:
        origin = CHOSEN_ON if area in STREETLEARN_AREAS else CHOSEN_ELSEWHERE
        return origin if source is None else f"{origin}; read from {source}"
    where = "" if source is None else f" (read from {source})"
    return f"user-modified{where}: differs from the chosen design in {design.differences(CHOSEN)}"


@dataclass(frozen=True)
class TrialSetup:
    """What is observed (the simulated sensors are what a user's devices would measure).

    ``oracle_bits`` swaps the CNN bits for our map's bits at the matched states
    (an ORACLE); ``bbox`` fixes the dense map's extent (W, S, E, N) instead of
    the panoramas' or the GPS fixes' extent with a margin; ``max_distance_m``
    bounds the motion's reach (the longest move between two observations;
    None: the longest measured step decides) and a longer measured step is
    refused.
    """

    observations: str = "bsd:resnet18"
    turns: str = "lr"
    turn_threshold_deg: float | None = None
    odometry_noise: float = 0.1
    compass_deg: float | None = None
    heading_change_deg: float | None = None
    oracle_bits: bool = False
    n_routes: int | None = None
    seed: int = 0
    user_observation_models: tuple[ObservationModel, ...] = ()
    user_transition_models: tuple[Any, ...] = ()
    bbox: tuple[float, float, float, float] | None = None
    max_distance_m: float | None = None

    @property
    def threshold(self) -> float:
        """The turn threshold in degrees (the mode's default when not given)."""
        return default_turn_threshold(self.turns, True) if self.turn_threshold_deg is None else self.turn_threshold_deg

    def check(self) -> None:
        if self.n_routes is not None and self.n_routes < 1:
            raise DataError(f"--routes {self.n_routes}: expected a positive number")
        if not (np.isfinite(self.odometry_noise) and self.odometry_noise >= 0):
            raise DataError(f"--odometry-noise {self.odometry_noise}: expected a non-negative relative noise")
        for flag, v in (("--compass", self.compass_deg), ("--heading-change", self.heading_change_deg)):
            if v is not None and not (np.isfinite(v) and v > 0):
                raise DataError(f"{flag} {v}: expected a noise level in degrees > 0")
        if self.max_distance_m is not None and not (np.isfinite(self.max_distance_m) and self.max_distance_m > 0):
            raise DataError(f"--max-distance {self.max_distance_m}: expected a distance > 0 metres")
        check_turn_mode(self.turns)


def map_record(design: TrialDesign) -> dict[str, Any]:
    """The payload's ``map_definition`` block: the definition, and who chose it."""
    m = design.map
    plain = MapDefinition(spacing_m=m.spacing_m, radius_m=m.radius_m, two_way=m.two_way)
    return {"spacing_m": m.spacing_m, "radius_m": m.radius_m, "two_way": m.two_way,
            "options": changed(m, plain),  # what differs from the thesis' definition
            "chosen_by": ("evaluation.studies.bit_agreement on unionsquare5k (the chosen design's map)"
                          if m == CHOSEN.map else "given by the user")}
