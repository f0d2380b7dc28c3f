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
    assert record["area"] == "unionsquare5k" and record["routes"] >= 10
    assert set(record["design_fields"]) == {"temperature", "compass_map_deg"}
    with pytest.raises(DataError, match="simulates no such sensor"):
        fit_design(inputs, CHOSEN, ["heading_change_map_deg"], max_evaluations=2, progress=False)
    with pytest.raises(DataError, match="cannot fit"):
        fit_design(inputs, CHOSEN, ["q"], max_evaluations=2, progress=False)
