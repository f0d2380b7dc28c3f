"""The dense trial's filter, assembled from its design: the bits' model, the transition models, the motion.

* :func:`bits_model` — the bits' observation model of a design, fitted on the
  calibration area's labelled bits (:class:`~evaluation.dense.inputs.LabelledBits`);
* :func:`build_filter` — the histogram or particle filter of a design on a
  dense map, moved by :class:`mapfilter.odometry.OdometryMotion` whose reach
  covers the longest measured step (:func:`odometry_reach`);
* :func:`with_error_runs` — the measurements the error-run model needs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from evaluation.dense.design import BITS_MODELS, METHODS, TrialDesign, TrialSetup
from evaluation.dense.inputs import LabelledBits, TrialInputs
from evaluation.dense.sequence import TrialSequence
from mapfilter import HistogramFilter, OdometryMotion, ParticleFilter
from maps.errors import DataError
from maps.location_graph import LocationGraph
from observation_models.base import ObservationModel, Tempered
from observation_models.bit_errors import BitErrorRunModel, pair_codes
from observation_models.bsd import BSDModel, ConfusionBSDModel, JointBSDModel, RawConfusionBSDModel
from observation_models.example_compass import Compass
from observation_models.fused import MixtureModel
from observation_models.heading_change import HeadingChangeModel
from observation_models.odometry import OdometryModel
from observation_models.turns import TurnModel


def odometry_reach(sequences: Sequence[TrialSequence], odometry: OdometryModel, spacing_m: float,
                   index: int = 0) -> float:
    """How far an odometry motion must reach so that no measured step is truncated by the map's reach.

    The filter's odometry model gives weight up to ``cutoff_sigmas`` σ beyond
    each measurement; the reach covers that for the longest measured step
    (``sequence.between[index]``), plus one map spacing.
    """
    longest = max(float(np.max(s.between[index], initial=0.0)) for s in sequences)
    return longest + odometry.cutoff_sigmas * odometry.sigma(longest) + max(float(spacing_m), 1.0)


def bits_model(design: TrialDesign, calibration: LabelledBits | None) -> tuple[ObservationModel, dict[str, Any]]:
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


def sensor_models(setup: TrialSetup, design: TrialDesign, users: bool = True) -> list[Any]:
    """The filter's observation models after the bits: the compass (the sensor's σ and the map's error), then
    (with ``users``) the user's models as given."""
    compass = [Compass(design.compass_sigma(setup.compass_deg), design.compass_outlier)] if setup.compass_deg else []
    return [*compass, *(setup.user_observation_models if users else ())]


def transition_models(setup: TrialSetup, design: TrialDesign) -> list[Any]:
    """The filter's models of what is measured between observations: the odometry, the turn code (with its own
    error rate beside a heading-change sensor, :meth:`TrialDesign.turn_eps_for`), the heading change, then the
    user's models as given."""
    between: list[Any] = [OdometryModel(design.odometry_sigma_rel, design.odometry_sigma_min_m)]
    if setup.turns != "none":
        between.append(TurnModel(setup.turns, design.turn_eps_for(bool(setup.heading_change_deg)), setup.threshold))
    if setup.heading_change_deg:
        between.append(HeadingChangeModel(design.heading_change_sigma(setup.heading_change_deg),
                                          design.heading_change_outlier))
    return between + list(setup.user_transition_models)


def make_filter(inputs: TrialInputs, design: TrialDesign, method: str = "bayes", particles: int = 20_000,
                seed: int = 0) -> tuple[Any, dict[str, Any]]:
    """The filter of ``design`` on the inputs' dense map, and the JSON record of its models."""
    return build_filter(inputs.dense.graph, inputs.routes.sequences, inputs.setup, design, inputs.calibration,
                        sensor_models(inputs.setup, design), method, particles, seed)


def build_filter(graph: LocationGraph, sequences: Sequence[TrialSequence], setup: TrialSetup, design: TrialDesign,
                 calibration: LabelledBits | None, other_models: Sequence[Any], method: str = "bayes",
                 particles: int = 20_000, seed: int = 0) -> tuple[Any, dict[str, Any]]:
    """The filter of ``design`` on ``graph`` for ``sequences`` (whose ``between[0]`` is the measured distance).

    ``other_models`` are the observation models after the bits (a compass, a
    user's sensors). Returns the filter and the JSON record of its models.
    """
    design.check()
    if method not in METHODS:
        raise DataError(f"--method {method!r}: expected one of {', '.join(METHODS)}")
    bits, record = bits_model(design, calibration)
    between = transition_models(setup, design)
    if design.error_runs:
        if calibration is None or calibration.pair_states is None:
            record["error_runs"] = "FALLBACK: no calibration area to fit the error runs on; not modelled"
        else:
            runs = BitErrorRunModel.fit(calibration.graph.bsd[calibration.pair_states], calibration.pair_observed,
                                        exponent=design.error_runs_exponent)
            between.append(runs)
            record["error_runs"] = {"model": repr(runs), "fitted_on": calibration.area,
                                    "pairs": int(len(calibration.pair_states))}
    # the reach from the filter's own odometry model (not the simulated sensor's noise, which it cannot know),
    # unless the setup bounds it (--max-distance: then no measured step is longer, checked by the caller)
    reach = (odometry_reach(sequences, between[0], design.map.spacing_m) if setup.max_distance_m is None
             else setup.max_distance_m)
    motion = OdometryMotion(max_distance_m=reach, jump_probability=design.jump_probability,
                            junction_area_m=design.junction_area_m)
    models = [bits, *other_models]
    if method == "bayes":
        filt = HistogramFilter(graph, models, between, motion)
    else:
        filt = ParticleFilter(graph, models, particles, between, motion, seed=seed)
    return filt, {"bits": record, "observation_models": [repr(m) for m in models],
                  "transition_models": [repr(m) for m in between], "motion": repr(motion)}


def with_error_runs(sequences: Sequence[TrialSequence], models: Mapping[str, Any]) -> list[TrialSequence]:
    """The sequences, with the pair of consecutive observed bit patterns appended to their measurements when the
    filter models the bits' error runs (``models`` from :func:`build_filter`)."""
    if not isinstance(models["bits"].get("error_runs"), dict):
        return list(sequences)
    return [dataclasses.replace(s, between=[*s.between, pair_codes(s.observations[0])]) for s in sequences]
