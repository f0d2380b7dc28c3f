"""The bad-input campaign over all nine commands: one line, exit code 2 (130 for Ctrl-C), nothing left behind.

Each case is what a new user might type: a missing file, a folder where a file
is expected, a number that is NaN or out of range, a typo in ``--option``, an
output over an input, a read-only folder, Ctrl-C in the middle. The fixtures
are small (the synthetic city, a grid of streets written as OSM XML, a
StreetLearn-format area on that grid) so the campaign runs in the default
suite. Interrupts are real: a subprocess gets SIGINT once its progress bar shows.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from streetlearn_fixture import write_area
from test_maps_osm import _extract

from evaluation.cli import failure_line, main
from maps.geodesy import METRES_PER_DEGREE
from maps.location_graph import LocationGraph
from maps.synthetic import synthetic_city

REPO = Path(__file__).resolve().parents[1]
ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
LAT0, LON0 = 51.5, -0.1
DLAT = 1.0 / METRES_PER_DEGREE
DLON = DLAT / np.cos(np.radians(LAT0))


def grid_osm(n: int, block: float = 80.0) -> str:
    """OSM XML of an n × n grid of two-way residential streets, ``block`` metres apart, a building per block."""
    def node(i: int, lat_m: float, lon_m: float) -> str:
        return f'<node id="{i}" version="1" lat="{LAT0 + lat_m * DLAT:.7f}" lon="{LON0 + lon_m * DLON:.7f}"/>'

    def way(i: int, refs: list[int], **tags: str) -> str:
        return (f'<way id="{i}" version="1">' + "".join(f'<nd ref="{r}"/>' for r in refs)
                + "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items()) + "</way>")

    nodes = [node(1 + i * n + j, i * block, j * block) for i in range(n) for j in range(n)]
    ways = []
    for i in range(n):
        ways.append(way(len(ways) + 1, [1 + i * n + j for j in range(n)], highway="residential"))
        ways.append(way(len(ways) + 1, [1 + j * n + i for j in range(n)], highway="residential"))
    nid = 100_000
    for i in range(n - 1):
        for j in range(n - 1):
            refs = []
            for dy, dx in ((12, 12), (12, block - 12), (block - 12, block - 12), (block - 12, 12)):
                nodes.append(node(nid, i * block + dy, j * block + dx))
                refs.append(nid)
                nid += 1
            ways.append(way(len(ways) + 1, refs + refs[:1], building="yes"))
    return "<?xml version='1.0' encoding='UTF-8'?>\n<osm version=\"0.6\">\n" + "\n".join(nodes + ways) + "\n</osm>\n"


@pytest.fixture(scope="module")
def fx(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Input files shared by the campaign (never written by it)."""
    d = tmp_path_factory.mktemp("inputs")
    city = d / "city.npz"
    dataclasses.replace(synthetic_city(seed=0), source="synthetic_city(seed=0)").save(city)
    dense = d / "dense.npz"
    synthetic_city(seed=2, spacing=2.0).save(dense)
    (d / "cross.osm").write_text(_extract())
    (d / "grid.osm").write_text(grid_osm(12))
    (d / "big_grid.osm").write_text(grid_osm(30))
    # a StreetLearn-format area: 100 panoramas 8 m apart along the third east-west street of the grid
    n = 100
    latlon = np.column_stack([np.full(n, LAT0 + 160 * DLAT), LON0 + (4 + 8 * np.arange(n)) * DLON])
    rng = np.random.default_rng(0)
    bits = rng.integers(0, 2, (n, 4))
    routes = np.array([[s + k for k in range(12)] for s in range(0, 80, 16)])
    write_area(d / "area", np.full(n, 90.0), [[i + 1] if i + 1 < n else [] for i in range(n)], bits, bits.copy(),
               routes, latlon)
    write_area(d / "nan_area", np.full(n, 90.0), [[i + 1] if i + 1 < n else [] for i in range(n)], bits,
               bits.copy(), routes, latlon)
    lines = (d / "nan_area" / "coords.csv").read_text().splitlines()
    lines[6] = "nan," + lines[6].split(",", 1)[1]
    (d / "nan_area" / "coords.csv").write_text("\n".join(lines) + "\n")
    (d / "corrupt.npz").write_bytes(b"PK\x03\x04 not really a zip archive")
    (d / "corrupt.osm.pbf").write_bytes(b"\x00\x00\x00\x0dOSMHeader garbage" * 4)
    (d / "images").mkdir()
    (d / "model.pt").write_bytes(b"not a checkpoint")
    return {k: d / v for k, v in {
        "dir": ".", "city": "city.npz", "dense": "dense.npz", "cross": "cross.osm", "grid": "grid.osm",
        "big_grid": "big_grid.osm", "area": "area", "nan_area": "nan_area", "corrupt_npz": "corrupt.npz",
        "corrupt_pbf": "corrupt.osm.pbf", "images": "images", "model": "model.pt"}.items()}


def snapshot(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def one_line(err: str) -> str:
    """The only line on stderr, with the progress bars (carriage-return updates) removed."""
    lines = [ln.split("\r")[-1].strip() for ln in err.split("\n")]  # not splitlines(): it splits at \r too
    lines = [ln for ln in lines if ln]
    assert len(lines) == 1, f"expected one line on stderr, got {lines}"
    return lines[0]


def fill(argv: list[str], fx: dict[str, Path], out: Path) -> list[str]:
    """Replace ``{name}`` placeholders with fixture paths and ``{out}`` with the scratch folder."""
    values = {**{k: str(v) for k, v in fx.items()}, "out": str(out)}
    return [a.format(**values) for a in argv]


# command, argv, a fragment the one line must contain
CASES: list[tuple[str, list[str], str]] = [
    # demo
    ("demo", ["--alpha", "2", "--out", "{out}/demo"],
     "argument --alpha: expected a classifier accuracy in [0.5, 1], got '2'"),
    ("demo", ["--alpha", "nan", "--out", "{out}/demo"], "--alpha"),
    ("demo", ["--routes", "0", "--out", "{out}/demo"], "argument --routes: expected a positive integer, got '0'"),
    ("demo", ["--length", "1", "--out", "{out}/demo"], "argument --length: expected an integer >= 2"),
    ("demo", ["--seed", "-1", "--out", "{out}/demo"], "argument --seed"),
    ("demo", ["--methods", "hamming,nope", "--out", "{out}/demo"], "argument --methods"),
    ("demo", ["--out", "{city}"], "is a file; expected a folder"),
    # evaluate
    ("evaluate", ["--map", "{out}/missing.npz"], "argument --map: {out}/missing.npz: not found"),
    ("evaluate", ["--map", "{dir}"], "argument --map: {dir}: is a folder; expected a file"),
    ("evaluate", ["--map", "{corrupt_npz}", "--json", "{out}/r.json"], "not a readable .npz file"),
    ("evaluate", ["--map", "{cross}", "--json", "{out}/r.json"], "not a readable .npz file"),
    ("evaluate", ["--map", "{city}", "--turn-threshold", "nan"],
     "argument --turn-threshold: expected degrees in (0, 180)"),
    ("evaluate", ["--map", "{city}", "--routes", "0"], "argument --routes"),
    ("evaluate", ["--map", "{city}", "--alpha", "1.5"], "argument --alpha"),
    ("evaluate", ["--map", "{city}", "--particles", "-5"], "argument --particles"),
    ("evaluate", ["--map", "{city}", "--q", "0.4"], "argument --q: expected a classifier accuracy in (0.5, 1]"),
    ("evaluate", ["--map", "{city}", "--method", "nope"], "argument --method: expected one of"),
    ("evaluate", ["--map", "{city}", "--json", "{out}"], "--json {out}: is a folder; expected a file name"),
    ("evaluate", ["--map", "{city}", "--plot", "{out}/r.txt"], "cannot save a figure as 'txt'"),
    ("evaluate", ["--map", "{city}", "--json", "{out}/r.png", "--plot", "{out}/r.png"], "both name"),
    ("evaluate", ["--map", "{city}", "--json", "{city}/r.json"], "is a file; expected a folder there"),
    ("evaluate", ["--map", "{city}", "--json", "{city}"], "would overwrite the input --map"),
    ("evaluate", ["--dataset", "{nan_area}", "--json", "{out}/r.json"], "coords.csv: row 7, column 1 (latitude)"),
    ("evaluate", ["--dataset", "{area}", "--observations", "bsd:nope"], "--observations 'bsd:nope'"),
    ("evaluate", ["--dataset", "{out}/nowhere"], "argument --dataset: {out}/nowhere: not found"),
    ("evaluate", ["--dataset", "{area}", "--method", "bayes", "--calibrate-on", "{area}"], "leaks the answer"),
    # build-map
    ("build-map", ["--osm", "{out}/none.osm", "--out", "{out}/m.npz"], "argument --osm: {out}/none.osm: not found"),
    ("build-map", ["--osm", "{corrupt_pbf}", "--out", "{out}/m.npz"], "not a readable OSM file"),
    ("build-map", ["--osm", "{cross}", "--out", "{out}/m.npz", "--spacing", "nan"],
     "argument --spacing: expected metres in [0.1, 100]"),
    ("build-map", ["--osm", "{cross}", "--out", "{out}/m.npz", "--radius", "-1"], "argument --radius"),
    ("build-map", ["--osm", "{cross}", "--out", "{out}/m.npz", "--depth-jump", "0"], "argument --depth-jump"),
    ("build-map", ["--osm", "{cross}", "--out", "{out}/m.npz", "--bbox", "1,2,3"],
     "argument --bbox: expected four numbers"),
    ("build-map", ["--osm", "{cross}", "--out", "{out}"], "is a folder; expected a file name"),
    ("build-map", ["--osm", "{cross}", "--out", "{cross}"], "would overwrite the input --osm"),
    ("build-map", ["--osm", "{cross}", "--out", "{out}/m.png", "--plot", "{out}/m.png"], "both name"),
    ("build-map", ["--osm", "{cross}", "--out", "{out}/m.npz", "--bbox", "10,10,10.1,10.1"], "no drive roads"),
    ("build-map", ["--osm", "{cross}", "--out", "{out}/m.npz", "--junction-turn", "200"],
     "argument --junction-turn: expected an angle in [0, 180) degrees"),
    ("validate-bsd", ["--dataset", "{area}", "--osm", "{grid}", "--junction-radius", "0"], "argument --junction-radius"),
    # validate-bsd
    ("validate-bsd", ["--dataset", "{area}", "--osm", "{grid}", "--margin=-1e9"],
     "argument --margin: expected a number >= 0"),
    ("validate-bsd", ["--dataset", "{area}", "--osm", "{grid}", "--radius", "inf"], "argument --radius"),
    ("validate-bsd", ["--dataset", "{area}", "--osm", "{grid}", "--examples", "-1"], "argument --examples"),
    ("validate-bsd", ["--dataset", "{area}", "--osm", "{out}/x.osm"], "argument --osm"),
    ("validate-bsd", ["--dataset", "{area}", "--osm", "{grid}", "--json", "{out}"], "is a folder"),
    # experiment
    ("experiment", ["accuracy-sweep", "--map", "{city}", "--out", "{out}/e", "--alphas", "0.5,nan"], "alpha"),
    ("experiment", ["compare", "--map", "{city}", "--out", "{out}/e", "--option", "top_k=abc"],
     "--option top_k=abc: expected a positive integer, got 'abc'"),
    ("experiment", ["turns", "--map", "{city}", "--out", "{out}/e", "--option", "frob=1"],
     "unknown option 'frob' for thesis; expected one of db_length, index, progress, top_k, window"),
    ("experiment", ["turns", "--map", "{city}", "--out", "{out}/e", "--option", "oops"], "expected KEY=VALUE"),
    ("experiment", ["routes", "--map", "{city}", "--out", "{out}/e", "--counts", "0,5"], "--counts"),
    ("experiment", ["routes", "--map", "{city}", "--out", "{out}/e", "--methods", "thesis,hamming"], "one method"),
    ("experiment", ["hotspots", "--map", "{city}", "--out", "{out}/e", "--snapshots", "0"], "--snapshots"),
    ("experiment", ["hotspots", "--map", "{city}", "--out", "{out}/e", "--gif-fps", "0"], "argument --gif-fps"),
    ("experiment", ["dense", "--map", "{dense}", "--out", "{out}/e", "--step", "0,1"], "--step"),
    ("experiment", ["dense", "--map", "{dense}", "--out", "{out}/e", "--turn-threshold", "nan"], "--turn-threshold"),
    ("experiment", ["dense", "--map", "{city}", "--out", "{out}/e", "--routes", "2"], "build a dense map"),
    ("experiment", ["features", "--map", "{city}", "--map", "{out}/none.npz", "--out", "{out}/e"], "argument --map"),
    ("experiment", ["compare", "--map", "{city}", "--out", "{city}"], "is a file; expected a folder"),
    ("experiment", ["all", "--osm-dir", "{out}/none", "--out", "{out}/e"], "argument --osm-dir"),
    ("experiment", ["all", "--osm-dir", "{dir}", "--out", "{out}/e", "--route-counts", "a"], "--route-counts"),
    # train-bsd
    ("train-bsd", ["--data", "{out}/none", "--out", "{out}/m.pt"], "argument --data"),
    ("train-bsd", ["--data", "{images}", "--out", "{out}/m.pt", "--epochs", "0"], "argument --epochs"),
    ("train-bsd", ["--data", "{images}", "--out", "{out}/m.pt", "--val-fraction", "1"], "argument --val-fraction"),
    ("train-bsd", ["--data", "{images}", "--out", "{out}/m.pt", "--lr", "nan"], "argument --lr"),
    ("train-bsd", ["--data", "{images}", "--out", "{out}"], "is a folder"),
    # predict-bsd
    ("predict-bsd", ["--model", "{out}/none.pt", "--images", "{images}", "--out", "{out}/b.csv"], "argument --model"),
    ("predict-bsd", ["--model", "{model}", "--images", "{images}", "--out", "{out}/b.csv", "--threshold", "1"],
     "argument --threshold: expected a probability in (0, 1)"),
    ("predict-bsd", ["--model", "{model}", "--images", "{out}/none", "--out", "{out}/b.csv"], "argument --images"),
    ("predict-bsd", ["--model", "{model}", "--images", "{images}", "--out", "{model}"], "would overwrite the input"),
    ("predict-bsd", ["--model", "{model}", "--images", "{images}", "--out", "{out}/b.csv"], "model.pt"),
    # ldd-eval
    ("ldd-eval", ["--dataset", "{out}/none", "--json", "{out}/l.json"], "argument --dataset"),
    ("ldd-eval", ["--dataset", "{images}", "--json", "{out}/l.json", "--filter-frames", "0"],
     "argument --filter-frames"),
    ("ldd-eval", ["--dataset", "{images}", "--json", "{out}"], "is a folder"),
    ("ldd-eval", ["--dataset", "{images}", "--json", "{out}/l.json", "--methods", "nope"], "--methods"),
    # trial
    ("trial", ["--dataset", "{out}/none", "--osm", "{grid}", "--json", "{out}/t.json"], "argument --dataset"),
    ("trial", ["--dataset", "{area}", "--osm", "{grid}", "--json", "{out}/t.json", "--q", "1.0"], "argument --q"),
    ("trial", ["--dataset", "{area}", "--osm", "{grid}", "--json", "{out}/t.json", "--odometry-noise", "nan"],
     "argument --odometry-noise"),
    ("trial", ["--dataset", "{area}", "--osm", "{grid}", "--json", "{out}/t.json", "--routes", "0"],
     "argument --routes"),
    ("trial", ["--dataset", "{area}", "--osm", "{grid}", "--json", "{out}/t.json", "--cache-dir", "{city}"],
     "--cache-dir {city}: is a file; expected a folder"),
    ("trial", ["--dataset", "{area}", "--osm", "{grid}", "--json", "{out}"], "is a folder"),
    ("trial", ["--dataset", "{area}", "--osm", "{cross}", "--json", "{out}/t.json", "--q", "0.8", "--cache-dir",
               "{out}/cache"], "no drive roads found inside bbox"),
    ("trial", ["--dataset", "{nan_area}", "--osm", "{grid}", "--json", "{out}/t.json", "--cache-dir", "{out}/cache"],
     "coords.csv: row 7, column 1 (latitude)"),
]


@pytest.mark.parametrize("command, argv, fragment", CASES,
                         ids=[f"{c}-{i}" for i, (c, _, _) in enumerate(CASES)])
def test_bad_input_is_one_line_exit_2_and_leaves_nothing(fx: dict[str, Path], tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str], command: str,
                                                         argv: list[str], fragment: str) -> None:
    out = tmp_path / "scratch"
    out.mkdir()
    before_inputs, before = snapshot(fx["dir"]), snapshot(tmp_path)
    code = main([command, *fill(argv, fx, out)])
    err = capsys.readouterr().err
    line = one_line(err)
    assert code == 2, line
    assert line.startswith(f"mapfilter {command}"), line
    assert fragment.format(**{**{k: str(v) for k, v in fx.items()}, "out": str(out)}) in line
    assert "Traceback" not in err
    assert snapshot(tmp_path) - {"scratch/cache"} == before  # nothing written (a cache folder may be created)
    assert snapshot(fx["dir"]) == before_inputs


def test_debug_shows_the_traceback(fx: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--debug", "evaluate", "--dataset", str(fx["nan_area"])]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().splitlines()[-1].startswith("mapfilter evaluate: error:")
    assert main(["evaluate", "--dataset", str(fx["nan_area"]), "--debug"]) == 2  # after the command too
    assert "Traceback" in capsys.readouterr().err


def test_late_failure_after_the_json_leaves_nothing(fx: dict[str, Path], tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str],
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """The plot fails (disk full) after the JSON was written: neither is left, the message names the plot."""
    import evaluation.commands.evaluate as cmd

    def disk_full(curves: object, steps: object, title: str, target: object, **kw: object) -> None:
        raise OSError(28, "No space left on device", str(target))

    monkeypatch.setattr(cmd, "plot_accuracy_curves", disk_full)
    argv = ["evaluate", "--map", str(fx["city"]), "--routes", "5", "--length", "10",
            "--json", str(tmp_path / "o" / "r.json"), "--plot", str(tmp_path / "o" / "r.png")]
    assert main(argv) == 2
    line = one_line(capsys.readouterr().err)
    assert line == f"mapfilter evaluate: error: {tmp_path / 'o' / 'r.png'}: No space left on device"
    assert snapshot(tmp_path) == set()


def test_demo_refuses_before_writing_anything(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 13: ``demo --alpha 2`` used to leave map.npz and map.png behind."""
    os.chdir(tmp_path)
    assert main(["demo", "--alpha", "2"]) == 2
    assert "--alpha" in one_line(capsys.readouterr().err)
    assert snapshot(tmp_path) == set()


@pytest.mark.skipif(ROOT, reason="root writes into read-only folders; the mapping is checked in test_outputs.py")
def test_read_only_output_folder(fx: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert main(["evaluate", "--map", str(fx["city"]), "--json", str(ro / "r.json")]) == 2
        assert "cannot write in" in one_line(capsys.readouterr().err)
    finally:
        ro.chmod(0o755)


def test_successful_run_commits_every_output(fx: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "new" / "folder"
    assert main(["build-map", "--osm", str(fx["cross"]), "--out", str(out / "m.npz"), "--plot", str(out / "m.png"),
                 "--quiet"]) == 0
    assert snapshot(tmp_path) == {"new", "new/folder", "new/folder/m.npz", "new/folder/m.png"}


# ----------------------------------------------------------------------------- exit codes of exception chains
def test_failure_line_unwraps_interrupts_inside_numba_kernels() -> None:
    """numba turns Ctrl-C in a compiled kernel into ``SystemError ... returned a result with an exception set``."""
    try:
        try:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as exc:
                raise SystemError("<function _numba_unpickle> returned a result with an exception set") from exc
        except SystemError as exc:
            raise SystemError("CPUDispatcher(<function route_search_batch>) returned a result with an "
                              "exception set") from exc
    except SystemError as exc:
        assert failure_line(exc) == (130, "interrupted")
    assert failure_line(OSError(13, "Permission denied", "/x/r.json")) == (2, "error: /x/r.json: Permission denied")
    code, line = failure_line(ZeroDivisionError("division by zero"))
    assert code == 1 and line.startswith("internal error: ZeroDivisionError")


# ----------------------------------------------------------------------------- real interrupts
def interrupt_when_busy(argv: list[str], tmp_path: Path, marker: str = "%|", after: float = 0.5,
                        timeout: float = 240.0) -> tuple[int, str]:
    """Run ``python -m mapfilter ARGV``, send SIGINT once ``marker`` shows on stderr; (exit code, stderr)."""
    env = {**os.environ, "MAPFILTER_CACHE": str(tmp_path / "default-cache")}
    # Ctrl-C as at a terminal: a suite started in the background (``nohup … &``) has SIGINT ignored, which its
    # children inherit and the CLI rightly keeps (exit 0, not 130); a handled signal is reset to the default by exec
    ignored = signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    if ignored:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        proc = subprocess.Popen([sys.executable, "-m", "mapfilter", *argv], cwd=REPO, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True, env=env)
    finally:
        if ignored:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
    chunks: list[str] = []
    seen = threading.Event()

    def read() -> None:
        assert proc.stderr is not None
        while ch := proc.stderr.read(1):
            chunks.append(ch)
            if marker in "".join(chunks[-len(marker):]):
                seen.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        if not seen.wait(timeout):
            pytest.fail(f"no {marker!r} on stderr within {timeout} s: {''.join(chunks)[-2000:]}")
        time.sleep(after)
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            pytest.fail("the command did not stop within 60 s of SIGINT")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        reader.join(timeout=10)
        assert proc.stderr is not None
        proc.stderr.close()
    return proc.returncode, "".join(chunks)


def _assert_interrupted(code: int, err: str, command: str, tmp_path: Path) -> None:
    assert code == 130, err[-2000:]
    assert err.rstrip("\n").split("\n")[-1].split("\r")[-1] == f"mapfilter {command}: interrupted", err[-2000:]
    assert "Traceback" not in err
    left = [p for p in snapshot(tmp_path) if "cache" not in p]
    assert left == [], left


@pytest.mark.parametrize("after", [0.5, 2.0])
def test_ctrl_c_in_a_numba_kernel(fx: dict[str, Path], tmp_path: Path, after: float) -> None:
    """Route search on many virtual users: SIGINT lands inside the compiled ``parallel=True`` kernel (early on,
    this used to crash the interpreter with SIGSEGV; later, it gave a SystemError chain)."""
    code, err = interrupt_when_busy(["evaluate", "--map", str(fx["city"]), "--method", "hamming", "--routes",
                                     "20000", "--length", "40", "--json", str(tmp_path / "o" / "r.json"),
                                     "--plot", str(tmp_path / "o" / "r.png")], tmp_path, marker="route search",
                                    after=after)
    _assert_interrupted(code, err, "evaluate", tmp_path)


def test_interrupt_is_raised_outside_numba_code() -> None:
    """A signal handled while numba's Python code runs is raised at the next ordinary call instead."""
    from evaluation.cli import _raising

    handler = _raising(KeyboardInterrupt)
    numba_like: dict = {"__name__": "numba.core.serialize"}
    exec("import sys\ndef callback(h, done):\n    h(2, sys._getframe())\n    done.append(1)", numba_like)
    previous, done = sys.gettrace(), []

    def ordinary() -> None:
        pass

    with pytest.raises(KeyboardInterrupt):
        numba_like["callback"](handler, done)  # no exception inside numba's code ...
        ordinary()  # ... but at the next ordinary call
    assert done == [1] and sys.gettrace() is previous
    with pytest.raises(KeyboardInterrupt):
        handler(2, sys._getframe())  # outside numba: at once


def test_ctrl_c_during_build_map(fx: dict[str, Path], tmp_path: Path) -> None:
    code, err = interrupt_when_busy(["build-map", "--osm", str(fx["big_grid"]), "--spacing", "1",
                                     "--out", str(tmp_path / "o" / "m.npz"), "--plot", str(tmp_path / "o" / "m.png")],
                                    tmp_path)
    _assert_interrupted(code, err, "build-map", tmp_path)


def test_ctrl_c_during_trial(fx: dict[str, Path], tmp_path: Path) -> None:
    # a particle filter of many particles keeps the filtering busy for seconds after its progress bar shows
    code, err = interrupt_when_busy(["trial", "--dataset", str(fx["area"]), "--osm", str(fx["big_grid"]),
                                     "--spacing", "1", "--q", "0.8", "--method", "particle", "--particles", "400000",
                                     "--json", str(tmp_path / "o" / "t.json"), "--cache-dir", str(tmp_path / "cache")],
                                    tmp_path, marker="trial (particle)", after=1.0)
    _assert_interrupted(code, err, "trial", tmp_path)
    cache = tmp_path / "cache"
    for path in cache.iterdir() if cache.exists() else []:  # a cache is kept, but only complete files
        assert not path.name.startswith("."), path
        if path.suffix == ".npz":
            LocationGraph.load(path)


@pytest.mark.slow
def test_ctrl_c_during_an_experiment_on_worker_processes(fx: dict[str, Path], tmp_path: Path) -> None:
    code, err = interrupt_when_busy(["experiment", "accuracy-sweep", "--map", str(fx["city"]), "--routes", "400",
                                     "--workers", "2", "--out", str(tmp_path / "o")], tmp_path, marker="job/s")
    _assert_interrupted(code, err, "experiment accuracy-sweep", tmp_path)


def test_messages_suggest_no_unsafe_fix(fx: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 21: a text file given as a map, a damaged BSD model: say what the file is not, never "allow_pickle=" or
    torch's "weights_only=False" (both would run code from the file)."""
    assert main(["evaluate", "--map", str(fx["cross"]), "--json", str(tmp_path / "r.json")]) == 2
    line = one_line(capsys.readouterr().err)
    assert "not a map written by mapfilter build-map" in line and "pickle" not in line
    assert main(["predict-bsd", "--model", str(fx["model"]), "--images", str(fx["images"]),
                 "--out", str(tmp_path / "b.csv")]) == 2
    line = one_line(capsys.readouterr().err)
    assert "not a model written by mapfilter train-bsd" in line and "weights_only" not in line and len(line) < 300


def _script_modules() -> list[str]:
    """Every ``python -m`` script module of the project that builds an argument parser."""
    root = Path(__file__).resolve().parents[1]
    return sorted(str(p.relative_to(root).with_suffix("")).replace(os.sep, ".")
                  for p in (root / "evaluation").rglob("*.py")
                  if "CommandParser(" in p.read_text() and p.name not in ("cli.py", "arguments.py"))


@pytest.mark.parametrize("module", _script_modules())
def test_a_scripts_bad_option_is_one_line_and_exit_2(module: str, capsys: pytest.CaptureFixture[str]) -> None:
    """A study's, benchmark's or converter's bad command line (an unknown option, its required ones missing): one
    ``error:`` line, exit 2, no usage block before it."""
    import importlib

    mod = importlib.import_module(module)
    try:
        code = mod.main(["--no-such-option"])
    except SystemExit as exc:  # a main not wrapped by evaluation.exits.script
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ": error: " in err[0], err
    assert "--no-such-option" in err[0] or "the following arguments are required" in err[0], err
