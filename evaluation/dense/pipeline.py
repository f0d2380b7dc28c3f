"""The dense-map trial as a function of its design: inputs prepared once, then any filter design run on them.

``mapfilter trial`` and the design study (:mod:`evaluation.studies.trial_design`)
share this code, so a design measured by the study is exactly what the
command runs.

* :class:`TrialSetup` — what is observed and on which map: the CNN source,
  the map definition, the simulated sensors (odometry noise, turns, compass,
  heading change), the routes, the ORACLE switch;
* :func:`prepare` — builds (or loads) the dense map, the routes with their
  simulated sensors, and the labelled CNN bits of the *calibration* area
  (never the test area: :func:`evaluation.calibration.leakage.refuse_leakage` refuses it);
* :class:`TrialDesign` — what the filter assumes: the bits' observation model
  and where it was fitted, the motion (junction areas, jump), the filter's
  odometry and turn errors, the estimate;
* :func:`bits_model` — the bits' model of a design, fitted on the calibration area;
* :func:`run_trial` — one design through the histogram or the particle filter,
  scored (:func:`evaluation.dense.trial.score`).

:data:`CHOSEN` is the design the study chose on unionsquare5k (midtown
extract, calibrated on wallstreet5k); :data:`BEFORE` is the trial as it ran
before the study.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.calibration.leakage import refuse_leakage
from evaluation.dense.inputs import (
    CALIBRATED_MAP_OPTIONS,
    DenseMap,
    TrialRoutes,
    dense_map,
    matched_states,
    oracle_bits,
    streetlearn_sequences,
)
from evaluation.dense.trial import TrialRun, TrialSequence, odometry_reach, score, score_estimates, smooth_run
from evaluation.routes.evaluate import default_turn_threshold
from mapfilter import HistogramFilter, OdometryMotion, ParticleFilter
from maps.errors import DataError
from maps.location_graph import LocationGraph
from maps.streetlearn import StreetLearnArea
from observation_models.base import ObservationModel, Tempered
from observation_models.bit_errors import BitErrorRunModel, pair_codes
from observation_models.bsd import BSDModel, ConfusionBSDModel, JointBSDModel, RawConfusionBSDModel
from observation_models.example_compass import Compass
from observation_models.fused import MixtureModel
from observation_models.heading_change import HeadingChangeModel
from observation_models.odometry import OdometryModel
from observation_models.turns import TurnModel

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


@dataclass(frozen=True)
class TrialDesign:
    """What the filter assumes (every field is a ``mapfilter trial`` flag).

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
    heading_change_outlier
        Weight of the uniform component of the filter's heading-change model (a change the map does not explain).
    mode_radius_m
        The estimate: the posterior mean of the states within this radius of the most probable one.
    error_runs
        Add :class:`observation_models.bit_errors.BitErrorRunModel` (fitted on the calibration area): the
        bits' errors as a per-bit Markov chain, a correction per move to the independent bits' model.
    """

    bits: str = "joint-scaled"
    q: float = 0.75
    temperature: float = 1.0
    uninformative: float = 0.0
    junction_area_m: float = 3.0
    jump_probability: float = 1e-3
    odometry_sigma_rel: float = 0.15
    odometry_sigma_min_m: float = 2.0
    turn_eps: float = 0.15
    heading_change_outlier: float = 0.05
    mode_radius_m: float = 10.0
    error_runs: bool = False

    def check(self) -> None:
        """Raise :class:`DataError` (naming the flag) on a value the filter cannot use."""
        if self.bits not in BITS_MODELS:
            raise DataError(f"--bits {self.bits!r}: expected one of {', '.join(BITS_MODELS)}")
        checks = [("--q", self.q, 0.5 < self.q < 1.0, "an accuracy in (0.5, 1)"),
                  ("--temperature", self.temperature, 0.0 < self.temperature <= 1.0, "a power in (0, 1]"),
                  ("--uninformative", self.uninformative, 0.0 <= self.uninformative < 1.0, "a weight in [0, 1)"),
                  ("--junction-area", self.junction_area_m, self.junction_area_m >= 0, "a radius >= 0 m"),
                  ("--jump", self.jump_probability, 0.0 <= self.jump_probability < 1.0, "a probability in [0, 1)"),
                  ("--filter-odometry", self.odometry_sigma_rel, self.odometry_sigma_rel >= 0, "sigma_rel >= 0"),
                  ("--filter-odometry", self.odometry_sigma_min_m, self.odometry_sigma_min_m > 0, "sigma_min > 0 m"),
                  ("--turn-eps", self.turn_eps, 0.0 <= self.turn_eps < 1.0, "an error rate in [0, 1)"),
                  ("--heading-change-outlier", self.heading_change_outlier, 0.0 <= self.heading_change_outlier < 1.0,
                   "a weight in [0, 1)"),
                  ("--mode-radius", self.mode_radius_m, self.mode_radius_m >= 0, "a radius >= 0 m")]
        for flag, value, ok, expected in checks:
            if not (np.isfinite(value) and ok):
                raise DataError(f"{flag} {value}: expected {expected}")

    @property
    def needs_calibration(self) -> bool:
        """True when the bits' model is fitted (on a calibration area)."""
        return self.bits != "q"

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def changes_from(self, other: TrialDesign) -> dict[str, Any]:
        """The fields that differ from ``other``: {field: value here}."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if getattr(self, f.name) != getattr(other, f.name)}


#: the design chosen on the development area (unionsquare5k inside the midtown extract, bits calibrated on
#: wallstreet5k) by evaluation.studies.trial_design; see docs/trials.md
CHOSEN = TrialDesign()
CHOSEN_ON = ("unionsquare5k routes inside manhattan_midtown_chelsea, bits calibrated on wallstreet5k "
             "(python -m evaluation.studies.trial_design; docs/trials.md)")
#: the trial as it ran before the design study (q = 0.75, turns only at road nodes, eps 0.05)
BEFORE = TrialDesign(bits="q", junction_area_m=0.0, turn_eps=0.05, heading_change_outlier=0.0)


@dataclass(frozen=True)
class TrialSetup:
    """What is observed, and on which map (the simulated sensors are what a user's devices would measure).

    ``map_options`` are :func:`evaluation.dense.inputs.dense_map` keyword arguments
    (default :data:`~evaluation.dense.inputs.CALIBRATED_MAP_OPTIONS`, chosen on
    unionsquare5k by :mod:`evaluation.studies.bit_agreement`); ``oracle_bits``
    swaps the CNN bits for our map's bits at the matched states (an ORACLE).
    """

    observations: str = "bsd:resnet18"
    spacing: float = 2.0
    radius: float = 30.0
    map_options: Mapping[str, Any] = field(default_factory=lambda: dict(CALIBRATED_MAP_OPTIONS))
    two_way: bool = False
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
        if self.turns not in ("none", "binary", "lr"):
            raise DataError(f"--turns {self.turns!r}: expected none, binary or lr")

    def map_definition(self) -> dict[str, Any]:
        """JSON form of the map definition (spacing, radius, options, two-way)."""
        opts = {k: list(v) if isinstance(v, tuple) else v for k, v in sorted(self.map_options.items())}
        calibrated = dict(self.map_options) == dict(CALIBRATED_MAP_OPTIONS)
        return {"spacing_m": self.spacing, "radius_m": self.radius, "options": opts, "two_way": self.two_way,
                "chosen_by": ("evaluation.studies.bit_agreement on unionsquare5k (CALIBRATED_MAP_OPTIONS)"
                              if calibrated else "given by the user")}


@dataclass(frozen=True)
class Calibration:
    """The labelled CNN bits of the calibration area: observed bits at panoramas matched to its dense map."""

    area: str
    osm: str
    graph: LocationGraph
    states: np.ndarray
    observed: np.ndarray
    pair_states: np.ndarray | None = None
    pair_observed: np.ndarray | None = None

    @property
    def map_bits(self) -> np.ndarray:
        return self.graph.bsd[self.states]


@dataclass
class TrialInputs:
    """Everything a design runs on: the test area's dense map and routes, the calibration table."""

    setup: TrialSetup
    area: StreetLearnArea
    osm: Path
    dense: DenseMap
    routes: TrialRoutes
    simulated_observations: list[Any]
    simulated_transitions: list[Any]
    calibration: Calibration | None
    oracle_unmatched: int | None = None


def check_calibration_area(test: StreetLearnArea, other: StreetLearnArea) -> None:
    """Refuse a calibration area that holds panoramas of the test area (the same area or a copy: leakage)."""
    refuse_leakage(test, other, "--calibrate-on")
    if other.latlon is None:
        raise DataError(f"{other.folder}: --calibrate-on needs an area with coords.csv")


def prepare(setup: TrialSetup, dataset: str | Path, osm: str | Path,
            calibrate_on: tuple[str | Path, str | Path] | None = None, cache_dir: str | Path | None = None,
            progress: bool = True) -> TrialInputs:
    """Load the area, build (or load) its dense map, simulate the routes' sensors, label the calibration bits.

    Raises
    ------
    DataError
        Bad setup values, an area without coordinates, a calibration area that shares panoramas with the
        test area (leakage), an extract that misses the area.
    """
    setup.check()
    area = StreetLearnArea(dataset)
    if area.latlon is None:
        raise DataError(f"{area.folder}: the dataset has no coords.csv; the trial needs each panorama's lat/lon")
    if calibrate_on is not None:  # refused before the (long) map builds
        check_calibration_area(area, StreetLearnArea(calibrate_on[0]))
    dense = map_around(area.latlon, osm, setup, cache_dir, progress)
    sim_obs: list[Any] = [Compass(setup.compass_deg)] if setup.compass_deg else []
    sim_obs += list(setup.user_observation_models)
    sim_between: list[Any] = [OdometryModel(sigma_rel=setup.odometry_noise, sigma_min_m=0.0)]
    if setup.turns != "none":
        sim_between.append(TurnModel(setup.turns, 0.0, setup.threshold))
    if setup.heading_change_deg:
        sim_between.append(HeadingChangeModel(setup.heading_change_deg))
    sim_between += list(setup.user_transition_models)
    bits, unmatched = (oracle_bits(area, dense, setup.observations) if setup.oracle_bits else (None, None))
    routes = streetlearn_sequences(area, setup.observations, dense, sim_obs, sim_between,
                                   np.random.default_rng(setup.seed), setup.n_routes, bits=bits)
    calibration = (None if calibrate_on is None
                   else calibration_area(calibrate_on[0], calibrate_on[1], setup, cache_dir, progress))  # checked above
    return TrialInputs(setup=setup, area=area, osm=Path(osm), dense=dense, routes=routes,
                       simulated_observations=sim_obs, simulated_transitions=sim_between, calibration=calibration,
                       oracle_unmatched=unmatched)


def map_around(latlon: np.ndarray | None, osm: str | Path, setup: TrialSetup, cache_dir: str | Path | None,
               progress: bool = True) -> DenseMap:
    """The dense map of the setup's definition around ``latlon`` (150 m margin), or exactly ``setup.bbox``."""
    margin = 150.0
    if setup.bbox is not None:  # the two corners, no margin: exactly the box given
        w, s_, e, n = setup.bbox
        latlon, margin = np.array([[s_, w], [n, e]]), 0.0
    if latlon is None:
        raise DataError("--sequence: no file has lat/lon to place the map: give --bbox W,S,E,N")
    return dense_map(latlon, osm, setup.spacing, setup.radius, cache_dir, margin_m=margin, progress=progress,
                     two_way=setup.two_way, **dict(setup.map_options))


def calibration_area(dataset: str | Path, osm: str | Path, setup: TrialSetup, cache_dir: str | Path | None,
                     progress: bool = True, test: StreetLearnArea | None = None) -> Calibration:
    """The labelled CNN bits of a calibration area on its dense map of the setup's definition.

    ``test``: the area under test, refused if ``dataset`` shares its panoramas (leakage).
    """
    other = StreetLearnArea(dataset)
    if test is not None:
        check_calibration_area(test, other)
    elif other.latlon is None:
        raise DataError(f"{other.folder}: --calibrate-on needs an area with coords.csv")
    assert other.latlon is not None
    calib_setup = dataclasses.replace(setup, bbox=None)  # the calibration area's own extent
    other_dense = map_around(other.latlon, osm, calib_setup, cache_dir, progress)
    match = matched_states(other, other_dense)
    ok = match >= 0
    observed = other.observations(setup.observations).query
    # consecutive panoramas of the published routes, both matched: the bits' error runs
    routes = other.test_routes
    a, b = routes[:, :-1].ravel(), routes[:, 1:].ravel()
    both = ok[a] & ok[b]
    return Calibration(area=other.name, osm=str(osm), graph=other_dense.graph, states=match[ok],
                       observed=observed[ok], pair_states=np.stack([match[a[both]], match[b[both]]], axis=1),
                       pair_observed=np.stack([observed[a[both]], observed[b[both]]], axis=1))


def bits_model(design: TrialDesign, calibration: Calibration | None) -> tuple[ObservationModel, dict[str, Any]]:
    """The bits' observation model of ``design`` and a JSON record of what it is and where it was fitted.

    A fitted model with no calibration area falls back to ``q`` for every
    bit; the record says so (``"fallback"``) and the trial prints it.
    """
    design.check()
    record: dict[str, Any] = {"model": design.bits, "description": BITS_MODELS[design.bits], "q": design.q,
                              "fitted_on": None, "fallback": None}
    kind = design.bits
    if design.needs_calibration and calibration is None:
        record["fallback"] = (f"--bits {kind} is fitted on a calibration area and no --calibrate-on was given: "
                              f"q={design.q:g} for every bit instead")
        kind = "q"
    model: ObservationModel
    if kind == "q":
        model = BSDModel(design.q)
    else:
        assert calibration is not None
        record["fitted_on"] = {"area": calibration.area, "osm": calibration.osm,
                               "panoramas": len(calibration.states), "map": calibration.graph.source}
        if kind.startswith("confusion"):
            model = ConfusionBSDModel.fit(calibration.map_bits, calibration.observed)
            if kind == "confusion-scaled":
                model = model.scaled_to_accuracy(design.q, calibration.map_bits)
            record.update(tpr=np.round(model.tpr, 4).tolist(), tnr=np.round(model.tnr, 4).tolist())
        elif kind.startswith("raw"):
            model = RawConfusionBSDModel.fit_states(calibration.graph, calibration.states, calibration.observed)
            if kind == "raw-scaled":
                model = model.scaled_to_accuracy(design.q, calibration.graph, calibration.states)
            record["p_obs1"] = np.round(model.p1, 4).tolist()
        else:
            joint = JointBSDModel.fit(calibration.map_bits, calibration.observed)
            record["fitted_mean_bit_accuracy"] = np.round(joint.bit_accuracy(calibration.map_bits), 4).tolist()
            model = joint.scaled_to_accuracy(design.q, calibration.map_bits) if kind == "joint-scaled" else joint
            record["confusion"] = np.round(model.confusion, 4).tolist()  # type: ignore[attr-defined]
    if design.uninformative > 0:
        model = MixtureModel([model, BSDModel(0.5)], [1.0 - design.uninformative, design.uninformative])
    if design.temperature < 1.0:
        model = Tempered(model, design.temperature)
    record["repr"] = repr(model)
    return model, record


def make_filter(inputs: TrialInputs, design: TrialDesign, method: str = "bayes", particles: int = 20_000,
                seed: int = 0) -> tuple[Any, dict[str, Any]]:
    """The filter of ``design`` on the inputs' dense map, and the JSON record of its models."""
    return build_filter(inputs.dense.graph, inputs.routes.sequences, inputs.setup, design, inputs.calibration,
                        inputs.simulated_observations, method, particles, seed)


def build_filter(graph: LocationGraph, sequences: Sequence[TrialSequence], setup: TrialSetup, design: TrialDesign,
                 calibration: Calibration | None, other_models: Sequence[Any], method: str = "bayes",
                 particles: int = 20_000, seed: int = 0) -> tuple[Any, dict[str, Any]]:
    """The filter of ``design`` on ``graph`` for ``sequences`` (whose ``between[0]`` is the measured distance).

    ``other_models`` are the observation models after the bits (a compass, a
    user's sensors). Returns the filter and the JSON record of its models.
    """
    design.check()
    if method not in METHODS:
        raise DataError(f"--method {method!r}: expected one of {', '.join(METHODS)}")
    bits, record = bits_model(design, calibration)
    between: list[Any] = [OdometryModel(design.odometry_sigma_rel, design.odometry_sigma_min_m)]
    if setup.turns != "none":
        between.append(TurnModel(setup.turns, design.turn_eps, setup.threshold))
    if setup.heading_change_deg:
        between.append(HeadingChangeModel(setup.heading_change_deg, design.heading_change_outlier))
    between += list(setup.user_transition_models)
    if design.error_runs:
        if calibration is None or calibration.pair_states is None:
            record["error_runs"] = "FALLBACK: no calibration area to fit the error runs on; not modelled"
        else:
            runs = BitErrorRunModel.fit(calibration.graph.bsd[calibration.pair_states], calibration.pair_observed)
            between.append(runs)
            record["error_runs"] = {"model": repr(runs), "fitted_on": calibration.area,
                                    "pairs": int(len(calibration.pair_states))}
    # the reach from the filter's own odometry model (not the simulated sensor's noise, which it cannot know)
    motion = OdometryMotion(max_distance_m=odometry_reach(sequences, between[0], setup.spacing),
                            jump_probability=design.jump_probability, junction_area_m=design.junction_area_m)
    models = [bits, *other_models]
    if method == "bayes":
        filt = HistogramFilter(graph, models, between, motion)
    else:
        filt = ParticleFilter(graph, models, particles, between, motion, seed=seed)
    return filt, {"bits": record, "observation_models": [repr(m) for m in models],
                  "transition_models": [repr(m) for m in between], "motion": repr(motion)}


@dataclass
class TrialResult:
    """One design's run: the JSON payload and the arrays behind the plot."""

    payload: dict[str, Any]
    runs: list[TrialRun]
    errors_m: np.ndarray
    travelled_m: np.ndarray
    smoothed_errors_m: np.ndarray | None
    filter_models: dict[str, Any] = field(default_factory=dict)


def recovery(errors_m: np.ndarray, lost_m: float = 25.0, found_m: float = 5.0, hold: int = 5) -> dict[str, int]:
    """How many routes lost a track they had held (error > ``lost_m`` after ``hold`` + 1 steps within ``found_m``),
    and how many of those found it again (``hold`` + 1 steps within ``found_m`` once more)."""
    lost = recovered = 0
    for e in np.asarray(errors_m):
        within = e <= found_m
        held = np.convolve(within.astype(int), np.ones(hold + 1, dtype=int), "valid") == hold + 1
        starts = np.flatnonzero(held)
        if not starts.size:
            continue
        after = np.flatnonzero(e[starts[0]:] > lost_m)
        if not after.size:
            continue
        lost += 1
        k = starts[0] + after[0]
        recovered += int(np.any(starts > k))
    return {"lost": lost, "recovered": recovered}


def with_error_runs(sequences: Sequence[TrialSequence], models: Mapping[str, Any]) -> list[TrialSequence]:
    """The sequences, with the pair of consecutive observed bit patterns appended to their measurements when the
    filter models the bits' error runs (``models`` from :func:`build_filter`)."""
    if not isinstance(models["bits"].get("error_runs"), dict):
        return list(sequences)
    return [dataclasses.replace(s, between=[*s.between, pair_codes(s.observations[0])]) for s in sequences]


def localise_routes(filt: Any, sequences: Sequence[TrialSequence], graph: LocationGraph, setup: TrialSetup,
                    design: TrialDesign, n_transitions: int, smooth: bool = True, runner: Any = None,
                    keep_top: int = 0, keep_index: int = 0, progress: bool = True,
                    desc: str = "trial") -> tuple[list[TrialRun], float, float]:
    """Every sequence through ``filt`` (here or on ``runner``'s cluster), then the metric smoother.

    ``n_transitions`` is how many transition measurements a sequence carries
    before the user's own (the heading change, when measured, is the last of
    them). Returns (runs, seconds filtering, seconds smoothing).
    """
    from tqdm import tqdm

    from evaluation.dense.trial import localise_all

    t0 = time.perf_counter()
    runs = localise_all(filt, sequences, runner, keep_top, keep_index, design.mode_radius_m, progress=progress,
                        desc=desc)
    filtering = time.perf_counter() - t0
    smoothing = 0.0
    if smooth:
        t1 = time.perf_counter()
        compass = (1, setup.compass_deg) if setup.compass_deg else None  # the compass follows the bits
        hc = (n_transitions - 1, setup.heading_change_deg) if setup.heading_change_deg else None
        for r, s in tqdm(list(zip(runs, sequences)), desc="smoothing", unit="route", disable=not progress):
            r.smoothed_latlon = smooth_run(r, s, graph, 0, compass, hc)
        smoothing = time.perf_counter() - t1
    return runs, filtering, smoothing


def score_runs(runs: Sequence[TrialRun], sequences: Sequence[TrialSequence], smoothed: bool
               ) -> tuple[dict[str, Any], np.ndarray, np.ndarray, np.ndarray | None]:
    """(the payload's scores with ``recovery``, errors (R, L) m, distance travelled, the smoothed estimate's errors
    or None) of runs against their sequences' truth."""
    scores = score(runs, sequences)
    errors, travelled = scores.pop("errors_m"), scores.pop("travelled_m")
    scores.pop("localised_at_m")
    scores["recovery"] = recovery(errors)
    smoothed_errors = (score_estimates([r.smoothed_latlon for r in runs], sequences).errors_m if smoothed else None)
    return scores, errors, travelled, smoothed_errors


def filter_record(setup: TrialSetup, design: TrialDesign, models: Mapping[str, Any], dense: DenseMap,
                  runs: Sequence[TrialRun], filtering_s: float, smoothing_s: float, smoothed: bool) -> dict[str, Any]:
    """The payload's record of what ran: turns, the bits' calibration, the design, the map, the filter, times."""
    bits = models["bits"]
    return {
        "turns": setup.turns, "turn_threshold_deg": setup.threshold,
        "calibration": bits["fallback"] or (f"{design.bits} fitted on {bits['fitted_on']['area']}"
                                            if bits["fitted_on"] else f"q={design.q:g} for every bit"),
        "design": design.as_dict(),
        "design_chosen_on": CHOSEN_ON if design == CHOSEN else
        f"user-modified: differs from the chosen design in {design.changes_from(CHOSEN)}",
        "bits_model": bits, "map_definition": setup.map_definition(),
        "filter": {k: models[k] for k in ("observation_models", "transition_models", "motion")},
        "map": {"n_states": dense.graph.n_states, "n_edges": dense.graph.n_edges,
                "cache": None if dense.cache_file is None else str(dense.cache_file),
                "seconds_to_build": round(dense.seconds_to_build, 2)},
        "reinitialised": int(sum(r.reinitialised for r in runs)),
        "seconds_filtering": round(filtering_s, 2), "seconds_per_route": round(filtering_s / max(len(runs), 1), 4),
        "seconds_smoothing": round(smoothing_s, 2),
        "smoother": ("fixed-lag metric smoother (gtsam), causal estimate; on while the best mode holds >= 50 %"
                     if smoothed else None),
    }


def run_trial(inputs: TrialInputs, design: TrialDesign = CHOSEN, method: str = "bayes", particles: int = 20_000,
              seed: int = 0, smooth: bool = True, progress: bool = True, runner: Any = None, keep_top: int = 0,
              keep_index: int = 0) -> TrialResult:
    """Localise every route of ``inputs`` with ``design``, score it, and return the trial's JSON payload.

    ``runner`` (an :class:`evaluation.experiments.runner.Runner` with a
    scheduler) runs the routes on a cluster; ``keep_top`` posterior states are
    kept per step for route ``keep_index`` (the viewer's).
    """
    t_start = time.perf_counter()
    setup = inputs.setup
    filt, models = make_filter(inputs, design, method, particles, seed)
    seqs = with_error_runs(inputs.routes.sequences, models)
    n_trans = len(inputs.simulated_transitions) - len(setup.user_transition_models)
    runs, filtering, smoothing = localise_routes(filt, seqs, inputs.dense.graph, setup, design, n_trans, smooth,
                                                 runner, keep_top, keep_index, progress, f"trial ({method})")
    scores, errors, travelled, smoothed_errors = score_runs(runs, seqs, smooth)
    routes = inputs.routes
    bits = models["bits"]
    payload: dict[str, Any] = {
        "dataset": inputs.area.name, "osm": str(inputs.osm), "method": method, "spacing_m": setup.spacing,
        "n_routes": len(seqs), **scores, "observations": setup.observations,
        "odometry_noise": setup.odometry_noise, "tpr": bits.get("tpr"), "tnr": bits.get("tnr"),
        **filter_record(setup, design, models, inputs.dense, runs, filtering, smoothing, smooth),
        "oracle_bits": ({"on": True, "note": "ORACLE: the CNN bits are replaced by our map's bits at each panorama's "
                                             "matched dense state; an upper bound, not a result",
                         "panoramas_without_match_kept_cnn_bits": inputs.oracle_unmatched}
                        if setup.oracle_bits else {"on": False}),
        "simulated_sensors": {"compass_sigma_deg": setup.compass_deg, "heading_change_sigma_deg":
                              setup.heading_change_deg, "note": "simulated from the panoramas' headings, not measured",
                              "observation_models": [repr(m) for m in inputs.simulated_observations],
                              "transition_models": [repr(m) for m in inputs.simulated_transitions]},
        "routes_skipped_outside_extract": routes.skipped_outside,
        "panoramas_far_from_road": {"threshold_m": 15.0, "count": routes.off_road_panoramas,
                                    "of": routes.n_panoramas, "max_m": round(routes.max_off_road_m, 1)},
        "seconds_run": round(time.perf_counter() - t_start, 2),
    }
    return TrialResult(payload=payload, runs=runs, errors_m=errors, travelled_m=travelled,
                       smoothed_errors_m=smoothed_errors, filter_models=models)


def headline(payload: Mapping[str, Any]) -> dict[str, float | None]:
    """The table row of a payload: % within 5 / 10 / 25 / 50 m at L = 40, % ever localised, median error."""
    a = payload["at_route_length"]
    return {"within_5m": round(100 * a["within_5m"], 1), "within_10m": round(100 * a["within_10m"], 1),
            "within_25m": round(100 * a["within_25m"], 1),
            "within_50m": round(100 * a["within_50m"], 1),
            "ever_localised": round(100 * payload["distance_to_localise_m"]["localised_share"], 1),
            "median_error_m": a["median_error_m"]}


def standard_error_pct(share_pct: float, n: int) -> float:
    """Binomial standard error (percentage points) of a share of ``n`` routes."""
    p = share_pct / 100.0
    return round(100.0 * float(np.sqrt(p * (1 - p) / max(n, 1))), 1)


__all__: Sequence[str] = (
    "BEFORE",
    "BITS_MODELS",
    "CHOSEN",
    "CHOSEN_ON",
    "Calibration",
    "TrialDesign",
    "TrialInputs",
    "TrialResult",
    "TrialSetup",
    "bits_model",
    "build_filter",
    "calibration_area",
    "check_calibration_area",
    "filter_record",
    "headline",
    "localise_routes",
    "make_filter",
    "map_around",
    "prepare",
    "recovery",
    "run_trial",
    "score_runs",
    "standard_error_pct",
)
