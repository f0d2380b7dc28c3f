"""The long dense-trial studies check their paths before any work: a missing input is one error, exit 2."""

from __future__ import annotations

import pytest

from evaluation.studies import trial_report, whole_city


@pytest.mark.parametrize("main, argv, flag", [
    (whole_city.main, ["--dataset", "{d}", "--osm", "{d}/none.pbf", "--calibrate-on", "{d}", "{d}"], "--osm"),
    (whole_city.main, ["--dataset", "{d}/none", "--osm", "{f}", "--calibrate-on", "{d}", "{d}"], "--dataset"),
    (whole_city.main, ["--dataset", "{d}", "--osm", "{f}", "--calibrate-on", "{d}", "{d}", "--routes", "0"],
     "--routes"),
    (trial_report.main, ["--dev", "{d}", "{d}/none.pbf", "--test", "{d}", "{f}"], "--dev"),
    (trial_report.main, ["--dev", "{d}", "{f}", "--test", "{d}", "{f}", "--particles", "-3"], "--particles"),
])
def test_a_bad_argument_is_refused_before_any_work(tmp_path, capsys, main, argv, flag):
    extract = tmp_path / "city.osm.pbf"
    extract.write_bytes(b"")
    out = tmp_path / "out.json"
    args = [a.format(d=tmp_path, f=extract) for a in argv] + ["--json", str(out)]
    assert main(args) == 2
    assert flag in capsys.readouterr().err
    assert not out.exists()
