"""mapfilter label-bsd: the map's bits at each GPS fix as training labels, and the chain label → train-bsd → trial.

No real image set ships with the project: the views here are drawn (a bright band across the view where
the map has a junction ahead or behind, a bright vertical strip where it has a gap at the side), from the
bits of the map at the walker's true position — a stand-in camera that sees what the map says.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from _osm_city import write_city
from _ros_bags import city_path_xy, city_xy_to_latlon

from evaluation.cli import main
from evaluation.dense.sequence_files import RecordedSequence, read_sequence, write_sequence
from maps.geodesy import haversine_m
from maps.matching import match_states

OTHER_LEGS = [((298.5, 5.0), (298.5, 195.0), 0.0), ((295.0, 201.5), (105.0, 201.5), 270.0),
              ((98.5, 195.0), (98.5, 105.0), 180.0)]  # north up Avenue 3, west on Street 2, south down Avenue 1
BLOCK_CENTRES = [(150.0, 150.0), (250.0, 50.0), (50.0, 250.0)]  # 50 m from every road: no label


def draw_view(view: str, positive: bool, rng: np.random.Generator, size: int = 48) -> np.ndarray:
    """A drawn view: a bright road band across a junction view, a bright strip down a gap view."""
    img = rng.integers(40, 90, (size, size, 3)).astype(np.uint8)
    if positive:
        if view in ("front", "back"):
            y = int(rng.integers(size // 3, size // 2))
            img[y:y + size // 6] = 230
        else:
            x = int(rng.integers(size // 4, size // 2))
            img[:, x:x + size // 6] = 230
    return img


def recorded_route(folder: Path, name: str, xy: np.ndarray, heading: np.ndarray, bits: np.ndarray, seed: int,
                   gps: bool = True) -> Path:
    """A sequence file of drawn views (and GPS fixes), its clock the distance at 1.4 m/s."""
    rng = np.random.default_rng(seed)
    views = folder / f"{name}_views"
    views.mkdir(parents=True)
    images = []
    for i, b in enumerate(bits):
        row = []
        for k, view in enumerate(("front", "right", "back", "left")):
            p = views / f"{i:04d}_{view}.png"
            cv2.imwrite(str(p), draw_view(view, bool(b[k]), rng))
            row.append(p)
        images.append(tuple(row))
    ll = city_xy_to_latlon(xy)
    d = np.concatenate([[0.0], haversine_m(ll[:-1], ll[1:])])
    seq = RecordedSequence(time_s=np.cumsum(d) / 1.4, image_paths=images, heading_deg=heading, distance_m=d,
                           truth_latlon=ll if gps else None)
    return write_sequence(folder / f"{name}.csv", seq)


@pytest.fixture(scope="module")
def city(tmp_path_factory) -> dict:
    from evaluation.dense.design import CHOSEN
    from evaluation.dense.inputs import dense_map

    root = tmp_path_factory.mktemp("label_city")
    osm = write_city(root / "city.osm")
    xy, heading = city_path_xy(8.0)
    other_xy, other_heading = city_path_xy(8.0, OTHER_LEGS)
    both = city_xy_to_latlon(np.vstack([xy, other_xy]))
    dense = dense_map(both, osm, CHOSEN.map, root / "cache", progress=False)
    graph = dense.graph

    def bits_at(pts: np.ndarray, h: np.ndarray) -> np.ndarray:
        m = match_states(graph, city_xy_to_latlon(pts), h)
        assert m.matched.all()
        return graph.bsd[m.state]

    train_bits = bits_at(xy, heading)
    # three fixes at the end, in the middle of blocks: too far from any road to label
    off_xy = np.vstack([xy, BLOCK_CENTRES])
    off_heading = np.r_[heading, 90.0, 90.0, 90.0]
    off_bits = np.vstack([train_bits, np.zeros((3, 4), dtype=np.uint8)])
    train = recorded_route(root, "train", off_xy, off_heading, off_bits, seed=0)
    other_bits = bits_at(other_xy, other_heading)
    other = recorded_route(root, "other", other_xy, other_heading, other_bits, seed=1, gps=False)
    return {"root": root, "osm": osm, "train": train, "train_bits": train_bits, "other": other,
            "other_xy": other_xy, "other_bits": other_bits, "graph": graph}


def _label(city: dict, out: Path, *extra: str) -> list[str]:
    return ["label-bsd", "--sequence", str(city["train"]), "--osm", str(city["osm"]), "--out", str(out),
            "--cache-dir", str(city["root"] / "cache"), "--quiet", *extra]


@pytest.fixture(scope="module")
def labelled(city) -> Path:
    out = city["root"] / "labels"
    assert main(_label(city, out)) == 0
    return out


def test_labels_are_the_maps_bits_at_each_fix(city, labelled, capsys):
    from observation_models.images.bsd_cnn import load_bsd_dataset

    n = len(city["train_bits"])
    record = json.loads((labelled / "labels.json").read_text())
    assert record["fixes"] == n + 3 and record["labelled"] == n and record["dropped"]["count"] == 3
    assert record["dropped"]["max_road_distance_m"] == pytest.approx(50.0, abs=3.0)
    assert record["heading"] == {"train": "heading_deg column"}
    with open(labelled / "labels.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 * n
    views = ("front", "right", "back", "left")
    got = np.array([[int(r["label"]) for r in rows[4 * i:4 * i + 4]] for i in range(n)])
    assert [r["view"] for r in rows[:4]] == list(views)
    assert np.array_equal(got, city["train_bits"])
    samples = load_bsd_dataset(labelled)  # the layout train-bsd reads
    assert len(samples) == 4 * n and {s.task for s in samples} == {0, 1}
    assert (labelled / rows[5]["path"]).read_bytes() == Path(city["train"].parent / "train_views" /
                                                              "0001_right.png").read_bytes()
    with open(labelled / "fixes.csv", newline="") as fh:
        fixes = list(csv.DictReader(fh))
    assert len(fixes) == n + 3 and [f["kept"] for f in fixes[-3:]] == ["0", "0", "0"]
    assert all(float(f["road_distance_m"]) < 3.0 for f in fixes[:n])  # 1.5 m off the centreline, 2 m spacing
    assert all(float(f["road_distance_m"]) > 45.0 and f["front"] == "" for f in fixes[-3:])
    assert {"dist_front_junction_m", "gap_run_max_left"} <= set(fixes[0])
    bands = record["distance_bands"]
    assert sum(b["fixes"] for b in bands) == n + 3 and bands[-1]["fixes"] == 3 and bands[-1]["labelled"] == 0


def test_folders_layout(city, tmp_path, capsys):
    out = tmp_path / "folders"
    assert main(_label(city, out, "--layout", "folders")) == 0
    printed = capsys.readouterr().out
    assert "dropped 3 fixes" in printed and "| distance to road |" in printed
    record = json.loads((out / "labels.json").read_text())
    for folder, count in record["views_per_class"].items():
        assert len(list((out / folder).iterdir())) == count
    assert not (out / "labels.csv").exists()


def test_label_train_and_localise_a_route_without_gps(city, labelled, tmp_path):
    """label-bsd → train-bsd → trial --sequence --bsd-model on a route recorded without GPS."""
    model = tmp_path / "bsd.pt"
    assert main(["train-bsd", "--data", str(labelled), "--out", str(model), "--backbone", "tiny", "--input-size", "32",
                 "--epochs", "8", "--patience", "2", "--lr", "5e-3", "--fine-tune", "99", "--batch-size", "16",
                 "--json", str(tmp_path / "train.json")]) == 0
    metrics = json.loads((tmp_path / "train.json").read_text())["metrics"]
    assert metrics["junction"]["accuracy"] >= 0.9 and metrics["gap"]["accuracy"] >= 0.9, metrics
    from evaluation.dense.recorded import bits_from_images

    predicted = bits_from_images(read_sequence(city["other"]), model)
    assert (predicted == city["other_bits"]).mean() >= 0.95  # views the model never saw, of another route
    ll = city_xy_to_latlon(city["other_xy"])
    bbox = "-74.0012,40.6995,-73.9950,40.7035"  # the hand-made city and its surroundings
    out = tmp_path / "t.json"
    assert main(["trial", "--sequence", str(city["other"]), "--bsd-model", str(model), "--osm", str(city["osm"]),
                 f"--bbox={bbox}", "--spacing", "2", "--quiet", "--no-smoothing", "--cache-dir",
                 str(city["root"] / "cache"), "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert payload["scored"].startswith("no") and "bits predicted from the views" in payload["sensors"]["derived"][0]
    est = np.array(payload["estimates_latlon"][0])
    assert haversine_m(est[-1], ll[-1]) < 10.0  # localised at the end of the route, with no GPS at all


# ------------------------------------------------------------------ bad input
def _refused(argv: list[str], capsys, folder: Path, fragment: str) -> None:
    before = sorted(p.relative_to(folder) for p in folder.rglob("*") if "cache" not in p.parts)
    assert main(argv) == 2
    lines = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("mapfilter label-bsd: error: ") and fragment in lines[0], lines
    assert sorted(p.relative_to(folder) for p in folder.rglob("*") if "cache" not in p.parts) == before


@pytest.mark.parametrize(("extra", "fragment"), [
    (["--max-road-distance", "0"], "argument --max-road-distance: expected a positive number"),
    (["--max-road-distance", "nan"], "argument --max-road-distance"),
    (["--layout", "tree"], "argument --layout: invalid choice"),
    (["--spacing", "1e9"], "argument --spacing: expected metres in [0.1, 100]"),
    (["--radius", "0.5"], "argument --radius: expected metres in [1, 100]"),
    (["--bbox", "1,2,3"], "--bbox"),
    (["--max-road-distance", "0.001"], "none of the"),
    (["--osm", "{root}/none.osm"], "argument --osm: {root}/none.osm: not found"),
    (["--sequence", "{root}/none.csv"], "argument --sequence: {root}/none.csv: not found"),
    (["--cache-dir", "{osm}"], "--cache-dir {osm}: is a file; expected a folder"),
])
def test_bad_flags(city, tmp_path, capsys, extra, fragment):
    fill = {"root": str(tmp_path), "osm": str(city["osm"])}
    _refused(_label(city, tmp_path / "out", *[e.format(**fill) for e in extra]), capsys, tmp_path,
             fragment.format(**fill))


def test_bad_sequences(city, tmp_path, capsys):
    bits_only = write_sequence(tmp_path / "bits.csv", RecordedSequence(time_s=np.arange(3.0), bits=np.zeros((3, 4)),
                                                                       truth_latlon=np.full((3, 2), 40.7)))
    argv = _label(city, tmp_path / "out")
    argv[2] = str(bits_only)
    _refused(argv, capsys, tmp_path, "no image columns")
    argv[2] = str(city["other"])
    _refused(argv, capsys, tmp_path, "no lat/lon columns")
    argv = _label(city, city["train"])
    _refused(argv, capsys, tmp_path, "is a file; expected a folder")
    (tmp_path / "dup").mkdir()
    dup = write_sequence(tmp_path / "dup" / "train.csv", read_sequence(city["train"]))
    _refused(_label(city, tmp_path / "out") + ["--sequence", str(dup)], capsys, tmp_path, "the same name")
