"""The trial design's sensor parameters fitted through the trial's filter (issue 17): the design fields, the fit."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from conftest import shared_path

from evaluation.calibration.cached import distinct_observations
from evaluation.dense.design import CHOSEN, TrialDesign, TrialSetup
from evaluation.dense.filters import sensor_models
from maps.errors import DataError
from maps.synthetic import synthetic_city
from observation_models.example_compass import Compass


def test_the_map_error_adds_in_quadrature_to_the_sensor():
    design = dataclasses.replace(CHOSEN, compass_map_deg=8.0, heading_change_map_deg=0.0)
    assert design.compass_sigma(15.0) == pytest.approx(17.0)
    assert design.heading_change_sigma(10.0) == pytest.approx(10.0)
    models = sensor_models(TrialSetup(compass_deg=15.0), design)
    assert len(models) == 1 and models[0].sigma_deg == pytest.approx(17.0)
    assert sensor_models(TrialSetup(), design) == []


def test_the_design_fields_round_trip_and_are_checked(tmp_path):
    design = dataclasses.replace(CHOSEN, compass_map_deg=6.5, heading_change_map_deg=2.0)
    path = tmp_path / "d.json"
    path.write_text(json.dumps({"design": design.as_dict()}))
    assert TrialDesign.from_file(path) == design
    path.write_text(json.dumps({"design": {"compass_map_deg": -1.0}}))
    with pytest.raises(DataError, match="compass_map_deg|--compass-map-error"):
        TrialDesign.from_file(path)


def test_a_cached_table_over_the_memory_budget_is_not_built():
    """A compass read at every step (continuous values): its table is one row per step; over budget -> None."""
    g = synthetic_city(seed=0)
    rng = np.random.default_rng(0)
    headings = rng.uniform(0, 360, size=(5, 4))
    m = Compass(15.0)
    full = distinct_observations(m, headings, g)
    assert full is not None and full.log_table.shape == (20, g.n_states)
    assert distinct_observations(m, headings, g, max_bytes=19 * g.n_states * 8) is None


@pytest.mark.slow
def test_fit_on_the_development_area_moves_only_the_fields_asked(tmp_path):
    area, osm = shared_path("streetlearn", "unionsquare5k"), shared_path("osm", "manhattan_midtown_chelsea.osm.pbf")
    other = (shared_path("streetlearn", "wallstreet5k"),
             shared_path("osm", "manhattan_lower_financial_district.osm.pbf"))
    from evaluation.dense.fit import fit_design
    from evaluation.dense.inputs import default_cache_dir, prepare

    inputs = prepare(TrialSetup(n_routes=60, compass_deg=15.0), area, osm, other, default_cache_dir(),
                     progress=False)
    fitted, record = fit_design(inputs, CHOSEN, ["temperature", "compass_map_deg"], max_evaluations=8,
                                progress=False)
    assert set(fitted.differences(CHOSEN)) <= {"temperature", "compass_map_deg"}
    assert record["log_score"] >= record["log_score_at_start"]
    assert record["area"] == "unionsquare5k" and record["routes"] == len(inputs.routes.sequences) >= 10
    # every route the trial runs is fitted; only the steps with a matched panorama are scored
    assert record["steps"] == 40 * record["routes"] and 0 < record["steps_scored"] < record["steps"]
    assert record["routes_with_unmatched_steps"] >= 1
    assert set(record["design_fields"]) == {"temperature", "compass_map_deg"}
    with pytest.raises(DataError, match="simulates no such sensor"):
        fit_design(inputs, CHOSEN, ["heading_change_map_deg"], max_evaluations=2, progress=False)
    with pytest.raises(DataError, match="cannot fit"):
        fit_design(inputs, CHOSEN, ["q"], max_evaluations=2, progress=False)


def test_the_turn_code_beside_a_heading_change_sensor_has_its_own_error_rate():
    from evaluation.dense.filters import transition_models

    design = dataclasses.replace(CHOSEN, turn_eps=0.05, heading_change_turn_eps=0.4)
    alone = transition_models(TrialSetup(), design)
    beside = transition_models(TrialSetup(heading_change_deg=10.0), design)
    assert [type(m).__name__ for m in alone] == ["OdometryModel", "TurnModel"]
    assert [type(m).__name__ for m in beside] == ["OdometryModel", "TurnModel", "HeadingChangeModel"]
    assert alone[1].eps == 0.05 and beside[1].eps == 0.4
    unset = dataclasses.replace(design, heading_change_turn_eps=None)  # a design from before: turn_eps for both
    assert transition_models(TrialSetup(heading_change_deg=10.0), unset)[1].eps == 0.05
    block = {k: v for k, v in design.as_dict().items() if k != "heading_change_turn_eps"}
    assert TrialDesign.from_dict(block, "old file").heading_change_turn_eps is None
    from evaluation.dense.design import BEFORE  # the trial before the study: nothing fitted, this either

    assert BEFORE.heading_change_turn_eps is None and CHOSEN.heading_change_turn_eps is not None


def test_the_turn_error_beside_a_heading_change_is_fitted_only_with_one():
    from types import SimpleNamespace

    from evaluation.dense.fit import fit_design

    with pytest.raises(DataError, match="with --heading-change given"):
        fit_design(SimpleNamespace(setup=TrialSetup()), CHOSEN, ["heading_change_turn_eps"], progress=False)
    with pytest.raises(DataError, match="without turn_eps"):
        fit_design(SimpleNamespace(setup=TrialSetup(heading_change_deg=10.0)), CHOSEN,
                   ["turn_eps", "heading_change_turn_eps"], progress=False)


def test_the_stages_to_refit_are_checked():
    import argparse

    from evaluation.studies.trial_fit import _stages

    assert _stages("3") == (3,) and _stages("3,1") == (1, 3) and _stages("1,2,3") == (1, 2, 3)
    assert _stages("4") == (4,)  # the error runs' exponent, only when asked
    for bad in ("", "5", "1,x", "0"):
        with pytest.raises(argparse.ArgumentTypeError, match="expected some of 1,2,3,4"):
            _stages(bad)


def test_the_error_runs_exponent_is_fitted_only_with_the_runs_modelled_and_is_named_last():
    from types import SimpleNamespace

    from evaluation.dense.fit import _labels, fit_design

    with pytest.raises(DataError, match="with the design's error_runs on"):
        fit_design(SimpleNamespace(setup=TrialSetup()), CHOSEN, ["error_runs_exponent"], progress=False)
    inputs = SimpleNamespace(setup=TrialSetup(heading_change_deg=10.0))
    # the filter's transitions: odometry, turns, heading change, one user model, then the error runs
    labels = _labels(inputs, 1, 5, error_runs=True)["transitions"]
    assert labels == ["odometry", "turns", "heading-change", "between[0]", "error-runs"]
    assert _labels(inputs, 1, 4, error_runs=False)["transitions"][-1] == "between[0]"


def test_the_compass_outlier_weight_reaches_the_filter_and_a_fit_may_start_from_a_file(tmp_path, capsys):
    from evaluation.dense.design import BEFORE
    from evaluation.dense.filters import sensor_models
    from evaluation.studies import trial_fit

    design = dataclasses.replace(CHOSEN, compass_outlier=0.07)
    (compass,) = sensor_models(TrialSetup(compass_deg=15.0), design)
    assert compass.outlier_weight == 0.07 and compass.sigma_deg == pytest.approx(design.compass_sigma(15.0))
    block = {k: v for k, v in design.as_dict().items() if k != "compass_outlier"}
    assert TrialDesign.from_dict(block, "old file").compass_outlier == 0.0  # a design from before: no outliers
    assert BEFORE.compass_outlier == 0.0
    path = tmp_path / "d.json"
    path.write_text(json.dumps({"design": {"compass_outlier": 1.5}}))
    out = tmp_path / "out.json"
    args = ["--dataset", str(tmp_path), "--osm", str(path), "--calibrate-on", str(tmp_path), str(path),
            "--start", str(path), "--out", str(out)]
    assert trial_fit.main(args) == 2 and not out.exists()
    assert f"--start {path}: --compass-outlier 1.5: expected a weight in [0, 1)" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["trial_fit", "trial_report"])
def test_a_cold_default_cache_is_declared(command, tmp_path, monkeypatch, capsys):
    """Without --cache-dir the dense maps go to the default cache: a cold one is written there, which the
    command's output plan must allow (it refused it once: every first run on a fresh machine failed)."""
    import importlib

    from maps.atomic import write_json

    module = importlib.import_module(f"evaluation.studies.{command}")
    cache = tmp_path / "cache"
    monkeypatch.setenv("MAPFILTER_CACHE", str(cache))
    osm = tmp_path / "x.osm.pbf"
    osm.write_bytes(b"")

    def builds_a_map(*args, **kwargs):
        given = next(a for a in (*args, *kwargs.values()) if str(a) == str(cache))
        write_json(given / "dense-map.json", {"built": True})  # as the dense map's cache is written
        raise DataError("the map is built; stop here")

    if command == "trial_fit":
        monkeypatch.setattr(module, "fit_stages", builds_a_map)
        args = ["--dataset", str(tmp_path), "--osm", str(osm), "--calibrate-on", str(tmp_path), str(osm),
                "--out", str(tmp_path / "out.json")]
    else:
        monkeypatch.setattr(module, "run_area", builds_a_map)
        args = ["--dev", str(tmp_path), str(osm), "--test", str(tmp_path), str(osm), "--json", str(tmp_path / "r.json")]
    assert module.main(args) == 2
    assert "stop here" in capsys.readouterr().err  # not an undeclared write
    assert json.loads((cache / "dense-map.json").read_text()) == {"built": True}


def test_the_error_runs_exponent_reaches_the_filter_and_its_record():
    import numpy as np

    from evaluation.dense.filters import build_filter
    from evaluation.dense.inputs import LabelledBits
    from maps.synthetic import synthetic_city

    g = synthetic_city(seed=2)
    rng = np.random.default_rng(0)
    states = np.arange(0, g.n_states, 3)
    observed = g.bsd[states] ^ (rng.random((states.size, 4)) < 0.15)
    src = np.repeat(np.arange(g.n_states), np.diff(g.succ_indptr))
    pairs = np.stack([src, g.succ_indices.astype(np.int64)], axis=1)
    pair_observed = g.bsd[pairs] ^ (rng.random(pairs.shape + (4,)) < 0.15)
    calibration = LabelledBits(area="other", osm="x.osm", graph=g, states=states, observed=observed.astype(np.uint8),
                               pair_states=pairs, pair_observed=pair_observed.astype(np.uint8))
    design = dataclasses.replace(CHOSEN, error_runs=True, error_runs_exponent=0.4)
    filt, record = build_filter(g, [], TrialSetup(max_distance_m=30.0), design, calibration, [])
    runs = filt.transition_models[-1]
    assert type(runs).__name__ == "BitErrorRunModel" and runs.exponent == 0.4
    assert record["bits"]["error_runs"]["fitted_on"] == "other" and "exponent=0.4" in record["bits"]["error_runs"]["model"]
    with pytest.raises(DataError, match="--error-runs-exponent"):
        dataclasses.replace(CHOSEN, error_runs_exponent=0.0).check()
