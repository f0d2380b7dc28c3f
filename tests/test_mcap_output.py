"""trial --mcap and localise --mcap: read back with mcap.reader, one LocationFix per observation, the trial's own error."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from _osm_city import write_city
from _ros_bags import city_route

from evaluation.cli import main
from evaluation.dense.sequence_files import write_sequence
from evaluation.robots.mcap_output import POSTERIOR_POINTS, write_route_mcap
from maps.errors import DataError
from maps.geodesy import haversine_m


def read_mcap(path: Path) -> tuple[dict[str, list[tuple[int, dict]]], dict[str, str], dict[str, dict]]:
    """{topic: [(log time, message)]}, {topic: schema name}, {metadata name: record} of an MCAP file."""
    from mcap.reader import make_reader

    messages: dict[str, list[tuple[int, dict]]] = defaultdict(list)
    schemas: dict[str, str] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            assert message.log_time == message.publish_time
            messages[channel.topic].append((message.log_time, json.loads(message.data)))
            schemas[channel.topic] = schema.name
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return dict(messages), schemas, meta


@pytest.fixture(scope="module")
def city(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("mcap_city")
    seq = city_route()
    return {"root": root, "osm": write_city(root / "city.osm"), "csv": write_sequence(root / "city.csv", seq),
            "seq": seq}


@pytest.fixture(scope="module")
def trial_run(city) -> dict:
    out = city["root"] / "run"
    out.mkdir()
    assert main(["trial", "--sequence", str(city["csv"]), "--osm", str(city["osm"]), "--spacing", "2", "--quiet",
                 "--cache-dir", str(city["root"] / "cache"), "--json", str(out / "t.json"),
                 "--mcap", str(out / "t.mcap")]) == 0
    messages, schemas, meta = read_mcap(out / "t.mcap")
    return {"payload": json.loads((out / "t.json").read_text()), "messages": messages, "schemas": schemas,
            "meta": meta}


def test_trial_mcap_has_one_location_fix_per_observation(trial_run, city):
    seq, msgs = city["seq"], trial_run["messages"]
    n = seq.n_steps
    assert trial_run["schemas"] == {"/truth": "foxglove.LocationFix", "/estimate": "foxglove.LocationFix",
                                    "/smoothed": "foxglove.LocationFix", "/posterior": "foxglove.GeoJSON",
                                    "/map": "foxglove.GeoJSON", "/bits": "mapfilter.Bits", "/error": "mapfilter.Error"}
    for topic in ("/truth", "/estimate", "/smoothed", "/posterior", "/bits", "/error"):
        assert len(msgs[topic]) == n, topic
    stamps = [round(t * 1e9) for t in seq.time_s]  # the observations' times
    for topic in ("/truth", "/estimate"):
        assert [t for t, _ in msgs[topic]] == stamps
        for t, m in msgs[topic]:
            assert m["timestamp"]["sec"] * 1_000_000_000 + m["timestamp"]["nsec"] == t
            assert {"latitude", "longitude", "altitude", "position_covariance", "position_covariance_type"} <= set(m)
    truth = np.array([[m["latitude"], m["longitude"]] for _, m in msgs["/truth"]])
    np.testing.assert_allclose(truth, seq.truth_latlon, atol=1e-9)
    assert [m["observed"] for _, m in msgs["/bits"]] == seq.bits.tolist()


def test_the_last_estimates_error_is_the_trials_error(trial_run):
    msgs, payload = trial_run["messages"], trial_run["payload"]
    (_, est), (_, truth) = msgs["/estimate"][-1], msgs["/truth"][-1]
    error = float(haversine_m(np.array([est["latitude"], est["longitude"]]),
                              np.array([truth["latitude"], truth["longitude"]])))
    assert payload["n_routes"] == 1
    assert error == pytest.approx(payload["median_error_m"][-1], abs=1e-3)  # the JSON rounds to 1 mm
    assert msgs["/error"][-1][1]["error_m"] == pytest.approx(error, abs=1e-4)
    smoothed = msgs["/error"][-1][1]["smoothed_error_m"]
    assert smoothed == pytest.approx(payload["smoothed"]["median_error_m"][-1], abs=1e-3)


def test_posterior_map_and_metadata(trial_run, city):
    msgs = trial_run["messages"]
    first = json.loads(msgs["/posterior"][0][1]["geojson"])
    probs = [f["properties"]["probability"] for f in first["features"]]
    assert 10 < len(probs) <= POSTERIOR_POINTS and probs == sorted(probs, reverse=True)
    last = json.loads(msgs["/posterior"][-1][1]["geojson"])["features"]
    assert last[0]["properties"]["probability"] > probs[0]  # the posterior concentrates along the route
    assert len(msgs["/map"]) == 1 and msgs["/map"][0][0] == msgs["/estimate"][0][0]
    kinds = {f["properties"]["kind"] for f in json.loads(msgs["/map"][0][1]["geojson"])["features"]}
    assert kinds == {"road", "building"}  # the trial's map is OSM: roads and buildings
    meta = trial_run["meta"]["mapfilter"]
    assert meta["command"] == "trial" and "the time column of" in meta["times"]


def test_trial_mcap_of_a_dataset_route_uses_the_converters_clock(tmp_path, capsys):
    from test_trial_design import _write_route_area

    osm = write_city(tmp_path / "city.osm")
    area = _write_route_area(tmp_path / "area", [((100.0, 105.0), (100.0, 195.0)), ((105.0, 200.0), (295.0, 200.0))],
                             np.random.default_rng(3), 0)
    out = tmp_path / "d.mcap"
    assert main(["trial", "--dataset", str(area), "--osm", str(osm), "--spacing", "2", "--no-smoothing", "--quiet",
                 "--cache-dir", str(tmp_path / "cache"), "--json", str(tmp_path / "d.json"), "--mcap", str(out)]) == 0
    assert "MCAP times: distance travelled at 1.4 m/s" in capsys.readouterr().out
    msgs, _, meta = read_mcap(out)
    assert "/smoothed" not in msgs and len(msgs["/truth"]) == len(msgs["/estimate"]) > 10
    assert msgs["/estimate"][0][0] == 0 and "1.4 m/s" in meta["mapfilter"]["times"]


def test_localise_mcap(tmp_path, capsys):
    import subprocess
    import sys

    from test_localise import REPO

    from evaluation.simulate import dense_walks
    from maps.synthetic import synthetic_city
    from observation_models import BSDModel

    graph = synthetic_city(seed=2, spacing=2.0)
    graph.save(tmp_path / "dense.npz")
    rng = np.random.default_rng(3)
    walk = dense_walks(graph, 1, 12, rng)[0]
    bits = BSDModel(0.9).simulate_many(walk["states"], graph, rng)
    for with_time in (True, False):
        lines = [json.dumps({**({"time": 100.0 + 8.0 * k} if with_time else {}), "observation": bits[k].tolist(),
                             **({"between": float(walk["steps_m"][k - 1])} if k else {})}) for k in range(12)]
        out = tmp_path / f"live{with_time}.mcap"
        res = subprocess.run([sys.executable, "-m", "mapfilter", "localise", "--map", str(tmp_path / "dense.npz"),
                              "--observations", 'bsd:{"q": 0.9}', "--transitions", "odometry", "--mcap", str(out)],
                             input="\n".join(lines) + "\n", capture_output=True, text=True, cwd=REPO, timeout=300,
                             check=False)
        assert res.returncode == 0, res.stderr
        assert len(res.stdout.splitlines()) == 12
        msgs, _, _ = read_mcap(out)
        assert "/truth" not in msgs and len(msgs["/estimate"]) == 12 and len(msgs["/posterior"]) == 12
        want = [round((100.0 + 8.0 * k) * 1e9) if with_time else k * 1_000_000_000 for k in range(12)]
        assert [t for t, _ in msgs["/estimate"]] == want
        assert [m["observed"] for _, m in msgs["/bits"]] == bits.tolist()
        assert ("one second per observation" in res.stderr) == (not with_time)
        assert json.loads(msgs["/map"][0][1]["geojson"])["features"]  # roads drawn from the map's graph


@pytest.mark.parametrize(("extra", "fragment"), [
    (["--mcap", "{root}"], "--mcap {root}: is a folder"),
    (["--mcap", "{json}"], "both name {json}"),
    (["--mcap", "{csv}"], "would overwrite the input"),
    (["--mcap", ""], "argument --mcap: expected a file name to write"),
    (["--mcap", "{root}/city.osm/x.mcap"], "is a file; expected a folder there"),
])
def test_trial_mcap_bad_paths(city, tmp_path, capsys, extra, fragment):
    fill = {"root": str(tmp_path), "json": str(tmp_path / "t.json"), "csv": str(city["csv"])}
    (tmp_path / "city.osm").write_text("x")
    argv = ["trial", "--sequence", str(city["csv"]), "--osm", str(city["osm"]), "--quiet",
            "--json", str(tmp_path / "t.json"), *[a.format(**fill) for a in extra]]
    before = sorted(tmp_path.rglob("*"))
    assert main(argv) == 2
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert len(err) == 1 and err[0].startswith("mapfilter trial: error: ")
    assert fragment.format(**fill) in err[0], err[0]
    assert sorted(tmp_path.rglob("*")) == before


def test_localise_mcap_bad_path(tmp_path, capsys):
    from maps.synthetic import synthetic_city

    synthetic_city(seed=2, spacing=2.0).save(tmp_path / "d.npz")
    before = sorted(tmp_path.rglob("*"))
    assert main(["localise", "--map", str(tmp_path / "d.npz"), "--observations", "bsd", "--mcap", str(tmp_path)]) == 2
    assert "--mcap" in capsys.readouterr().err and sorted(tmp_path.rglob("*")) == before


def test_times_before_1970_are_refused(tmp_path):
    with pytest.raises(DataError, match="before 1970"):
        write_route_mcap(tmp_path / "x.mcap", np.zeros((2, 2)), np.array([-1.0, 0.0]))
    assert not list(tmp_path.iterdir())
