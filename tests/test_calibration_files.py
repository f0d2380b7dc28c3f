"""Calibration files: a user's specs fitted on a map and applied by evaluate; bad files are one line, exit 2.

Also: the reliability metrics by hand, and the posterior ``evaluate`` reports
(``per_step``, ``posterior_calibration``, the reliability diagram beside ``--plot``).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from evaluation.calibration.command import main as calibration_main
from evaluation.calibration.reliability import plot_reliability, posterior_calibration, reliability_bins
from evaluation.cli import main
from maps.errors import DataError
from maps.synthetic import synthetic_city


@pytest.fixture(scope="module")
def city_map(tmp_path_factory):
    path = tmp_path_factory.mktemp("maps") / "city.npz"
    synthetic_city(seed=0).save(path)
    return path


def test_reliability_by_hand(tmp_path):
    p = np.array([0.05, 0.05, 0.55, 0.55, 0.95, 0.95, 0.95, 0.995])
    c = np.array([0, 0, 1, 0, 1, 1, 0, 1], dtype=bool)
    r = posterior_calibration(p, c)
    # bins: [0, .1): p .05, acc 0 (gap .05, 2/8); [.5, .6): p .55, acc .5 (gap .05, 2/8); [.9, 1]: p .96125, acc .75
    assert r["ece"] == pytest.approx(2 / 8 * 0.05 + 2 / 8 * 0.05 + 4 / 8 * abs(0.75 - 0.96125), abs=1e-6)
    assert r["brier"] == pytest.approx(float(np.mean((p - c) ** 2)), abs=1e-6)
    assert r["at_0.9"] == {"count": 4, "accuracy": 0.75} and r["at_0.99"] == {"count": 1, "accuracy": 1.0}
    bins = reliability_bins(p, c)
    assert bins["count"] == [2, 0, 0, 0, 0, 2, 0, 0, 0, 4] and math.isnan(bins["accuracy"][1])
    assert r["bins"]["accuracy"][1] is None  # JSON: an empty bin has no accuracy
    with pytest.raises(DataError, match="in \\[0, 1\\]"):
        posterior_calibration([0.5, 1.5], [True, False])
    with pytest.raises(DataError, match="one shape"):
        posterior_calibration([0.5], [True, False])
    plot_reliability({"a": r}, "test", tmp_path / "r.png")
    assert (tmp_path / "r.png").stat().st_size > 1000


def test_evaluate_reports_the_posterior_and_its_reliability(city_map, tmp_path):
    out, plot = tmp_path / "e.json", tmp_path / "e.png"
    assert main(["evaluate", "--map", str(city_map), "--method", "bayes", "--turns", "binary", "--routes", "30",
                 "--length", "12", "--json", str(out), "--plot", str(plot)]) == 0
    payload = json.loads(out.read_text())
    est, prob = np.array(payload["per_step"]["estimate"]), np.array(payload["per_step"]["probability"])
    assert est.shape == prob.shape == (30, 12) and np.all((prob > 0) & (prob <= 1))
    cal = payload["posterior_calibration"]
    assert {"ece", "brier", "at_0.9", "at_0.99", "bins", "n"} <= set(cal) and cal["n"] == 360
    assert (tmp_path / "e_reliability.png").is_file()
    assert main(["evaluate", "--map", str(city_map), "--method", "hamming", "--turns", "binary", "--routes", "5",
                 "--length", "6", "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert payload["per_step"]["probability"] is None and payload["posterior_calibration"] is None


def test_a_user_spec_fitted_on_a_map_and_applied_by_evaluate(city_map, tmp_path, capsys):
    cal = tmp_path / "cal.json"
    specs = ["--observations", "bsd", "--observations", 'compass:{"sigma_deg": 20}']
    assert calibration_main(["fit", "--map", str(city_map), *specs, "--turns", "binary", "--alpha", "0.75",
                             "--q", "0.92", "--routes", "80", "--length", "15", "--seed", "1", "--out", str(cal)]) == 0
    content = json.loads(cal.read_text())
    fitted = {e["spec"]: e["parameters"] for e in content["observations"]}
    assert abs(fitted["bsd"]["q"] - 0.75) < 0.05  # the users' accuracy, from a filter started at 0.92
    assert abs(fitted['compass:{"sigma_deg": 20}']["sigma_deg"] - 20.0) < 5.0
    assert content["turns"]["parameters"]["eps"] == 0.0  # simulated turns are exact: the hard constraint
    assert content["fit"]["converged"] is True and "log posterior" in content["score"]
    out = tmp_path / "e.json"
    assert main(["evaluate", "--map", str(city_map), "--method", "bayes", "--turns", "binary", "--routes", "20",
                 "--length", "15", *specs, "--q", "0.92", "--calibration-file", str(cal), "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert payload["calibration_file"] == str(cal)
    assert any(f"q={fitted['bsd']['q']:g}" in m for m in payload["filter_models"])
    capsys.readouterr()
    # the very users it was fitted on: refused
    assert main(["evaluate", "--map", str(city_map), "--method", "bayes", "--turns", "binary", "--routes", "20",
                 "--length", "15", "--seed", "1", *specs, "--calibration-file", str(cal)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "very virtual users" in err[0] and str(cal) in err[0]
    # specs that do not match the file, and values that are NaN or out of range: one line naming file and parameter
    assert main(["evaluate", "--map", str(city_map), "--method", "bayes", "--routes", "5", "--length", "6",
                 "--observations", "bsd", "--calibration-file", str(cal)]) == 2
    assert "do not match" in capsys.readouterr().err
    for value, word in ((float("nan"), "q = nan"), (1.7, "q = 1.7")):
        bad = json.loads(cal.read_text())
        bad["observations"][0]["parameters"]["q"] = value
        path = tmp_path / "bad.json"
        path.write_text(json.dumps(bad))
        assert main(["evaluate", "--map", str(city_map), "--method", "bayes", "--routes", "5", "--length", "6",
                     *specs, "--calibration-file", str(path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and str(path) in err[0] and word in err[0], err
    bad = json.loads(cal.read_text())
    bad["observations"][1]["parameters"] = {"sigma": 3.0}
    path.write_text(json.dumps(bad))
    assert main(["evaluate", "--map", str(city_map), "--method", "bayes", "--routes", "5", "--length", "6",
                 *specs, "--calibration-file", str(path)]) == 2
    assert "no free parameter 'sigma'" in capsys.readouterr().err


@pytest.mark.slow
def test_streetlearn_calibration_file_checks(streetlearn_dir, tmp_path, capsys):
    """A StreetLearn calibration file with a NaN, an out-of-range value or an unknown parameter: exit 2, one line."""
    from evaluation.calibration.command import SHIPPED_PATH

    content = json.loads(SHIPPED_PATH.read_text())
    fit = next(f for f in content["fits"] if f["name"] == "wallstreet5k")
    cases = [("sources", "bsd:resnet18", {"temperature": float("nan")}, "temperature = nan"),
             ("sources", "bsd:resnet18", {"temperature": 3.0}, "temperature = 3.0"),
             ("sources", "bsd:resnet18", {"temp": 0.5}, "no free parameter 'temp'"),
             ("sources", "es:s1", {"scale": -1.0}, "scale = -1.0")]
    for group, source, params, word in cases:
        bad = json.loads(json.dumps(content))
        entry = next(f for f in bad["fits"] if f["name"] == fit["name"])
        entry.setdefault("through_filter", {}).setdefault(group, {})[source] = {"parameters": params}
        path = tmp_path / "bad.json"
        path.write_text(json.dumps(bad))
        obs = source
        assert main(["evaluate", "--dataset", str(streetlearn_dir / "unionsquare5k"), "--observations", obs,
                     "--method", "bayes", "--turns", "binary", "--routes", "3", "--calibration-file", str(path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and str(path) in err[0] and word in err[0], err
    bad = json.loads(json.dumps(content))
    next(f for f in bad["fits"] if f["name"] == fit["name"])["embedding_distance"] = {"es:s1": "sideways"}
    path.write_text(json.dumps(bad))
    assert main(["evaluate", "--dataset", str(streetlearn_dir / "unionsquare5k"), "--observations", "es:s1",
                 "--method", "bayes", "--routes", "3", "--calibration-file", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "embedding_distance" in err[0], err
    path.write_text("{not json")
    assert main(["evaluate", "--dataset", str(streetlearn_dir / "unionsquare5k"), "--method", "bayes",
                 "--routes", "3", "--calibration-file", str(path)]) == 2
    assert "not a readable calibration file" in capsys.readouterr().err
    # a file whose only fit saw the evaluated area: no usable fit, refused
    own = json.loads(json.dumps(content))
    own["fits"] = [f for f in own["fits"] if f["name"] == "unionsquare5k"]
    path.write_text(json.dumps(own))
    assert main(["evaluate", "--dataset", str(streetlearn_dir / "unionsquare5k"), "--method", "bayes",
                 "--routes", "3", "--calibration-file", str(path)]) == 2
    assert "leaves out the panoramas of unionsquare5k" in capsys.readouterr().err


@pytest.mark.slow
def test_the_shipped_fit_is_what_the_command_makes(streetlearn_dir):
    """The shipped wallstreet5k fit of ES s1 + BSD (counted models, turn error, both single fits, the joint
    exponents) is what ``python -m evaluation.calibration`` makes with the code as it stands: a change of the
    fit that is not followed by regenerating the file (as happened once, Nelder-Mead to Powell) fails here."""
    from evaluation.calibration.command import SHIPPED_PATH
    from evaluation.calibration.streetlearn_fit import fit_file_content

    shipped = next(f for f in json.loads(SHIPPED_PATH.read_text())["fits"] if f["name"] == "wallstreet5k")
    made = fit_file_content(streetlearn_dir / "wallstreet5k", "fused:es:s1+bsd:resnet18", progress=False)["fits"][0]
    assert made["embedding_scale"]["es:s1"] == pytest.approx(shipped["embedding_scale"]["es:s1"], rel=1e-9)
    for key in ("tpr", "tnr", "raw_p1"):
        assert np.allclose(made["bsd"]["resnet18"][key], shipped["bsd"]["resnet18"][key], rtol=1e-9)
    tf, ref = made["through_filter"], shipped["through_filter"]
    assert tf["turns"]["parameters"] == pytest.approx(ref["turns"]["parameters"], abs=1e-6)
    for source in ("bsd:resnet18", "es:s1"):
        assert tf["sources"][source]["parameters"] == pytest.approx(ref["sources"][source]["parameters"], rel=1e-4)
    joint, ref_joint = tf["joint"]["bsd:resnet18+es:s1"], ref["joint"]["bsd:resnet18+es:s1"]
    assert joint["exponents"] == pytest.approx(ref_joint["exponents"], rel=1e-3)
    assert joint["fit"]["converged"] and ref_joint["fit"]["converged"]


def test_embedding_distance_read_from_a_streetlearn_calibration_file():
    """A fit that says its embedding kernel is relative gets it; a file from before (no entry) is absolute;
    any other word is one error naming the file and the field."""
    from evaluation.calibration.shipped import parse_calibrations

    fit = {"name": "a", "areas": ["a"], "bsd": {}, "embedding_scale": {"es:s1": 0.8, "es:s2": 9.0},
           "embedding_distance": {"es:s1": "relative"}}
    content = {"format": "mapfilter-streetlearn-calibration/2", "fingerprints": {"a": {}}, "fits": [fit]}
    (calib,) = parse_calibrations(content, "f.json")
    assert calib.relative_embedding("es:s1") and not calib.relative_embedding("es:s2")
    del fit["embedding_distance"]
    assert not parse_calibrations(content, "f.json")[0].relative_embedding("es:s1")
    fit["embedding_distance"] = {"es:s1": "nearest"}
    with pytest.raises(DataError, match=r"f.json: fits\[a\].embedding_distance"):
        parse_calibrations(content, "f.json")
