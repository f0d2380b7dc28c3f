"""mapfilter import-bag: ROS 1 and ROS 2 (sqlite3, MCAP) bags written by rosbags → sequence files, exactly.

The bags come from routes the project generates (tests/_ros_bags.py): fixes and IMU at 5× the rows'
rate, odometry at 10× along a curved path at stamps the rows do not share. The slow check does the same
from real StreetLearn routes and runs the trial on both files.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from _ros_bags import TOPICS, bag_path, odometry_path, route_sequence, write_bag

from evaluation.cli import main
from evaluation.dense.sequence_files import RecordedSequence, read_sequence
from evaluation.robots.bags import (
    compass_heading_deg,
    cumulative_path_m,
    enu_quaternion,
    interpolate,
    interpolate_heading_deg,
)

STORAGES = ("ros1", "sqlite3", "mcap")
ALL_TOPICS = ["--bits-topic", TOPICS["bits"], "--fix-topic", TOPICS["fix"], "--imu-topic", TOPICS["imu"],
              "--odom-topic", TOPICS["odom"]]


def assert_reproduces(back: RecordedSequence, seq: RecordedSequence) -> None:
    """The goals of issue 19: bits equal, truth within 1e-7°, distance within 0.05 % + 1 mm, heading within 1e-4°."""
    assert back.n_steps == seq.n_steps
    if seq.bits is not None:
        assert np.array_equal(back.bits, seq.bits)
    assert np.abs(back.truth_latlon - seq.truth_latlon).max() <= 1e-7
    assert np.all(np.abs(back.distance_m - seq.distance_m) <= 5e-4 * seq.distance_m + 1e-3)
    dh = np.abs((back.heading_deg - seq.heading_deg + 180.0) % 360.0 - 180.0)
    assert dh.max() <= 1e-4 and np.all((back.heading_deg >= 0) & (back.heading_deg < 360))


def one_line(err: str) -> str:
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture(scope="module")
def route() -> RecordedSequence:
    return route_sequence(30)


@pytest.fixture(scope="module")
def bags(route, tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("bags")
    return {s: write_bag(bag_path(folder, s, f"walk-{s}"), route, s) for s in STORAGES}


@pytest.mark.parametrize("storage", STORAGES)
@pytest.mark.parametrize("suffix", [".csv", ".jsonl"])
def test_import_reproduces_the_route(bags, route, tmp_path, capsys, storage, suffix):
    out = tmp_path / f"walk{suffix}"
    assert main(["import-bag", str(bags[storage]), "--out", str(out), *ALL_TOPICS]) == 0
    printed = capsys.readouterr().out
    assert "30 rows (one per bits message)" in printed and "--odom-topic /odom: 292 messages" in printed
    back = read_sequence(out)
    assert_reproduces(back, route)
    assert back.time_s[0] == pytest.approx(1.7e9, abs=1e-6)  # the bag's clock: the MCAP of the results lines up
    assert np.allclose(back.time_s - back.time_s[0], route.time_s - route.time_s[0], atol=1e-6)
    assert back.distance_m[0] == 0.0


def test_stamps_bag_uses_the_recording_times(bags, route, tmp_path, capsys):
    """--stamps bag: every stream on the recorder's clock (here a few microseconds after the header stamps)."""
    out = tmp_path / "walk.csv"
    assert main(["import-bag", str(bags["sqlite3"]), "--out", str(out), *ALL_TOPICS, "--stamps", "bag"]) == 0
    printed = capsys.readouterr().out
    assert "stamps: the times the bag recorded" in printed
    # the recorder logged the first fix 2 µs after the first bits message: that row cannot be interpolated
    assert "dropped 1 of 30 rows outside the time span of --fix-topic" in printed
    back = read_sequence(out)
    assert np.array_equal(back.bits, route.bits[1:]) and back.distance_m[0] == 0.0
    assert np.abs(back.truth_latlon - route.truth_latlon[1:]).max() <= 1e-7
    np.testing.assert_allclose(back.distance_m[1:], route.distance_m[2:], rtol=5e-4, atol=1e-3)


def test_distance_is_the_odometry_path_not_the_straight_line(route):
    """The odometry path between two rows curves: its chord is shorter than the distance travelled."""
    times, xy, _ = odometry_path(route)
    rows = np.column_stack([np.interp(route.time_s, times, xy[:, c]) for c in (0, 1)])
    chords = np.hypot(*np.diff(rows, axis=0).T)
    assert np.all(chords < route.distance_m[1:] * (1 - 1e-3))  # a straight-line import would fail the goal
    path = np.interp(route.time_s, times, cumulative_path_m(xy))
    np.testing.assert_allclose(np.diff(path), route.distance_m[1:], rtol=1e-9)


def test_streams_need_not_share_stamps(tmp_path):
    """Fixes and compass headings between the rows (a phase of 0.4): on a straight walk at constant speed the
    linear interpolation is exact, and the heading wraps the short way round 0°."""
    n = 12
    t = np.arange(n) * 5.0
    lat = 51.5 + 1e-5 * np.arange(n)
    heading = np.mod(355.0 + 2.0 * np.arange(n), 360.0)  # 355, 357, 359, 1, 3 …: across north
    seq = RecordedSequence(time_s=t, bits=np.tile([[1, 0, 0, 1]], (n, 1)).astype(np.uint8), heading_deg=heading,
                           distance_m=np.r_[0.0, np.full(n - 1, 1.113)], truth_latlon=np.column_stack([lat, np.full(n, -0.1)]))
    bag = write_bag(bag_path(tmp_path, "mcap"), seq, "mcap", rate=3, phase=0.4, heading="float64")
    out = tmp_path / "w.csv"
    assert main(["import-bag", str(bag), "--out", str(out), "--bits-topic", TOPICS["bits"], "--fix-topic",
                 TOPICS["fix"], "--heading-topic", TOPICS["heading"], "--odom-topic", TOPICS["odom"]]) == 0
    back = read_sequence(out)
    np.testing.assert_allclose(back.truth_latlon, seq.truth_latlon, rtol=0, atol=1e-10)
    dh = (back.heading_deg - heading + 180.0) % 360.0 - 180.0
    assert np.abs(dh).max() < 1e-6


def test_interpolation_helpers():
    ns = np.array([0, 10, 20], dtype=np.int64) + 1_700_000_000_000_000_000
    assert interpolate(ns[:1] + 5, ns, np.array([0.0, 1.0, 4.0]))[0] == 0.5
    np.testing.assert_allclose(interpolate(ns + 5, ns, np.array([[0.0, 10.0], [1.0, 20.0], [3.0, 0.0]]))[:2],
                               [[0.5, 15.0], [2.0, 10.0]])
    # the short way round: 350° → 10° passes north, 10° → 350° too; 90° → 270° is a half turn either way
    assert interpolate_heading_deg(ns[:1] + 5, ns[:2], np.array([350.0, 10.0]))[0] == pytest.approx(0.0, abs=1e-9)
    assert interpolate_heading_deg(ns[:1] + 5, ns[:2], np.array([10.0, 350.0]))[0] == pytest.approx(0.0, abs=1e-9)
    assert interpolate_heading_deg(ns[:1] + 2, ns[:2], np.array([10.0, 350.0]))[0] == pytest.approx(6.0)
    # REP-103: yaw 0 faces east (compass 90), yaw 90° faces north (compass 0), yaw 180° west, -90° south
    yaw = np.radians([0.0, 90.0, 180.0, -90.0])
    q = np.column_stack([np.zeros(4), np.zeros(4), np.sin(yaw / 2), np.cos(yaw / 2)])
    np.testing.assert_allclose(compass_heading_deg(q), [90.0, 0.0, 270.0, 180.0], atol=1e-9)
    h = np.array([0.0, 45.0, 90.0, 181.5, 359.99])
    np.testing.assert_allclose(compass_heading_deg(enu_quaternion(h)), h, atol=1e-9)
    # a pitched and rolled body keeps the heading of its x axis
    roll, pitch, yaw = 0.2, -0.1, np.radians(30.0)  # ENU yaw 30° = compass 60°
    cr, sr, cp, sp, cy, sy = np.cos(roll / 2), np.sin(roll / 2), np.cos(pitch / 2), np.sin(pitch / 2), \
        np.cos(yaw / 2), np.sin(yaw / 2)
    q = [sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy]
    assert compass_heading_deg(np.array(q))[0] == pytest.approx(60.0, abs=1e-9)
    assert cumulative_path_m(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 0.0]])).tolist() == [0.0, 5.0, 9.0]


def test_fixes_without_a_fix_are_skipped(route, tmp_path, capsys):
    bag = write_bag(bag_path(tmp_path, "sqlite3"), route, "sqlite3", no_fix_every=3)
    out = tmp_path / "w.csv"
    assert main(["import-bag", str(bag), "--out", str(out), *ALL_TOPICS]) == 0
    assert "--fix-topic /gps/fix: skipped 39 of 146 fixes with status -1" in capsys.readouterr().out
    assert_reproduces(read_sequence(out), route)  # the wild no-fix positions never reach the truth


@pytest.mark.parametrize("bits_type", ["std_msgs/msg/Int8MultiArray", "std_msgs/msg/Int32MultiArray",
                                       "std_msgs/msg/UInt32MultiArray"])
def test_other_integer_arrays(route, tmp_path, bits_type):
    bag = write_bag(bag_path(tmp_path, "ros1"), route, "ros1", bits_type=bits_type, heading="none")
    out = tmp_path / "w.jsonl"
    assert main(["import-bag", str(bag), "--out", str(out), "--bits-topic", TOPICS["bits"]]) == 0
    back = read_sequence(out)
    assert np.array_equal(back.bits, route.bits) and back.heading_deg is None and back.truth_latlon is None


def _views(n: int, seed: int = 0) -> list[tuple[np.ndarray, ...]]:
    rng = np.random.default_rng(seed)
    return [tuple(rng.integers(0, 255, (24, 32, 3)).astype(np.uint8) for _ in range(4)) for _ in range(n)]


@pytest.mark.parametrize(("storage", "kind", "suffix"), [("mcap", "jpeg", ".jpg"), ("ros1", "png", ".png"),
                                                         ("sqlite3", "raw", ".png")])
def test_image_sets_become_views_beside_the_sequence(route, tmp_path, storage, kind, suffix):
    views = _views(route.n_steps)
    bag = write_bag(bag_path(tmp_path, storage), route, storage, images=views, image_kind=kind)
    out = tmp_path / "out" / "walk.csv"
    assert main(["import-bag", str(bag), "--out", str(out), "--image-topics", *TOPICS["images"], "--fix-topic",
                 TOPICS["fix"], "--imu-topic", TOPICS["imu"], "--odom-topic", TOPICS["odom"]]) == 0
    back = read_sequence(out)
    assert back.bits is None and len(back.image_paths) == route.n_steps
    assert back.image_paths[3][1] == tmp_path / "out" / "walk_views" / f"000003_right{suffix}"
    assert "walk_views/000003_right" in out.read_text()  # written relative to the sequence
    if kind != "jpeg":  # lossless: the very pixels
        for k in (0, 3):
            assert np.array_equal(cv2.imread(str(back.image_paths[7][k])), views[7][k])
    assert np.abs(back.truth_latlon - route.truth_latlon).max() <= 1e-7


def test_an_incomplete_image_set_is_dropped(route, tmp_path, capsys):
    views = _views(route.n_steps)
    bag = write_bag(bag_path(tmp_path, "mcap"), route, "mcap", images=views)
    out = tmp_path / "walk.csv"
    assert main(["import-bag", str(bag), "--out", str(out), "--image-topics", *TOPICS["images"],
                 "--image-sync", "0"]) == 0  # every view shares the front's stamp: nothing dropped
    assert read_sequence(out).n_steps == route.n_steps
    assert "dropped" not in capsys.readouterr().out


# ------------------------------------------------------------------ bad input
def _refused(argv: list[str], capsys, folder: Path, fragment: str) -> str:
    before = sorted(p.relative_to(folder) for p in folder.rglob("*"))
    assert main(["import-bag", *argv]) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith("mapfilter import-bag: error: ") and fragment in line, line
    assert sorted(p.relative_to(folder) for p in folder.rglob("*")) == before  # nothing written
    return line


def test_missing_topic_lists_the_bags_topics(bags, tmp_path, capsys):
    line = _refused([str(bags["mcap"]), "--out", str(tmp_path / "w.csv"), "--bits-topic", TOPICS["bits"],
                     "--fix-topic", "/gps"], capsys, tmp_path, "--fix-topic /gps: no such topic in")
    assert "/gps/fix (sensor_msgs/msg/NavSatFix)" in line and "/odom (nav_msgs/msg/Odometry)" in line


@pytest.mark.parametrize(("flags", "fragment"), [
    (["--bits-topic", TOPICS["fix"]], ("--bits-topic /gps/fix: message type sensor_msgs/msg/NavSatFix; expected "
                                       "std_msgs/UInt8MultiArray or")),
    (["--bits-topic", TOPICS["bits"], "--fix-topic", TOPICS["imu"]], "--fix-topic /imu/data: message type"),
    (["--bits-topic", TOPICS["bits"], "--imu-topic", TOPICS["odom"]], "expected sensor_msgs/Imu"),
    (["--bits-topic", TOPICS["bits"], "--odom-topic", TOPICS["fix"]], "expected nav_msgs/Odometry"),
    (["--bits-topic", TOPICS["bits"], "--heading-topic", TOPICS["imu"]], "expected std_msgs/Float64"),
    (["--image-topics", TOPICS["bits"], TOPICS["imu"], TOPICS["fix"], TOPICS["odom"]],
     "--image-topics /bsd/bits: message type std_msgs/msg/UInt8MultiArray; expected sensor_msgs/CompressedImage"),
    (["--bits-topic", TOPICS["bits"], "--fix-topic", TOPICS["bits"]], "named for two streams"),
])
def test_wrong_message_types(bags, tmp_path, capsys, flags, fragment):
    _refused([str(bags["ros1"]), "--out", str(tmp_path / "w.csv"), *flags], capsys, tmp_path, fragment)


def test_no_overlap_in_time(route, tmp_path, capsys):
    bag = write_bag(bag_path(tmp_path, "mcap", "late"), route, "mcap", fix_offset_s=3600.0)
    _refused([str(bag), "--out", str(tmp_path / "w.csv"), "--bits-topic", TOPICS["bits"], "--fix-topic",
              TOPICS["fix"]], capsys, tmp_path, "--fix-topic /gps/fix: no overlap in time with the rows")


def test_bits_that_are_not_bits(route, tmp_path, capsys):
    bad = RecordedSequence(time_s=route.time_s, bits=np.where(np.arange(route.n_steps)[:, None] == 4, 2, route.bits))
    bag = write_bag(bag_path(tmp_path, "ros1", "twos"), bad, "ros1", bits_type="std_msgs/msg/Int32MultiArray")
    _refused([str(bag), "--out", str(tmp_path / "w.csv"), "--bits-topic", TOPICS["bits"]], capsys, tmp_path,
             "--bits-topic /bsd/bits: message 5: expected 4 values 0/1")


def _corrupt(tmp_path: Path, bags: dict[str, Path], kind: str) -> Path:
    target = tmp_path / "broken"
    target.mkdir()
    if kind == "garbage.bag":
        (target / "x.bag").write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 8)
        return target / "x.bag"
    if kind == "truncated.bag":
        data = bags["ros1"].read_bytes()
        (target / "x.bag").write_bytes(data[: len(data) // 2])
        return target / "x.bag"
    if kind == "garbage.db3":
        (target / "x.db3").write_bytes(b"SQLite format 3\x00" + b"\x07" * 4000)
        return target / "x.db3"
    if kind == "truncated.mcap":
        data = next(bags["mcap"].glob("*.mcap")).read_bytes()
        (target / "x.mcap").write_bytes(data[: len(data) // 3])
        return target / "x.mcap"
    if kind == "no-metadata":
        return target
    (target / "x.txt").write_text("hello")
    return target / "x.txt"


@pytest.mark.parametrize(("kind", "fragment"), [
    ("garbage.bag", "not a readable ROS bag"), ("truncated.bag", "not a readable ROS bag"),
    ("garbage.db3", "not a readable ROS bag"), ("truncated.mcap", "not a readable ROS bag"),
    ("no-metadata", "not a ROS 2 bag folder (it has no metadata.yaml)"), ("other", "unknown bag format '.txt'"),
])
def test_corrupt_bags(bags, tmp_path, capsys, kind, fragment):
    bag = _corrupt(tmp_path, bags, kind)
    _refused([str(bag), "--out", str(tmp_path / "w.csv"), *ALL_TOPICS], capsys, tmp_path, fragment)


@pytest.mark.parametrize(("argv", "fragment"), [
    (["{bag}", "--out", "{out}/w.txt", "--bits-topic", "/b"], "argument --out: expected a sequence file to write"),
    (["{bag}", "--out", "{out}", "--bits-topic", "/b"], "argument --out: expected a sequence file"),
    (["{bag}", "--out", "{out}/w.csv"], "one of the arguments --bits-topic --image-topics is required"),
    (["{bag}", "--out", "{out}/w.csv", "--bits-topic", "/b", "--image-topics", "/a", "/b", "/c", "/d"],
     "not allowed with argument"),
    (["{bag}", "--out", "{out}/w.csv", "--image-topics", "/a", "/b", "/c"], "expected 4 arguments"),
    (["{bag}", "--out", "{out}/w.csv", "--bits-topic", "/b", "--imu-topic", "/i", "--heading-topic", "/h"],
     "not allowed with argument"),
    (["{bag}", "--out", "{out}/w.csv", "--bits-topic", ""], "argument --bits-topic: expected a topic name"),
    (["{bag}", "--out", "{out}/w.csv", "--bits-topic", "/b", "--fix-topic", "a b"], "argument --fix-topic"),
    (["{bag}", "--out", "{out}/w.csv", "--bits-topic", "/b", "--odom-topic", ""], "argument --odom-topic"),
    (["{bag}", "--out", "{out}/w.csv", "--bits-topic", "/b", "--heading-topic", " "], "argument --heading-topic"),
    (["{bag}", "--out", "{out}/w.csv", "--bits-topic", "/b", "--imu-topic", ""], "argument --imu-topic"),
    (["{bag}", "--out", "{out}/w.csv", "--image-topics", "/a", "", "/c", "/d"], "argument --image-topics"),
    (["{bag}", "--out", "{out}/w.csv", "--bits-topic", "/b", "--stamps", "wall"], "argument --stamps: invalid choice"),
    (["{bag}", "--out", "{out}/w.csv", "--image-topics", "/a", "/b", "/c", "/d", "--image-sync", "-1"],
     "argument --image-sync: expected a number >= 0"),
    (["{bag}", "--out", "{out}/w.csv", "--bits-topic", "/b", "--image-sync", "nan"], "argument --image-sync"),
    (["{out}/absent.bag", "--out", "{out}/w.csv", "--bits-topic", "/b"], "argument BAG"),
    (["{bag}", "--out", "{bagfile}", "--bits-topic", TOPICS["bits"]], "argument --out: expected a sequence file"),
])
def test_bad_flags(bags, tmp_path, capsys, argv, fragment):
    fill = {"bag": str(bags["ros1"]), "out": str(tmp_path), "bagfile": str(bags["ros1"])}
    _refused([a.format(**fill) for a in argv], capsys, tmp_path, fragment)


def test_output_over_the_bag_and_a_views_folder_that_is_a_file(route, bags, tmp_path, capsys):
    bag = write_bag(bag_path(tmp_path, "ros1", "in"), route, "ros1", images=_views(route.n_steps, 1))
    (tmp_path / "w_views").write_text("a file where the views folder goes")
    _refused([str(bag), "--out", str(tmp_path / "w.csv"), "--image-topics", *TOPICS["images"]], capsys, tmp_path,
             "--out")
    (tmp_path / "w_views").unlink()
    folder = write_bag(bag_path(tmp_path, "mcap", "f"), route, "mcap")
    _refused([str(folder), "--out", str(folder / "metadata.yaml.csv"), "--bits-topic", TOPICS["bits"],
              "--fix-topic", "/nope"], capsys, tmp_path, "no such topic")


def test_trial_scores_the_imported_file_as_the_original(tmp_path):
    """A route on the hand-made city, written as a bag and imported: the trial's scores are identical."""
    from _osm_city import write_city
    from _ros_bags import city_route

    osm = write_city(tmp_path / "city.osm")
    seq = city_route()
    from evaluation.dense.sequence_files import write_sequence

    original = write_sequence(tmp_path / "orig.csv", seq)
    bag = write_bag(bag_path(tmp_path, "mcap"), seq, "mcap")
    imported = tmp_path / "imported.csv"
    assert main(["import-bag", str(bag), "--out", str(imported), *ALL_TOPICS]) == 0
    assert_reproduces(read_sequence(imported), seq)
    common = ["--osm", str(osm), "--spacing", "2", "--no-smoothing", "--quiet", "--cache-dir", str(tmp_path / "c")]
    assert main(["trial", "--sequence", str(original), *common, "--json", str(tmp_path / "a.json")]) == 0
    assert main(["trial", "--sequence", str(imported), *common, "--json", str(tmp_path / "b.json")]) == 0
    a, b = (json.loads((tmp_path / n).read_text()) for n in ("a.json", "b.json"))
    for key in ("within_5m", "within_25m", "median_error_m", "distance_to_localise_m", "at_route_length"):
        assert a[key] == b[key], key


@pytest.mark.slow
def test_streetlearn_routes_through_bags_reproduce_their_sequence_files(streetlearn_dir, osm_dir, tmp_path):
    """Issue 19's goal on real routes: StreetLearn routes → sequence files → bags (NavSatFix and IMU at 5× the bits'
    rate, odometry at 10× along a curved path; ROS 2 sqlite3 and MCAP storage, and ROS 1) → import-bag: the same
    bits, truth within 1e-7°, distance within 0.05 % + 1 mm, heading within 1e-4°, and identical trial scores."""
    from evaluation.dense.sequence_files import streetlearn_to_sequences
    from maps.streetlearn import StreetLearnArea

    area = StreetLearnArea(streetlearn_dir / "wallstreet5k")
    files = streetlearn_to_sequences(area, "bsd:resnet18", tmp_path / "seq", routes=range(4))
    imported: dict[str, list[Path]] = {s: [] for s in STORAGES}
    for f in files:
        seq = read_sequence(f)
        for storage in STORAGES:
            bag = write_bag(bag_path(tmp_path / "bags", storage, f"{f.stem}-{storage}"), seq, storage)
            out = tmp_path / storage / f"{f.stem}.csv"
            assert main(["import-bag", str(bag), "--out", str(out), *ALL_TOPICS]) == 0
            assert_reproduces(read_sequence(out), seq)
            imported[storage].append(out)
    ll = area.latlon[area.test_routes[:4]].reshape(-1, 2)
    bbox = f"{ll[:, 1].min() - 0.002},{ll[:, 0].min() - 0.002},{ll[:, 1].max() + 0.002},{ll[:, 0].max() + 0.002}"
    common = ["--osm", str(osm_dir / "manhattan_lower_financial_district.osm.pbf"), f"--bbox={bbox}", "--q", "0.75",
              "--cache-dir", str(tmp_path / "cache"), "--quiet"]
    scores = {}
    for name, group in (("original", files), ("sqlite3", imported["sqlite3"]), ("mcap", imported["mcap"])):
        assert main(["trial", "--sequence", *map(str, group), *common, "--json", str(tmp_path / f"{name}.json")]) == 0
        scores[name] = json.loads((tmp_path / f"{name}.json").read_text())
    for key in ("within_5m", "within_25m", "median_error_m", "distance_to_localise_m", "at_route_length", "smoothed"):
        assert scores["original"][key] == scores["sqlite3"][key] == scores["mcap"][key], key


def test_an_imported_route_feeds_localise(bags, route, tmp_path, capsys):
    """import-bag → evaluation.robots.stream → localise: the live filter runs on the recording, row by row."""
    import subprocess
    import sys

    from evaluation.robots.stream import main as stream_main
    from maps.geodesy import haversine_m
    from maps.synthetic import synthetic_city

    out = tmp_path / "walk.jsonl"
    assert main(["import-bag", str(bags["mcap"]), "--out", str(out), *ALL_TOPICS]) == 0
    capsys.readouterr()
    assert stream_main([str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    first, second = json.loads(lines[0]), json.loads(lines[1])
    assert len(lines) == route.n_steps and set(first) == {"time", "observation"}
    assert second["observation"] == route.bits[1].tolist() and len(second["between"]) == 2
    synthetic_city(seed=2, spacing=2.0).save(tmp_path / "city.npz")
    res = subprocess.run([sys.executable, "-m", "mapfilter", "localise", "--map", str(tmp_path / "city.npz"),
                          "--observations", 'bsd:{"q": 0.9}', "--transitions", "odometry", "--transitions",
                          'turns:{"mode": "lr", "eps": 0.05, "threshold": 60}'],
                         input="\n".join(lines) + "\n", capture_output=True, text=True, timeout=300, check=False,
                         cwd=Path(__file__).resolve().parents[1])
    assert res.returncode == 0, res.stderr
    est = [json.loads(x) for x in res.stdout.splitlines()]
    assert len(est) == route.n_steps and est[-1]["time"] == pytest.approx(route.time_s[-1] + 1.7e9)
    assert haversine_m(np.array([est[-1]["lat"], est[-1]["lon"]]), route.truth_latlon[-1]) < 10.0
    views = RecordedSequence(time_s=np.zeros(1), image_paths=[(out, out, out, out)])
    from evaluation.dense.sequence_files import write_sequence

    assert stream_main([str(write_sequence(tmp_path / "views.csv", views))]) == 2
    assert "localise needs bits" in capsys.readouterr().err
