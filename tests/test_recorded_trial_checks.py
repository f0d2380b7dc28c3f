"""``trial --sequence``: what a recording cannot mean is refused or said, naming the file, row and column (issue 21).

A small hand-made city (tests/_osm_city.py) and walks along its streets,
written as sequence files: the same file twice, a step of 1e9 m, GPS fixes
55 km away, a BSD model that no file needs, a long run's viewer page.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_cli_reliability import one_line
from test_trial_design import LAT0, LON0, _latlon

from evaluation.cli import main
from evaluation.dense.design import CHOSEN_ELSEWHERE
from evaluation.dense.sequence_files import RecordedSequence, write_sequence
from maps.geodesy import haversine_m


def walk(path: Path, y: float = 100.0, shift_m: float = 0.0, shifted: int = 0) -> Path:
    """A walk east along the street at ``y``, one row every 10 m; the last ``shifted`` fixes moved ``shift_m`` north."""
    xy = np.column_stack([np.arange(8.0, 290.0, 10.0), np.full(29, y)])
    ll = _latlon(xy)
    d = np.concatenate([[0.0], haversine_m(ll[:-1], ll[1:])])
    if shifted:
        ll = ll.copy()
        ll[-shifted:, 0] += shift_m / 111_195.0
    rng = np.random.default_rng(0)
    seq = RecordedSequence(time_s=np.arange(len(xy)) * 7.0, bits=rng.integers(0, 2, (len(xy), 4)).astype(np.uint8),
                           heading_deg=np.full(len(xy), 90.0), distance_m=d, truth_latlon=ll)
    return write_sequence(path, seq)


@pytest.fixture(scope="module")
def city(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from _osm_city import write_city

    root = tmp_path_factory.mktemp("recorded")
    return {"root": root, "osm": write_city(root / "city.osm", LAT0, LON0), "cache": root / "cache"}


def trial(city: dict[str, Path], *extra: str) -> list[str]:
    return ["trial", "--osm", str(city["osm"]), "--no-smoothing", "--quiet", "--cache-dir", str(city["cache"]),
            *extra]


def test_the_same_file_twice_is_refused(city, tmp_path, capsys):
    w = walk(tmp_path / "walk.csv")
    (tmp_path / "again.csv").symlink_to(w)
    for second in (w, tmp_path / "again.csv"):
        code = main(trial(city, "--sequence", str(w), "--sequence", str(second), "--json", str(tmp_path / "t.json")))
        assert code == 2
        assert "given twice" in one_line(capsys.readouterr().err)
    assert not (tmp_path / "t.json").exists()


def test_a_step_longer_than_any_move_names_the_file_row_and_column(city, tmp_path, capsys):
    """Issue 21 case 12: distance_m = 1e9 on row 5 is named so, and --max-distance bounds the steps up front."""
    lines = walk(tmp_path / "walk.csv").read_text().splitlines()
    cells = lines[5].split(",")
    header = lines[0].split(",")
    cells[header.index("distance_m")] = "1e9"
    lines[5] = ",".join(cells)
    (tmp_path / "walk.csv").write_text("\n".join(lines) + "\n")
    out = str(tmp_path / "t.json")
    assert main(trial(city, "--sequence", str(tmp_path / "walk.csv"), "--json", out, "--max-distance", "60")) == 2
    assert one_line(capsys.readouterr().err) == (
        f"mapfilter trial: error: {tmp_path / 'walk.csv'}: row 5, column 'distance_m': a step of 1e+09 m is longer "
        "than --max-distance 60 m")
    assert main(trial(city, "--sequence", str(tmp_path / "walk.csv"), "--json", out)) == 2
    line = one_line(capsys.readouterr().err)
    assert "walk.csv: row 5, column 'distance_m': a step of 1e+09 m is longer than any move on the map" in line
    assert "--max-distance" in line and not (tmp_path / "t.json").exists()


def test_fixes_far_outside_the_extract_are_refused(city, tmp_path, capsys):
    far = walk(tmp_path / "far.csv", shift_m=55_000.0, shifted=15)  # 15 of 29 fixes 55 km north
    assert main(trial(city, "--sequence", str(far), "--json", str(tmp_path / "t.json"))) == 2
    line = one_line(capsys.readouterr().err)
    assert f"{far}: 15 of 29 GPS fixes (lat, lon) lie outside the map's extent" in line and "--osm" in line


def test_a_recorded_trial_says_what_the_user_needs(city, tmp_path, capsys):
    """A few fixes outside (counted), an unused --bsd-model (said), the design's origin, a thinned viewer page."""
    w = walk(tmp_path / "walk.csv", shift_m=55_000.0, shifted=2)
    (tmp_path / "bsd.pt").write_bytes(b"not even a checkpoint")
    out, html = tmp_path / "t.json", tmp_path / "walk.html"
    assert main(trial(city, "--sequence", str(w), "--bsd-model", str(tmp_path / "bsd.pt"), "--json", str(out),
                      "--html", str(html), "--html-max-steps", "10")) == 0
    printed = capsys.readouterr().out
    p = json.loads(out.read_text())
    assert p["design_chosen_on"] == CHOSEN_ELSEWHERE and f"design: {CHOSEN_ELSEWHERE}" in printed
    assert p["gps_fixes_outside_map"] == {"walk": 2}
    assert "note: walk: 2 GPS fixes outside the map's extent" in printed
    assert f"note: --bsd-model {tmp_path / 'bsd.pt'} is not used: every sequence gives its bits" in printed
    assert "10 of 29 observations" in printed and "MB" in printed
    page = html.read_text()
    data = json.loads(page.split('<script id="trial-data" type="application/json">')[1].split("</script>")[0])
    assert data["n"] == 10 and data["n_observations"] == 29 and data["observations"][-1] == 29
