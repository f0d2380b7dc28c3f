"""The documentation's examples run: every code block of README.md and docs/*.md that shows a file or a command.

The blocks are read from the documents, not copied here, so an example that
changes is tested as it reads:

* sequence files (```csv / ```json blocks of docs/sequences.md) are written
  out verbatim and read by the reader (the image paths they name are made);
* the compass the README shows "in full" is the class in
  observation_models/example_compass.py;
* a Python block's imports resolve (each name exists where it is imported from);
* every ``--flag`` a command line shows (optional ``[...]`` parts and
  synopses included) is an option of that command;
* every command line without placeholders (``DIR``, ``N``, ``...``) runs, on
  small inputs the tests make instead of the real data the docs name (the
  StreetLearn areas and OSM extracts of ../shared, the maps and walks the
  docs assume), with limits where the command takes them (``--routes 2``).
  Commands that need the real data or minutes of work (the benchmarks,
  ``experiment all``, ``ldd-eval`` on the VPR images, CNN training) run with
  ``-m slow``, and skip with the reason when ../shared is absent.
"""

from __future__ import annotations

import importlib
import json
import re
import shlex
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import SHARED_DATA, shared_path

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


@dataclass(frozen=True)
class Block:
    path: Path
    line: int
    lang: str
    text: str

    @property
    def where(self) -> str:
        return f"{self.path.relative_to(REPO)}:{self.line}"


def code_blocks() -> list[Block]:
    out = []
    for path in DOCS:
        text = path.read_text()
        for m in re.finditer(r"^```(\w*)\n(.*?)^```", text, re.DOTALL | re.MULTILINE):
            out.append(Block(path, text[: m.start()].count("\n") + 1, m.group(1), m.group(2)))
    return out


BLOCKS = code_blocks()
COMMAND_START = ("mapfilter ", "python -m ", "python -c ", "pip ")


def command_lines(block: Block) -> list[str]:
    """The block's command lines: continuations joined, comments dropped, quoted line breaks kept."""
    lines, current = [], ""
    for raw in block.text.splitlines():
        current = f"{current}\n{raw}" if current else raw
        if current.endswith("\\"):
            current = current[:-1] + " "
            continue
        try:
            shlex.split(current, comments=True)
        except ValueError:  # an open quote: the command goes on (python -c "...")
            continue
        for part in current.strip().split(" && "):  # pip install ... && mapfilter demo: two commands
            if part.strip().startswith(COMMAND_START):
                lines.append(part.strip())
        current = ""
    return lines


def words(line: str) -> list[str]:
    return shlex.split(line, comments=True)


def without_optional(line: str) -> str:
    """The line without its ``[...]`` optional parts."""
    previous = None
    while previous != line:
        previous, line = line, re.sub(r"\[[^\[\]]*\]", " ", line)
    return line


PLACEHOLDER = re.compile(r"^\(?[A-Z][A-Z0-9_]*(\.[a-z]+)?\)?$|^W,S,E,N$|\.\.\.|\|")


def is_template(line: str) -> bool:
    """A synopsis or an elided example (``DIR``, ``N``, ``...``, ``a | b``): shown, not run."""
    return any(PLACEHOLDER.search(w) for w in words(without_optional(line))[1:])


# ----------------------------------------------------------------------------- every block is accounted for
SEQUENCE_BLOCKS = [b for b in BLOCKS if b.lang in ("csv", "json")]
PYTHON_BLOCKS = [b for b in BLOCKS if b.lang == "python"]
COMMAND_BLOCKS = [b for b in BLOCKS if b.lang in ("", "bash", "sh") and command_lines(b)]
#: blocks that show neither a file nor a command: what a reader prints, a diagram
SHOWN_ONLY = {("docs/sequences.md", "walk.csv: "), ("docs/filters.md", "maps (LocationGraph)"),
              ("docs/robots.md", "ros2 bag record")}  # ROS 2's own recorder: run on the robot, not here


def test_every_block_is_a_file_a_command_or_known_text() -> None:
    for b in BLOCKS:
        if b in SEQUENCE_BLOCKS or b in PYTHON_BLOCKS or b in COMMAND_BLOCKS:
            continue
        rel = str(b.path.relative_to(REPO))
        assert any(rel == f and b.text.startswith(start) for f, start in SHOWN_ONLY), \
            f"{b.where}: a code block this test does not know how to check ({b.text[:60]!r})"
    assert len(SEQUENCE_BLOCKS) >= 3 and len(COMMAND_BLOCKS) >= 10 and len(PYTHON_BLOCKS) >= 6


# ----------------------------------------------------------------------------- sequence files
@pytest.mark.parametrize("block", SEQUENCE_BLOCKS, ids=[b.where for b in SEQUENCE_BLOCKS])
def test_sequence_examples_are_read_as_shown(block: Block, tmp_path: Path) -> None:
    from evaluation.dense.sequence_files import read_sequence

    path = tmp_path / ("walk.csv" if block.lang == "csv" else "walk.jsonl")
    path.write_text(block.text)
    for name in re.findall(r'"([^"]+\.jpg)"', block.text):  # the views it names, relative to the file
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"")
    seq = read_sequence(path)
    assert seq.n_steps == len([ln for ln in block.text.splitlines() if ln.strip()]) - (block.lang == "csv")
    if seq.distance_m is not None:
        assert seq.distance_m[0] == 0.0  # the first row's distance may be left out


# ----------------------------------------------------------------------------- python blocks
def test_the_compass_shown_in_full_is_the_shipped_one() -> None:
    readme = next(b for b in PYTHON_BLOCKS if b.path.name == "README.md" and b.text.startswith("class Compass"))
    source = (REPO / "observation_models" / "example_compass.py").read_text()
    assert readme.text.strip() in source, "README.md shows a Compass that is not observation_models/example_compass.py"


@pytest.mark.parametrize("block", PYTHON_BLOCKS, ids=[b.where for b in PYTHON_BLOCKS])
def test_python_examples_import_what_exists(block: Block) -> None:
    for module, names in re.findall(r"^from ([\w.]+) import ([\w, ]+)$", block.text, re.MULTILINE):
        mod = importlib.import_module(module)
        for name in (n.strip() for n in names.split(",")):
            assert hasattr(mod, name), f"{block.where}: {module} has no {name}"
    for modules in re.findall(r"^import ([\w., ]+?)(?: as \w+)?$", block.text, re.MULTILINE):
        for module in (m.strip().split(" as ")[0] for m in modules.split(",")):
            if module == "osmnx":
                pytest.importorskip("osmnx")
            importlib.import_module(module)


# ----------------------------------------------------------------------------- command lines
def _parser_for(argv: list[str]) -> Any:
    """The parser of the (sub-)command a ``mapfilter`` line runs."""
    import argparse

    from evaluation.cli import build_parser

    parser = build_parser(argv[0])
    for word in argv:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or word not in subs[0].choices:
            break
        parser = subs[0].choices[word]
    return parser


LINES = [(b, line) for b in COMMAND_BLOCKS for line in command_lines(b)]
MAPFILTER_LINES = [(b, line) for b, line in LINES if line.startswith("mapfilter ")]


@pytest.mark.parametrize("block, line", MAPFILTER_LINES, ids=[f"{b.where} {line[:50]}" for b, line in MAPFILTER_LINES])
def test_every_flag_a_command_shows_exists(block: Block, line: str) -> None:
    argv = [w.strip("[]()") for w in words(line)[1:]]
    parser = _parser_for(argv)
    known = {s for a in parser._actions for s in a.option_strings}
    shown = {w.split("=")[0] for w in argv if w.startswith("--")}
    assert shown <= known, f"{block.where}: {sorted(shown - known)} are not options of {parser.prog}"


@pytest.mark.parametrize("block, line", [(b, ln) for b, ln in LINES if ln.startswith("python -m ")],
                         ids=[f"{b.where} {ln[:50]}" for b, ln in LINES if ln.startswith("python -m ")])
def test_every_script_a_command_names_exists(block: Block, line: str) -> None:
    module = words(line)[2]
    assert importlib.util.find_spec(module) is not None, f"{block.where}: no module {module}"


# ----------------------------------------------------------------------------- the inputs the docs assume
@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Small stand-ins for the data the examples name (written once for the module)."""
    from _osm_city import write_city
    from test_trial_design import LAT0, LON0, _latlon, _write_route_area

    from evaluation.dense.sequence_files import RecordedSequence, write_sequence
    from maps.geodesy import haversine_m
    from maps.synthetic import synthetic_city

    root = tmp_path_factory.mktemp("docs-inputs")
    osm = write_city(root / "city.osm", LAT0, LON0)
    rng = np.random.default_rng(5)
    test = _write_route_area(root / "wallstreet5k", [((5.0, 105.0), (295.0, 105.0)), ((105.0, 110.0), (105.0, 295.0))],
                             rng, 900_000)  # panorama ids no real area has (the shipped fits' areas among them)
    calib = _write_route_area(root / "unionsquare5k", [((3.0, 203.0), (293.0, 203.0)),
                                                       ((203.0, 5.0), (203.0, 195.0))], rng, 910_000)
    synthetic_city(seed=0).save(root / "city.npz")
    synthetic_city(seed=1).save(root / "monaco.npz")
    synthetic_city(seed=2, spacing=2.0).save(root / "city_2m.npz")
    walks = []
    for k, y in enumerate((100.0, 200.0)):  # two walks east along streets 1 and 2, one panorama every 10 m
        xy = np.column_stack([np.arange(8.0, 290.0, 10.0), np.full(29, y)])
        ll = _latlon(xy)
        d = np.concatenate([[0.0], haversine_m(ll[:-1], ll[1:])])
        seq = RecordedSequence(time_s=np.arange(len(xy)) * 7.0, bits=rng.integers(0, 2, (len(xy), 4)).astype(np.uint8),
                               heading_deg=np.full(len(xy), 90.0), distance_m=d, truth_latlon=ll)
        walks.append(write_sequence(root / f"walk{k + 1}.csv", seq))
    mysensors = root / "plugins" / "mysensors"
    mysensors.mkdir(parents=True)
    (mysensors / "__init__.py").write_text("")
    (mysensors / "wifi.py").write_text(
        '"""The WifiModel the README names as a user\'s sensor: RSSI of one access point, log-distance path loss."""\n'
        "import numpy as np\n\nfrom observation_models.base import ObservationModel\n\n\n"
        "class WifiModel(ObservationModel):\n"
        "    consumes = 'rssi (float, dBm) of the access point at the map origin'\n\n"
        "    def __init__(self, rssi_sigma: float = 4.0) -> None:\n        self.rssi_sigma = float(rssi_sigma)\n\n"
        "    def _mean(self, graph):\n"
        "        return -40.0 - 20.0 * np.log10(1.0 + np.hypot(graph.xy[:, 0], graph.xy[:, 1]))\n\n"
        "    def log_likelihood(self, observation, graph):\n"
        "        return -0.5 * ((float(observation) - self._mean(graph)) / self.rssi_sigma) ** 2\n\n"
        "    def simulate(self, state, graph, rng):\n"
        "        return float(self._mean(graph)[state] + self.rssi_sigma * rng.standard_normal())\n")
    # docs/robots.md: a robot's recording (an MCAP bag with the topics it names) and a walk with its four views
    from _ros_bags import city_path_xy, city_route, write_bag
    from test_label_bsd import recorded_route

    bag = write_bag(root / "bags" / "walk", city_route(), "mcap")
    xy, heading = city_path_xy(8.0)
    cams = recorded_route(root, "walk_cams", xy, heading, rng.integers(0, 2, (len(xy), 4)), seed=1)
    return {"root": root, "osm": osm, "wallstreet5k": test, "unionsquare5k": calib, "walk1": walks[0],
            "walk2": walks[1], "plugins": root / "plugins", "bag": bag, "walk_cams": cams}


def substituted(argv: list[str], inputs: dict[str, Path]) -> list[str] | None:
    """The line's words with the docs' real-data paths and assumed files replaced by the inputs made here;
    None when it needs real data this test cannot stand in for (the slow tests run those)."""
    out: list[str] = []
    for w in argv:
        reads = bool(out) and out[-1] in ("--sequence", "import-bag")  # an input, not a file the line writes
        if reads and w in ("walk/", "walk"):
            out.append(str(inputs["bag"]))
        elif reads and w == "walk.csv":
            out.append(str(inputs["walk1"]))
        elif reads and w == "walk_cams.csv":
            out.append(str(inputs["walk_cams"]))
        elif w.startswith("../shared/data/streetlearn/"):
            name = w.rsplit("/", 1)[-1]
            out.append(str(inputs.get(name, inputs["wallstreet5k"])))
        elif w.startswith("../shared/data/osm/") and w.endswith((".pbf", ".osm", ".bz2")):
            out.append(str(inputs["osm"]))
        elif w.startswith("../shared/"):
            return None
        elif w == "city.osm.pbf":
            out.append(str(inputs["osm"]))
        elif w in ("city.npz", "monaco.npz", "city_2m.npz", "london_2m.npz"):
            out.append(str(inputs["root"] / ("city_2m.npz" if "2m" in w else w)))
        elif w in ("walk1.csv", "walk2.csv"):
            out.append(str(inputs[w[:-4]]))
        else:
            out.append(w)
    return out


def _script_options(module: str) -> set[str]:
    """The options a ``python -m`` script declares (read from its source: its parser is built inside ``main``)."""
    import inspect

    return set(re.findall(r"add_argument\(\s*\"(--[\w-]+)\"", inspect.getsource(importlib.import_module(module))))


def limited(argv: list[str]) -> list[str]:
    """``--routes 2`` (and other size limits) where the command takes them: the same command, a smaller run."""
    if argv[0] == "python":
        known = _script_options(argv[2])
    else:
        parser = _parser_for(argv[1:])
        known = {s for a in parser._actions for s in a.option_strings}
    limits = {"--routes": "2", "--counts": "2,3", "--route-counts": "2,3", "--particles": "300", "--repeat": "1"}
    if "--sequence" in argv:
        limits.pop("--routes")  # a recording is as long as it is
    out = list(argv)
    for flag, value in limits.items():
        if flag not in known:
            continue
        if flag in out:
            out[out.index(flag) + 1] = value
        else:
            out += [flag, value]
    return out


RUNNABLE = [(b, line) for b, line in MAPFILTER_LINES if not is_template(line)]
HEAVY = ("experiment all", "train-bsd", "predict-bsd", "ldd-eval")  # run by the slow tests below


def _run_block_lines(block: Block, inputs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                     only: str | None = None) -> Iterator[tuple[str, int]]:
    """Run the block's runnable mapfilter lines in order (later lines may read what earlier ones wrote)."""
    from evaluation.cli import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MAPFILTER_CACHE", str(inputs["root"] / "cache"))
    monkeypatch.syspath_prepend(str(inputs["plugins"]))
    for b, line in RUNNABLE:
        if b != block or (only is not None and line != only):
            continue
        argv = substituted(words(without_optional(line)), inputs)
        if argv is None:
            continue
        yield line, main(limited(argv)[1:])


def needs_real_data(line: str) -> bool:
    """Whether the line names real data no small input stands in for (the whole OSM folder, the VPR images)."""
    return any(w.startswith("../shared/") and not w.startswith("../shared/data/streetlearn/")
               and not (w.startswith("../shared/data/osm/") and w.endswith((".pbf", ".osm", ".bz2")))
               for w in words(without_optional(line)))


FAST_BLOCKS = list(dict.fromkeys(b for b, line in RUNNABLE if not any(h in line for h in HEAVY)
                                 and not needs_real_data(line)))


@pytest.mark.parametrize("block", FAST_BLOCKS, ids=[b.where for b in FAST_BLOCKS])
def test_the_commands_run_on_small_inputs(block: Block, inputs: dict[str, Path], tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    ran = 0
    for line, code in _run_block_lines(block, inputs, tmp_path, monkeypatch):
        if any(h in line for h in HEAVY):
            continue
        assert code == 0, f"{block.where}: exit {code}: {line}"
        ran += 1
    assert ran


# ----------------------------------------------------------------------------- the slow ones
@pytest.mark.slow
def test_the_image_commands_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``train-bsd``, ``predict-bsd`` and ``ldd-eval`` as the README shows them, with the default backbone, on
    generated views and image pairs (the VPR set's 111 pairs with seven methods take most of an hour on 2 cores;
    tests/test_images_ldd.py runs LDD on a subset of the real images)."""
    import cv2
    from test_images_bsd import view, write_folders
    from test_images_ldd import _write_pairs

    block = next(b for b in COMMAND_BLOCKS if "train-bsd" in b.text)
    monkeypatch.chdir(tmp_path)
    write_folders(tmp_path / "bsd_images", n=6)
    (tmp_path / "views").mkdir()
    rng = np.random.default_rng(0)
    for loc in range(3):
        for v, kind in (("front", "junction"), ("right", "gap"), ("back", "junction"), ("left", "gap")):
            cv2.imwrite(str(tmp_path / "views" / f"{loc}_{v}.jpg"), view(kind, bool(rng.integers(2)), rng))
    from evaluation.cli import main

    _write_pairs(tmp_path / "pairs", 4)
    for line in command_lines(block):
        argv = [str(tmp_path / "pairs") if w.startswith("../shared/data/vpr/") else w
                for w in words(without_optional(line))]
        if "train-bsd" in argv:
            argv += ["--epochs", "1"]
        assert main(argv[1:]) == 0, line
    assert (tmp_path / "bits.csv").is_file() and (tmp_path / "out" / "corridor.json").is_file()


REAL = [ln for _, ln in LINES if not is_template(ln) and not ln.startswith(("pip ", "python -m pytest", "python -c "))
        and ("../shared" in ln or ln.startswith("python -m ")) and "../shared/data/vpr/" not in ln]


@pytest.mark.slow
@pytest.mark.parametrize("line", REAL, ids=[ln[:60] for ln in REAL])
def test_commands_on_the_real_data(line: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The commands that name the real data (and the benchmarks), on it (skipped when ../shared is absent)."""
    shared_path()
    argv = [w.replace("../shared/data", str(SHARED_DATA)) for w in words(without_optional(line))]
    monkeypatch.chdir(tmp_path)
    if argv[0] == "mapfilter":
        from evaluation.cli import main

        assert main(limited(argv)[1:]) == 0, line
        return
    argv = limited(argv)
    module = importlib.import_module(argv[2])
    assert module.main(argv[3:]) == 0, line


@pytest.mark.slow
def test_the_city_scale_snippet_runs(tmp_path: Path) -> None:
    """docs/maps.md's ``python -c`` timing snippet, for its first city size."""
    import subprocess

    line = next(ln for _, ln in LINES if ln.startswith("python -c "))
    argv = words(line)
    argv = [sys.executable, *argv[1:3], argv[3]]  # python -c CODE, and the first size only
    res = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=600, check=False)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split()[0] == argv[-1]
    json.dumps(res.stdout)  # plain text out
