"""mapfilter localise: a live stream in, one JSON line out per observation; bad lines reported, the stream goes on."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evaluation.simulate import dense_walks
from maps.synthetic import synthetic_city
from observation_models import BSDModel, TurnModel
from observation_models.base import Moves
from observation_models.odometry import OdometryModel

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def dense_map_and_stream(tmp_path_factory):
    folder = tmp_path_factory.mktemp("live")
    graph = synthetic_city(seed=2, spacing=2.0)
    graph.save(folder / "dense.npz")
    rng = np.random.default_rng(3)
    walk = dense_walks(graph, 1, 30, rng)[0]
    bits = BSDModel(0.9).simulate_many(walk["states"], graph, rng)
    moves = Moves(graph, walk["states"][:-1], walk["states"][1:], walk["steps_m"])
    odo, turns = OdometryModel(0.05, 0.0).simulate(moves, rng), TurnModel("lr", 0.0, 60.0).simulate(moves, rng)
    lines = []
    for k in range(30):
        row = {"time": 8.0 * k, "observation": bits[k].tolist()}
        if k:
            row["between"] = [float(odo[k - 1]), int(turns[k - 1])]
        lines.append(json.dumps(row))
    return folder, graph, walk, lines


def _run(args, stdin):
    return subprocess.run([sys.executable, "-m", "mapfilter", "localise", *args], input=stdin, capture_output=True,
                          text=True, cwd=REPO, timeout=300)


def test_stream_localises_and_survives_bad_lines(dense_map_and_stream, tmp_path):
    folder, graph, walk, lines = dense_map_and_stream
    bad = ["not json", '{"observation": [1, 0, 2, 0]}', '{"observation": [1, 0, 0, 0], "between": [10.0]}',
           '{"observaton": [1, 0, 0, 0]}']
    stream = "\n".join(lines[:10] + bad + lines[10:]) + "\n"
    res = _run(["--map", str(folder / "dense.npz"), "--observations", 'bsd:{"q": 0.9}', "--transitions",
                'odometry:{"sigma_rel": 0.15, "sigma_min_m": 2.0}', "--transitions", 'turns:{"mode": "lr", '
                '"eps": 0.05, "threshold": 60}', "--geojson", str(tmp_path / "live.geojson"),
                "--html", str(tmp_path / "live.html")], stream)
    assert res.returncode == 0, res.stderr
    out = [json.loads(line) for line in res.stdout.splitlines()]
    assert len(out) == 30  # one line per good observation, flushed as it comes
    errors = [e for e in res.stderr.splitlines() if ": line " in e]
    assert len(errors) == 4 and all(e.startswith("mapfilter localise: stdin: line ") for e in errors)
    assert res.stderr.splitlines()[-1].startswith("mapfilter localise: 30 observations localised, 4 lines refused; "
                                                  "viewer page live.html: ")
    assert {"lat", "lon", "state", "heading_deg", "mode_probability", "entropy", "localised",
            "latency_ms"} <= set(out[-1])
    from maps.geodesy import haversine_m

    err = haversine_m(np.array([out[-1]["lat"], out[-1]["lon"]]), walk["latlon"][-1])
    assert out[-1]["localised"] and err < 10.0
    assert "smoothed_lat" in out[-1]
    assert (tmp_path / "live.html").stat().st_size > 5000 and (tmp_path / "live.geojson").is_file()


def test_empty_stream_localises_nothing_and_says_so(dense_map_and_stream, tmp_path):
    """Issue 21: an empty stream (or one whose every line is refused) is exit 2 with one line, and --html /
    --geojson, which have nothing to show, are said to be left unwritten (they used to be skipped without a word)."""
    folder = dense_map_and_stream[0]
    res = _run(["--map", str(folder / "dense.npz"), "--observations", "bsd", "--html", str(tmp_path / "p.html")], "")
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr.strip() == ("mapfilter localise: error: stdin: no observation localised: the stream was empty; "
                                  "nothing written to --html")
    res = _run(["--map", str(folder / "dense.npz"), "--observations", "bsd", "--output", str(tmp_path / "o.jsonl")],
               "not json\n{}\n")
    assert res.returncode == 2 and "every line of the stream was refused (2)" in res.stderr.splitlines()[-1]
    assert not list(tmp_path.iterdir())  # no page, and no stream file for a stream that localised nothing


def test_bad_arguments_are_one_line(dense_map_and_stream, tmp_path):
    folder = dense_map_and_stream[0]
    res = _run(["--map", str(folder / "dense.npz"), "--observations", "nosuch:Model"], "")
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
    res = _run(["--map", str(folder / "dense.npz"), "--observations", "bsd", "--input", str(tmp_path / "none")], "")
    assert res.returncode == 2 and "--input" in res.stderr


# ----------------------------------------------------------------------------- issue 21
class _Stdin:
    """A stand-in for sys.stdin whose .buffer gives bytes, as the command reads them."""

    def __init__(self, data: bytes) -> None:
        import io

        self.buffer = io.BytesIO(data)


def _main(args, stdin: bytes, monkeypatch, capsys):
    from evaluation.cli import main

    monkeypatch.setattr(sys, "stdin", _Stdin(stdin))
    code = main(["localise", *args])
    out, err = capsys.readouterr()
    return code, out, err


def test_outputs_over_the_inputs_are_refused(dense_map_and_stream, tmp_path, monkeypatch, capsys):
    """Issue 21 cases 1-3: the map, the input stream and another output are never overwritten."""
    folder, _, _, lines = dense_map_and_stream
    import shutil

    shutil.copy(folder / "dense.npz", tmp_path / "m.npz")
    (tmp_path / "s.jsonl").write_text("\n".join(lines) + "\n")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    base = ["--map", str(tmp_path / "m.npz"), "--observations", "bsd"]
    for extra, fragment in (
            (["--output", str(tmp_path / "m.npz")], "would overwrite the input --map"),
            (["--input", str(tmp_path / "s.jsonl"), "--output", str(tmp_path / "s.jsonl")],
             "would overwrite the input --input"),
            (["--output", str(tmp_path / "x"), "--geojson", str(tmp_path / "x")], "both name"),
            (["--input", str(tmp_path)], "is a folder; expected a file"),
            (["--jump", "1"], "argument --jump: expected a probability in [0, 1), got '1'")):
        code, _out, err = _main(base + extra, lines[0].encode() + b"\n", monkeypatch, capsys)
        assert code == 2 and fragment in err and len(err.strip().splitlines()) == 1, err
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # nothing written, nothing changed
    (tmp_path / "link.npz").symlink_to(tmp_path / "m.npz")
    code, _, err = _main(base + ["--output", str(tmp_path / "link.npz")], b"", monkeypatch, capsys)
    assert code == 2 and "would overwrite the input --map" in err


def test_every_bad_line_is_refused_with_its_number_and_the_stream_goes_on(dense_map_and_stream, monkeypatch, capsys):
    """Issue 21 cases 4 and 6, and the live stream checked as strictly as a sequence file."""
    folder, graph, _, _ = dense_map_and_stream
    good = [json.dumps({"time": float(t), "observation": [graph.bsd[s].tolist(), float(graph.heading[s])]})
            for t, s in enumerate((10, 20, 30, 40))]
    bad = {b"[" * 100_000: "nested too deeply",
           b'{"time": 1, "observation": [[1, 0, 0, 1], "north"]}': "observation 2 of 2 (Compass)",
           b'{"time": 1, "observation": [[1, 0, 0, 1], [1, 2]]}': "observation 2 of 2 (Compass)",
           b'{"time": 1, "observation": [[1, 0, 0, 1], 720]}': "compass degrees in [0, 360), got 720",
           b'{"time": 1, "observation": [[1, 0, 0, 1], -90]}': "got -90",
           b'{"time": 1, "observation": [[1, 2, 0, 1], 90]}': "observation 1 of 2 (BSDModel)",
           b'{"time": 0.5, "observation": [[1, 0, 0, 1], 90]}': "time goes backwards (0.5 after 1)",
           b'\xff{"time": 1}': "not UTF-8 text"}
    stream = [good[0].encode(), good[1].encode(), *bad, good[2].encode(), good[3].encode()]
    code, out, err = _main(["--map", str(folder / "dense.npz"), "--observations", "bsd", "--observations",
                            'compass:{"sigma_deg": 20}'], b"\n".join(stream) + b"\n", monkeypatch, capsys)
    assert code == 0
    refusals = [line for line in err.splitlines() if ": line " in line]
    assert len(refusals) == len(bad)
    for k, (line, fragment) in enumerate(zip(refusals, bad.values())):
        assert line.startswith(f"mapfilter localise: stdin: line {k + 3}: ") and fragment in line, line
    assert len(out.splitlines()) == 4 and err.splitlines()[-1] == (
        f"mapfilter localise: 4 observations localised, {len(bad)} lines refused; mode_probability: the posterior "
        "probability that the truth lies within 10 m of the reported state")


def test_a_user_model_that_raises_or_warns(tmp_path, dense_map_and_stream, monkeypatch, capsys):
    """Whatever a user's model raises on a value refuses that line only; its warnings are shown once, named."""
    folder = dense_map_and_stream[0]
    (tmp_path / "moody.py").write_text(
        "import warnings\nimport numpy as np\nfrom observation_models.base import ObservationModel\n"
        "class Moody(ObservationModel):\n"
        "    def log_likelihood(self, observation, graph):\n"
        "        if observation == 3:\n            raise ValueError('three is not allowed')\n"
        "        if observation == 4:\n            return self.log_likelihood(4, graph)\n"
        "        warnings.warn('moody today', RuntimeWarning)\n"
        "        return np.zeros(graph.n_states) - float(observation)\n"
        "    def simulate(self, state, graph, rng):\n        return 0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    lines = [{"observation": v} for v in (1, 3, "x", 4, 2, {"a": 1})]
    code, out, err = _main(["--map", str(folder / "dense.npz"), "--observations", "moody:Moody"],
                           "\n".join(json.dumps(r) for r in lines).encode(), monkeypatch, capsys)
    assert code == 0 and len(out.splitlines()) == 2
    refused = [e for e in err.splitlines() if ": line " in e]
    assert [e.split(": line ")[1].split(":")[0] for e in refused] == ["2", "3", "4", "6"]
    assert "(Moody): Moody.log_likelihood refused 3 (ValueError: three is not allowed)" in refused[0]
    assert "ValueError" in refused[1] and "RecursionError" in refused[2] and "TypeError" in refused[3]
    warned = [e for e in err.splitlines() if "warning" in e]
    assert warned == ["mapfilter localise: warning: Moody: RuntimeWarning: moody today (shown once)"]


def test_a_closed_reader_ends_the_stream_quietly(dense_map_and_stream):
    """``localise | head -1``: the broken pipe ends the stream with exit 0 and no error."""
    import subprocess

    folder, _, _, lines = dense_map_and_stream
    proc = subprocess.Popen([sys.executable, "-m", "mapfilter", "localise", "--map", str(folder / "dense.npz"),
                             "--observations", "bsd"], cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    assert proc.stdin is not None and proc.stdout is not None
    proc.stdin.write((lines[0] + "\n").encode())
    proc.stdin.flush()
    assert json.loads(proc.stdout.readline())["step"] == 0
    proc.stdout.close()  # what head does after its line
    try:
        proc.stdin.write(("\n".join(lines[1:]) + "\n").encode())
        proc.stdin.close()
    except BrokenPipeError:
        pass
    assert proc.wait(timeout=120) == 0
    assert proc.stderr is not None
    err = proc.stderr.read().decode()
    proc.stderr.close()
    assert "error" not in err and "Broken pipe" not in err and "Traceback" not in err, err


def test_the_viewer_page_can_be_thinned(dense_map_and_stream, tmp_path):
    folder, _, _, lines = dense_map_and_stream
    res = _run(["--map", str(folder / "dense.npz"), "--observations", "bsd", "--html", str(tmp_path / "p.html"),
                "--html-max-steps", "5"], "\n".join(lines) + "\n")
    assert res.returncode == 0, res.stderr
    assert "5 of 30 observations" in res.stderr.splitlines()[-1]
    page = (tmp_path / "p.html").read_text()
    data = json.loads(page.split('<script id="trial-data" type="application/json">')[1].split("</script>")[0])
    assert data["n"] == 5 and data["n_observations"] == 30
    assert len(data["observations"]) == 5 and data["observations"][0] == 1 and data["observations"][-1] == 30


def test_an_output_over_the_file_behind_stdin_is_refused(dense_map_and_stream, tmp_path):
    """``localise --output s.jsonl < s.jsonl`` would truncate the stream it reads."""
    import subprocess

    folder, _, _, lines = dense_map_and_stream
    stream = tmp_path / "s.jsonl"
    stream.write_text("\n".join(lines) + "\n")
    with open(stream, "rb") as fh:
        res = subprocess.run([sys.executable, "-m", "mapfilter", "localise", "--map", str(folder / "dense.npz"),
                              "--observations", "bsd", "--output", str(stream)], stdin=fh, capture_output=True,
                             cwd=REPO, timeout=300, check=False)
    assert res.returncode == 2 and b"standard input is that file" in res.stderr
    assert stream.read_text() == "\n".join(lines) + "\n"
