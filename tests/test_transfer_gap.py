"""The transfer-gap study: the in-area bound is the area's own fit, labelled as leaking, beside the transferred fit."""

from __future__ import annotations

import json

import pytest

from evaluation.calibration.shipped import shipped_calibrations
from evaluation.studies import transfer_gap
from maps.errors import DataError
from maps.streetlearn import StreetLearnArea


def test_the_in_area_bound_is_the_fit_made_on_that_area_alone(streetlearn_dir):
    fits = shipped_calibrations()
    for name in ("unionsquare5k", "wallstreet5k"):
        area = StreetLearnArea(streetlearn_dir / name)
        assert transfer_gap.in_area_fit(area, fits).areas == (name,)  # never the pooled fit, which saw both
        others = [c for c in fits if c.areas != (name,)]
        with pytest.raises(DataError, match=f"no shipped calibration was fitted on {name}'s panoramas alone"):
            transfer_gap.in_area_fit(area, others)


def test_goals_read_off_a_run():
    run = {"ece": 0.031, "at_0.99": {"accuracy": 0.995, "count": 10}}
    assert transfer_gap.goals(run) == {"ece_at_most_0.03": False, "right_at_p_0.99_at_least_99": True}
    run = {"ece": 0.02, "at_0.99": {"accuracy": None, "count": 0}}
    assert transfer_gap.goals(run) == {"ece_at_most_0.03": True, "right_at_p_0.99_at_least_99": True}


@pytest.mark.slow
def test_each_area_is_run_with_the_other_areas_fit_and_with_its_own(streetlearn_dir, tmp_path, capsys):
    areas = [str(streetlearn_dir / a) for a in ("unionsquare5k", "wallstreet5k")]
    out = tmp_path / "gap.json"
    assert transfer_gap.main([*areas, "--sources", "es:s1", "--routes", "10", "--json", str(out),
                              "--markdown", str(tmp_path / "gap.md")]) == 0
    result = json.loads(out.read_text())
    assert "never a result" in result["in_area"]
    for name, other in (("unionsquare5k", "wallstreet5k"), ("wallstreet5k", "unionsquare5k")):
        pair = result["areas"][name]["runs"]["es:s1"]
        assert pair["transferred"]["calibration"].startswith(f"{other} (fitted on {other};")  # the leakage rule's
        assert pair["in_area"]["calibration"].startswith(f"{name} (fitted on {name};")
        assert pair["transferred"]["ece"] != pair["in_area"]["ece"]  # two different fits were applied
    assert "IN-AREA (leaks" in (tmp_path / "gap.md").read_text()


def test_a_source_an_area_lacks_is_refused_before_any_run(streetlearn_dir, tmp_path, capsys):
    out = tmp_path / "gap.json"
    code = transfer_gap.main([str(streetlearn_dir / "unionsquare5k"), "--sources", "es:s1,bsd:nonet",
                              "--json", str(out)])
    assert code == 2 and not out.exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bsd:nonet" in err[0]
