"""Sequence files: every bad input is one line naming the file, row and column; round trips; the StreetLearn converter."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path

from evaluation.dense.sequence_files import (
    RecordedSequence,
    read_sequence,
    read_sequences,
    streetlearn_to_sequences,
    write_sequence,
)
from maps.errors import DataError

GOOD_CSV = """time,front,right,back,left,heading_deg,distance_m,lat,lon
0,1,0,0,1,90,,51.5,-0.1
7.5,0,0,1,1,92.5,10.4,51.5,-0.09985
15,0,1,0,0,359.9,10.6,51.50001,-0.0997
"""


def _write(tmp_path: Path, text: str, name: str = "walk.csv") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _csv_with(tmp_path: Path, row: int, column: str, value: str) -> Path:
    """GOOD_CSV with one cell replaced (row: 1-based data row)."""
    lines = GOOD_CSV.strip().splitlines()
    header = lines[0].split(",")
    cells = lines[row].split(",")
    cells[header.index(column)] = value
    lines[row] = ",".join(cells)
    return _write(tmp_path, "\n".join(lines) + "\n")


def test_read_good_csv(tmp_path: Path) -> None:
    seq = read_sequence(_write(tmp_path, GOOD_CSV))
    assert seq.n_steps == 3 and seq.name == "walk" and seq.image_paths is None
    assert seq.bits.tolist() == [[1, 0, 0, 1], [0, 0, 1, 1], [0, 1, 0, 0]] and seq.bits.dtype == np.uint8
    assert seq.time_s.tolist() == [0.0, 7.5, 15.0] and seq.heading_deg[2] == 359.9
    assert seq.distance_m.tolist() == [0.0, 10.4, 10.6] and seq.odometry_m.tolist() == [10.4, 10.6]
    assert seq.truth_latlon[1].tolist() == [51.5, -0.09985]


def test_minimal_jsonl_with_bits_string_and_list(tmp_path: Path) -> None:
    p = _write(tmp_path, '{"time": 0, "bits": "1001"}\n\n{"time": 1.5, "bits": [0, 1, 1, 0]}\n', "w.jsonl")
    seq = read_sequence(p)
    assert seq.bits.tolist() == [[1, 0, 0, 1], [0, 1, 1, 0]]
    assert seq.heading_deg is None and seq.distance_m is None and seq.truth_latlon is None


def test_images_relative_to_the_file(tmp_path: Path) -> None:
    (tmp_path / "img").mkdir()
    for v in ("f", "r", "b", "l"):
        (tmp_path / "img" / f"0_{v}.jpg").write_bytes(b"x")
    csv_text = "time,front_image,right_image,back_image,left_image\n0,img/0_f.jpg,img/0_r.jpg,img/0_b.jpg,img/0_l.jpg\n"
    seq = read_sequence(_write(tmp_path, csv_text))
    assert seq.bits is None and seq.image_paths[0][1] == tmp_path / "img" / "0_r.jpg"
    js = '{"time": 0, "images": ["img/0_f.jpg", "img/0_r.jpg", "img/0_b.jpg", "img/0_l.jpg"]}\n'
    assert read_sequence(_write(tmp_path, js, "v.jsonl")).image_paths == seq.image_paths
    with pytest.raises(DataError, match=r"walk\.csv: row 1, column 'back_image': image not found: .*0_x\.jpg"):
        read_sequence(_write(tmp_path, csv_text.replace("0_b.jpg", "0_x.jpg")))


@pytest.mark.parametrize(("row", "column", "value", "message"), [
    (2, "time", "abc", "expected a number, got 'abc'"),
    (2, "time", "nan", "expected a finite number, got 'nan'"),
    (3, "time", "5", r"time goes backwards \(5 after 7.5\)"),
    (1, "front", "2", "expected a bit 0 or 1, got '2'"),
    (2, "left", "0.5", "expected a bit 0 or 1, got '0.5'"),
    (3, "right", "", "missing value"),
    (2, "heading_deg", "360", r"expected compass degrees in \[0, 360\), got 360"),
    (1, "heading_deg", "-1", "expected compass degrees"),
    (3, "distance_m", "-0.5", "expected a distance >= 0 metres, got -0.5"),
    (2, "distance_m", "inf", "expected a finite number"),
    (2, "lat", "91", r"expected degrees in \[-90, 90\], got 91"),
    (3, "lon", "-181", r"expected degrees in \[-180, 180\], got -181"),
    (1, "lon", "NaN", "expected a finite number"),
])
def test_bad_cell_is_one_line_naming_file_row_column(tmp_path: Path, row: int, column: str, value: str,
                                                    message: str) -> None:
    p = _csv_with(tmp_path, row, column, value)
    with pytest.raises(DataError, match=message) as info:
        read_sequence(p)
    text = str(info.value)
    assert "\n" not in text and text.startswith(f"{p}: row {row}, column {column!r}: ")


@pytest.mark.parametrize(("drop", "column"), [("time", "time"), ("back", "back"), ("lon", "lon"), ("lat", "lat")])
def test_missing_column(tmp_path: Path, drop: str, column: str) -> None:
    lines = [line.split(",") for line in GOOD_CSV.strip().splitlines()]
    k = lines[0].index(drop)
    p = _write(tmp_path, "\n".join(",".join(c for i, c in enumerate(cells) if i != k) for cells in lines) + "\n")
    with pytest.raises(DataError, match=rf"{p}: header, column '{column}': missing column"):
        read_sequence(p)


def test_no_observation_columns_and_unknown_columns(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="column 'front': missing column: give the observed bits"):
        read_sequence(_write(tmp_path, "time,lat,lon\n0,51.5,-0.1\n"))
    with pytest.raises(DataError, match="column 'heading': unknown column"):
        read_sequence(_write(tmp_path, "time,front,right,back,left,heading\n0,1,0,0,1,90\n"))
    with pytest.raises(DataError, match="column 'time': appears twice"):
        read_sequence(_write(tmp_path, "time,time,front,right,back,left\n0,0,1,0,0,1\n"))


@pytest.mark.parametrize(("text", "message"), [
    ("", "empty file"),
    ("time,front,right,back,left\n", "no data rows"),
    ("time,front,right,back,left\n0,1,0,0,1,7\n", "row 1: 6 values but the header has 5 columns"),
    ("time,front,right,back,left\n0,1,0,0\n", "row 1, column 'left': missing value"),
])
def test_broken_csv(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(DataError, match=message):
        read_sequence(_write(tmp_path, text))


@pytest.mark.parametrize(("lines", "message"), [
    (['{"time": 0, "bits": "1001"}', '{"time": 1, "bits": "10"}'], r"row 2, column 'bits': expected 4 bits"),
    (['{"time": 0, "bits": "1001"}', '{"time": 1}'], "row 2, column 'front': missing"),
    (['{"time": 0, "bits": "1001"}', 'not json'], "row 2: not a JSON object"),
    (['{"time": 0, "bits": "1001"}', '[1, 2]'], "row 2: expected a JSON object, got list"),
    (['{"time": 0, "bits": "1001"}', '{"time": null, "bits": "1001"}'], "row 2, column 'time': missing value"),
    (['{"time": 0, "bits": "1001"}', '{"time": "x", "bits": "1001"}'], "row 2, column 'time': expected a number"),
    (['{"time": 0, "bits": "1001"}', '{"time": true, "bits": "1001"}'], "row 2, column 'time': expected a number"),
    (['{"time": 0, "bits": "1201"}'], "row 1, column 'right': expected a bit 0 or 1, got '2'"),
    (['{"time": 0, "bits": [1, 0, 0, true]}'], "row 1, column 'left': expected a bit 0 or 1, got True"),
    (['{"time": 0, "bits": "1001", "front": 1}'], "row 1, column 'bits': give either"),
    (['{"time": 0, "bits": "1001", "speed": 1}'], "row 1, column 'speed': unknown column"),
    (['{"time": 0, "bits": "1001"}', '{"time": 1, "bits": "1001", "lat": 5}'], "row 2, column 'lat': not in the"),
    (['{"time": 2, "bits": "1001"}', '{"time": 1, "bits": "1001"}'], "row 2, column 'time': time goes backwards"),
])
def test_broken_jsonl(tmp_path: Path, lines: list[str], message: str) -> None:
    p = _write(tmp_path, "\n".join(lines) + "\n", "r.jsonl")
    with pytest.raises(DataError, match=message) as info:
        read_sequence(p)
    assert str(info.value).startswith(f"{p}: ") and "\n" not in str(info.value)


def test_file_level_errors(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="unknown sequence format"):
        read_sequence(_write(tmp_path, GOOD_CSV, "walk.txt"))
    with pytest.raises(DataError, match="not found"):
        read_sequence(tmp_path / "absent.csv")
    (tmp_path / "latin.csv").write_bytes(b"time,front,right,back,left\n0,1,0,0,1 \xe9\n")
    with pytest.raises(DataError, match="not UTF-8"):
        read_sequence(tmp_path / "latin.csv")
    with pytest.raises(DataError, match="absent.csv"):
        read_sequences([_write(tmp_path, GOOD_CSV), tmp_path / "absent.csv"])


@pytest.mark.parametrize("suffix", [".csv", ".jsonl"])
def test_round_trip_is_exact(tmp_path: Path, suffix: str) -> None:
    rng = np.random.default_rng(0)
    n = 25
    imgs = tmp_path / "views"
    imgs.mkdir()
    paths = []
    for i in range(n):
        row = []
        for v in "frbl":
            p = imgs / f"{i}_{v}.png"
            p.write_bytes(b"x")
            row.append(p)
        paths.append(tuple(row))
    seq = RecordedSequence(time_s=np.cumsum(rng.uniform(0, 9, n)), bits=rng.integers(0, 2, (n, 4)).astype(np.uint8),
                           image_paths=paths, heading_deg=rng.uniform(0, 360, n),
                           distance_m=np.concatenate([[0.0], rng.uniform(0, 15, n - 1)]),
                           truth_latlon=np.column_stack([51.5 + rng.normal(0, 1e-3, n), -0.1 + rng.normal(0, 1e-3, n)]))
    target = write_sequence(tmp_path / f"route{suffix}", seq)
    assert "views/0_f.png" in target.read_text()  # written relative to the file's folder
    back = read_sequence(target)
    for name in ("time_s", "bits", "heading_deg", "distance_m", "truth_latlon"):
        assert np.array_equal(getattr(back, name), getattr(seq, name)), name  # bit for bit
    assert back.image_paths == paths and back.name == "route"
    if suffix == ".jsonl":
        assert json.loads(target.read_text().splitlines()[0])["bits"] == "".join(map(str, seq.bits[0]))


def test_writer_refuses_misshaped(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="neither bits nor image paths"):
        write_sequence(tmp_path / "x.csv", RecordedSequence(time_s=np.zeros(2)))
    with pytest.raises(DataError, match="heading_deg"):
        write_sequence(tmp_path / "x.csv", RecordedSequence(time_s=np.zeros(2), bits=np.zeros((2, 4)),
                                                            heading_deg=np.zeros(3)))
    with pytest.raises(DataError, match="unknown sequence format"):
        write_sequence(tmp_path / "x.txt", RecordedSequence(time_s=np.zeros(2), bits=np.zeros((2, 4))))
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_streetlearn_routes_convert(tmp_path: Path) -> None:
    from maps.geodesy import haversine_m
    from maps.streetlearn import StreetLearnArea

    area = StreetLearnArea(shared_path("streetlearn", "unionsquare5k"))
    files = streetlearn_to_sequences(area, "bsd:resnet18", tmp_path / "seq", routes=[0, 7, 499])
    assert [f.name for f in files] == [f"unionsquare5k-resnet18-route{r:03d}.csv" for r in (0, 7, 499)]
    cnn = area.observations("bsd:resnet18").query
    for r, f in zip((0, 7, 499), files):
        seq = read_sequence(f)
        idx = area.test_routes[r]
        assert seq.n_steps == 40
        assert np.array_equal(seq.bits, cnn[idx])  # the real CNN bits, in route order
        assert np.array_equal(seq.heading_deg, area.graph.heading[idx])  # gsv_yaw: heading of travel
        assert np.array_equal(seq.truth_latlon, area.latlon[idx])
        steps = haversine_m(area.latlon[idx][:-1], area.latlon[idx][1:])
        assert np.array_equal(seq.odometry_m, steps) and seq.distance_m[0] == 0.0
        assert 3.0 < np.median(steps) < 30.0  # panoramas are metres apart, not degrees
        assert seq.time_s[-1] == pytest.approx(steps.sum() / 1.4)
    jl = streetlearn_to_sequences(area, "bsd:alexnet", tmp_path / "jl", routes=[3], fmt="jsonl")
    assert np.array_equal(read_sequence(jl[0]).bits, area.observations("bsd:alexnet").query[area.test_routes[3]])
    with pytest.raises(DataError, match="routes"):
        streetlearn_to_sequences(area, "bsd:resnet18", tmp_path / "bad", routes=[500])
    with pytest.raises(DataError, match="bsd:<net>"):
        streetlearn_to_sequences(area, "es:s1", tmp_path / "bad")
    assert not (tmp_path / "bad").exists()


def test_jsonl_first_row_may_leave_out_the_distance(tmp_path: Path) -> None:
    """Issue 21 case 11: the docs say the first row's distance_m may be missing; so it may in JSON Lines too."""
    rows = ['{"time": 0, "bits": "1001"}', '{"time": 1, "bits": "0110", "distance_m": 4.5}',
            '{"time": 2, "bits": "0000", "distance_m": 5}']
    seq = read_sequence(_write(tmp_path, "\n".join(rows) + "\n", "w.jsonl"))
    assert seq.distance_m.tolist() == [0.0, 4.5, 5.0]
    with pytest.raises(DataError, match=r"row 3, column 'distance_m': missing \(the first row has it\)"):
        read_sequence(_write(tmp_path, "\n".join([rows[0], rows[1], '{"time": 2, "bits": "0000"}']), "w.jsonl"))
    with pytest.raises(DataError, match=r"row 3, column 'distance_m': not in the first row"):
        read_sequence(_write(tmp_path, "\n".join([rows[0], '{"time": 1, "bits": "0110"}', rows[2]]), "w.jsonl"))


@pytest.mark.parametrize("line, message", [
    ('{"time": 5.7, "bits": ' + "[" * 100_000 + "}", "row 2: not a JSON object this reader can read: nested too deep"),
    ('{"time": 1' + "0" * 5000 + ', "bits": "0000"}', "row 2: not a JSON object this reader can read"),
])
def test_jsonl_rows_too_deep_or_too_long_to_read_are_row_errors(tmp_path: Path, line: str, message: str) -> None:
    """Issue 21 case 5: a row of 100,000 nested brackets is bad input naming the file and the row, not a bug."""
    with pytest.raises(DataError, match=message):
        read_sequence(_write(tmp_path, '{"time": 0, "bits": "1001"}\n' + line + "\n", "w.jsonl"))
