"""The trial design's sensor parameters fitted through the trial's own filter, on the development area (issue 17).

The same fit as the StreetLearn calibrations (:mod:`evaluation.calibration.through_filter`):
maximise the mean log posterior probability of the true state at every step,
through the filter the trial runs (the design's histogram filter on the dense
map, its odometry motion, its models), on the routes of a development area —
never the evaluated one. The true state of a step is the dense state matched
to its panorama (:func:`evaluation.dense.posterior.matched_truth`: nearest,
heading the panorama's way). The fit runs every route the trial runs; a
panorama with no matched state (off every road of the map, or heading
another way) has no known true state, so its step is filtered but not scored
(and counted).

What may be fitted, by design field (:data:`FITTABLE`): the bits' temperature,
the compass σ and the heading-change σ (the filter's; the design keeps the
map's part, the fitted σ less the simulated sensor's in quadrature), the
compass and heading-change outlier weights, the turn error rate (alone, or beside a
heading-change sensor: the two read the same headings, so they are fitted
together), the odometry σ (relative and floor) and, with ``error_runs``, the
exponent of the bits' error-run correction. Which ones a fit moves is the
caller's choice (``only``): a sensor the setup does not simulate has nothing
to fit. :func:`fit_design` returns the design with the fitted values and the
record of the fit (what, where, the scores, convergence), which
``python -m evaluation.studies.trial_fit`` writes as a design file
(``mapfilter trial --design FILE``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from evaluation.calibration.through_filter import Episodes, FitResult, fit_through_filter
from evaluation.dense.design import TrialDesign
from evaluation.dense.filters import make_filter, with_error_runs
from evaluation.dense.inputs import TrialInputs
from evaluation.dense.posterior import matched_truth
from mapfilter import HistogramFilter
from maps.errors import DataError
from observation_models.base import Tempered
from observation_models.parameters import free_parameters

#: design field -> the fit's key (``<model label>.<parameter>``)
FITTABLE = {"temperature": "bits.temperature", "compass_map_deg": "compass.sigma_deg",
            "compass_outlier": "compass.outlier_weight",
            "heading_change_map_deg": "heading-change.sigma_deg",
            "heading_change_outlier": "heading-change.outlier_weight", "turn_eps": "turns.eps",
            "heading_change_turn_eps": "turns.eps",
            "odometry_sigma_rel": "odometry.sigma_rel", "odometry_sigma_min_m": "odometry.sigma_min_m",
            "error_runs_exponent": "error-runs.exponent"}


def _labels(inputs: TrialInputs, n_obs: int, n_trans: int, error_runs: bool) -> dict[str, list[str]]:
    """The fit's name of each model, in the filter's order (the error runs' correction, when modelled, last:
    :func:`~evaluation.dense.filters.build_filter` appends it after the user's models)."""
    setup = inputs.setup
    obs = ["bits"] + (["compass"] if setup.compass_deg else [])
    obs += [f"sensor[{k}]" for k in range(n_obs - len(obs))]
    trans = ["odometry"] + (["turns"] if setup.turns != "none" else [])
    trans += ["heading-change"] if setup.heading_change_deg else []
    trans += [f"between[{k}]" for k in range(n_trans - len(trans) - int(error_runs))]
    return {"observations": obs, "transitions": trans + (["error-runs"] if error_runs else [])}


def fit_design(inputs: TrialInputs, design: TrialDesign, fields: Sequence[str], *, max_evaluations: int = 60,
               progress: bool = True) -> tuple[TrialDesign, dict[str, Any]]:
    """Fit ``fields`` of ``design`` (keys of :data:`FITTABLE`) on the inputs' routes, through the trial's filter.

    Returns
    -------
    design, record
        The design with the fitted values, and the JSON record of the fit.

    Raises
    ------
    DataError
        A field that cannot be fitted here (unknown, or its sensor not simulated), or no panorama matched.
    """
    unknown = [f for f in fields if f not in FITTABLE]
    if unknown:
        raise DataError(f"fit: cannot fit {unknown}; expected some of {', '.join(FITTABLE)}")
    if "heading_change_turn_eps" in fields and ("turn_eps" in fields or not inputs.setup.heading_change_deg):
        raise DataError("fit: heading_change_turn_eps is the turn model's error beside a heading-change sensor: "
                        "fit it with --heading-change given and without turn_eps (the same model's parameter)")
    if "error_runs_exponent" in fields and not design.error_runs:
        raise DataError("fit: error_runs_exponent is the exponent of the bits' error runs: fit it with the design's "
                        "error_runs on")
    filt, models = make_filter(inputs, design)
    obs_models, trans_models = list(filt.observation_models), list(filt.transition_models)
    if "temperature" not in {p.name for p in free_parameters(obs_models[0])}:  # a bits' model without one
        obs_models[0] = Tempered(obs_models[0], 1.0)  # is tempered at 1 (the same likelihood) to fit it
    error_runs = isinstance(models["bits"].get("error_runs"), dict)
    if "error_runs_exponent" in fields and not error_runs:  # on, but nothing to count them on (the fallback)
        raise DataError(f"fit: error_runs_exponent: the error runs are not modelled ({models['bits']['error_runs']})")
    labels = _labels(inputs, len(obs_models), len(trans_models), error_runs)
    only = [FITTABLE[f] for f in fields]
    available = set(labels["observations"]) | set(labels["transitions"])
    missing = [f for f, key in zip(fields, only) if key.split(".")[0] not in available]
    if missing:
        raise DataError(f"fit: {missing}: the setup simulates no such sensor (give --compass / --heading-change)")
    sequences = with_error_runs(inputs.routes.sequences, models)
    # the truth's map state, as the trial's posterior_calibration_on_map reads it; -1: unmatched, not scored
    truth = np.stack(matched_truth(inputs.routes.sequences, inputs.dense.graph))
    if not (truth >= 0).any():
        raise DataError(f"{inputs.area.name}: no panorama of the routes is matched to the dense map; nothing to fit")
    episodes = Episodes(observations=[np.stack([s.observations[j] for s in sequences])
                                      for j in range(len(obs_models))],
                        between=[np.stack([s.between[j] for s in sequences]) for j in range(len(trans_models))],
                        truth=truth)
    graph, motion = inputs.dense.graph, filt.setup.motion

    def factory(obs: list[Any], trans: list[Any]) -> HistogramFilter:
        return HistogramFilter(graph, obs, trans, motion)

    fit: FitResult = fit_through_filter(factory, graph, obs_models, trans_models, episodes, only=only, labels=labels,
                                        max_evaluations=max_evaluations, progress=progress,
                                        desc=f"fit {', '.join(fields)}")
    values = {f: float(fit.values[FITTABLE[f]]) for f in fields}
    # a σ fitted for the filter is the sensor's and the map's error in quadrature: the design keeps the map's
    sensor = {"compass_map_deg": inputs.setup.compass_deg, "heading_change_map_deg": inputs.setup.heading_change_deg}
    notes = []
    for f in sorted(set(values) & set(sensor)):
        total, own = values[f], float(sensor[f])  # type: ignore[arg-type]
        if total < own:  # the design cannot make the filter sharper than the sensor: the map's error is 0
            notes.append(f"{FITTABLE[f]} fitted at {total:g}°, below the sensor's {own:g}°: {f} = 0 (the filter "
                         f"keeps the sensor's σ)")
            print(f"fit: {notes[-1]}")
        values[f] = float(np.sqrt(max(total ** 2 - own ** 2, 0.0)))
    fitted = dataclasses.replace(design, **values).check()
    record = {**fit.record(), "design_fields": {f: round(v, 6) for f, v in values.items()}, "notes": notes,
              "area": inputs.area.name, "osm": str(inputs.osm), "routes": len(sequences),
              "routes_with_unmatched_steps": int((~episodes.scored).any(axis=1).sum()),
              "steps": int(truth.size), "steps_scored": int(episodes.scored.sum()),
              "filter": "the trial's histogram filter (its odometry motion along the roads, the design's models)"}
    return fitted, record
