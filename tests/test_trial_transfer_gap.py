"""The trial's transfer-gap study: the same routes with the bits counted on the other area, then on the test area
itself (labelled as leaking), each with the posterior checked against the truth and against its map state."""

from __future__ import annotations

import json

import pytest

from evaluation.studies import trial_transfer_gap as study


def _payload(within_5: float, ece: float, ece_map: float) -> dict:
    cal = {"n": 80, "ece": ece, "brier": 0.1, "at_0.9": {"count": 5, "accuracy": 0.8},
           "at_0.99": {"count": 0, "accuracy": None}, "bins": {}, "what": "x"}
    return {"within_5m": [within_5] * 40, "within_10m": [within_5 + 0.1] * 40, "posterior_calibration": cal,
            "posterior_calibration_on_map": cal | {"ece": ece_map, "left_out": 3}, "calibration": "bits"}


def test_a_summary_reads_the_lengths_and_both_calibration_blocks():
    s = study.summary(_payload(0.41, 0.12, 0.08))
    assert s["within_5m"] == {"10": 41.0, "20": 41.0, "40": 41.0}
    assert s["posterior_calibration"]["ece"] == 0.12 and "left_out" not in s["posterior_calibration"]
    assert s["posterior_calibration_on_map"] == {"n": 80, "ece": 0.08, "brier": 0.1,
                                                 "at_0.9": {"count": 5, "accuracy": 0.8},
                                                 "at_0.99": {"count": 0, "accuracy": None}, "left_out": 3}
    short = _payload(0.3, 0.1, 0.1) | {"within_5m": [0.3] * 12, "within_10m": [0.4] * 12}
    assert list(study.summary(short)["within_5m"]) == ["10"]  # only the lengths the routes have


def test_the_markdown_marks_the_in_area_column_as_leaking():
    result = {"test": "T", "other": "O", "routes": 4,
              "cells": {"bits": {"transferred": study.summary(_payload(0.3, 0.12, 0.08)),
                                 "in_area": study.summary(_payload(0.35, 0.10, 0.07))}}}
    text = study.markdown(result)
    assert "IN-AREA (leaks" in text
    assert "| bits | 30.0 / 30.0 / 30.0 → 35.0 / 35.0 / 35.0 | 0.120 → 0.100 | 0.080 → 0.070 |" in text


def test_the_sensor_sets_are_parsed_and_set_up():
    assert study._cells("bits, compass") == ("bits", "compass")
    with pytest.raises(Exception, match="expected some of bits,compass,heading-change"):
        study._cells("bits,gps")
    s = study.setup_of("compass", 7, 15.0, 10.0)
    assert (s.n_routes, s.compass_deg, s.heading_change_deg) == (7, 15.0, None)
    s = study.setup_of("heading-change", None, 15.0, 10.0)
    assert (s.compass_deg, s.heading_change_deg) == (None, 10.0)


def test_the_test_area_as_the_other_is_refused_before_any_run(streetlearn_dir, osm_dir, tmp_path, capsys):
    ws = [str(streetlearn_dir / "wallstreet5k"), str(osm_dir / "manhattan_lower_financial_district.osm.pbf")]
    out = tmp_path / "gap.json"
    code = study.main(["--test", *ws, "--other", *ws, "--routes", "2", "--json", str(out),
                       "--cache-dir", str(tmp_path / "cache")])
    assert code == 2 and not out.exists() and not (tmp_path / "cache").exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--other" in err[0]


@pytest.mark.slow
def test_the_bits_are_counted_on_the_other_area_then_on_the_test_area(streetlearn_dir, osm_dir, tmp_path):
    ws = [str(streetlearn_dir / "wallstreet5k"), str(osm_dir / "manhattan_lower_financial_district.osm.pbf")]
    us = [str(streetlearn_dir / "unionsquare5k"), str(osm_dir / "manhattan_midtown_chelsea.osm.pbf")]
    out, md = tmp_path / "gap.json", tmp_path / "gap.md"
    assert study.main(["--test", *ws, "--other", *us, "--routes", "6", "--cells", "bits", "--quiet",
                       "--json", str(out), "--markdown", str(md)]) == 0
    result = json.loads(out.read_text())
    pair = result["cells"]["bits"]
    assert "fitted on unionsquare5k" in pair["transferred"]["bits_model"]
    assert "fitted on wallstreet5k" in pair["in_area"]["bits_model"]
    for run in pair.values():
        assert run["posterior_calibration"]["n"] == 6 * 40
        on_map = run["posterior_calibration_on_map"]
        assert on_map["n"] + on_map["left_out"] == 6 * 40
    assert "never a result" in result["in_area"] and "IN-AREA (leaks" in md.read_text()
