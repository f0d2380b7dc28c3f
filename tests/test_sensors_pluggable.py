"""A sensor is one class: the worked examples through every filter and pipeline, user models by name, bad models."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evaluation.cli import main
from evaluation.sensors import load_model
from evaluation.simulate import virtual_users
from mapfilter import HistogramFilter, NoUTurn, OdometryMotion, ParticleFilter
from maps.errors import DataError
from maps.synthetic import synthetic_city
from observation_models import BSDModel, ObservationModel, TurnModel
from observation_models.base import TransitionModel
from observation_models.example_compass import Compass
from observation_models.example_user_model import JunctionDetector
from observation_models.heading_change import HeadingChangeModel
from observation_models.odometry import OdometryModel


@pytest.fixture(scope="module")
def city():
    return synthetic_city(seed=0)


@pytest.mark.parametrize("sensor", [Compass(10.0), JunctionDetector(0.9, 0.1)])
def test_example_models_in_both_filters(city, sensor):
    """The examples need no change to the filters: bits + the example, fused, localise better than bits alone."""
    rng = np.random.default_rng(0)
    users = virtual_users(city, 30, 20, [BSDModel(0.7), sensor], [TurnModel("lr", 0.0, 60)], rng)
    both = HistogramFilter(city, [BSDModel(0.7), sensor], TurnModel("lr", 0.0, 60), NoUTurn())
    alone = HistogramFilter(city, BSDModel(0.7), TurnModel("lr", 0.0, 60), NoUTurn())
    exact = both.run_batch(users.observations, users.between[0]).estimates
    hit_both = (exact == users.routes).mean()
    hit_alone = (alone.run_batch(users.observations[0], users.between[0]).estimates == users.routes).mean()
    assert hit_both > hit_alone
    pf = ParticleFilter(city, [BSDModel(0.7), sensor], 3000, TurnModel("lr", 0.0, 60), NoUTurn(), seed=1)
    sampled = pf.run_batch(users.observations, users.between[0]).estimates
    assert (sampled[:, -1] == exact[:, -1]).mean() >= 0.8  # the particle filter agrees with the exact one
    # one route, one step at a time: the same models, a list with one observation per model
    pf.reset()
    beliefs = list(pf.run([[o[0][k], o[1][k]] for o in [[users.observations[0][0], users.observations[1][0]]]
                           for k in range(20)], users.between[0][0]))
    assert np.isfinite(beliefs[-1].probabilities).all()


def test_compass_alone_finds_the_direction(city):
    b = HistogramFilter(city, Compass(5.0)).step(90.0)
    top, _ = b.top_k(20)
    err = (city.heading[top] - 90.0 + 180) % 360 - 180
    assert np.abs(err).max() < 10


def test_a_compass_with_outliers_is_a_density_and_draws_them(city):
    """The outlier component keeps the likelihood a density over headings (∫ dθ = 1, per radian as the von
    Mises part), is the von Mises density at weight 0, bounds how far one wild reading moves the belief, and
    is what ``simulate`` draws; σ only rescales the log-likelihood without it, and not beside it."""
    from observation_models.parameters import free_parameters

    grid = np.arange(0.0, 360.0, 0.05)
    plain, robust = Compass(20.0), Compass(20.0, outlier_weight=0.1)
    for model in (plain, robust):
        dens = np.exp([model.log_likelihood(z, city)[0] for z in grid])
        assert np.sum(dens) * np.radians(0.05) == pytest.approx(1.0, abs=1e-6)
    opposite = (city.heading[0] + 180.0) % 360.0
    assert robust.log_likelihood(opposite, city)[0] >= np.log(0.1 / (2 * np.pi))
    assert plain.log_likelihood(opposite, city)[0] < np.log(0.1 / (2 * np.pi)) - 10
    rng = np.random.default_rng(0)
    draws = np.array([robust.simulate(0, city, rng) for _ in range(20000)])
    off = np.abs((draws - city.heading[0] + 180.0) % 360.0 - 180.0)
    assert 0.045 < (off > 90.0).mean() < 0.055  # half of the 10 % uniform draws lie beyond 90°
    assert [p.rescale_power for p in free_parameters(plain)] == [-2.0, None]
    assert [p.rescale_power for p in free_parameters(robust)] == [None, None]
    assert repr(robust) == "Compass(sigma_deg=20, outlier_weight=0.1)" and repr(plain) == "Compass(sigma_deg=20)"


def test_heading_change_and_odometry_on_a_dense_map():
    dense = synthetic_city(seed=1, spacing=2.0)
    hf = HistogramFilter(dense, BSDModel(0.8), [OdometryModel(0.1, 1.0), HeadingChangeModel(5.0)],
                         OdometryMotion(max_distance_m=20.0))
    hf.step(dense.bsd[0])
    b = hf.step(dense.bsd[5], (10.0, 0.0))
    assert np.isfinite(b.probabilities).all() and b.probabilities.sum() == pytest.approx(1.0)


def test_evaluate_map_with_the_compass_example(tmp_path):
    map_path = tmp_path / "city.npz"
    synthetic_city(seed=0).save(map_path)
    out = tmp_path / "e.json"
    assert main(["evaluate", "--map", str(map_path), "--method", "bayes", "--turns", "lr", "--routes", "20",
                 "--length", "15", "--observations", "bsd", "--observations", 'compass:{"sigma_deg": 20}',
                 "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert any("Compass" in m for m in payload["simulated_observations"])
    assert payload["top1"][-1] > 0.5
    # a module:Class spec (the user example, by its path) and a transition model by name
    assert main(["evaluate", "--map", str(map_path), "--method", "bayes", "--turns", "none", "--routes", "5",
                 "--length", "8", "--observations", "observation_models.example_user_model:JunctionDetector",
                 "--transitions", 'heading-change:{"sigma_deg": 15}', "--json", str(out)]) == 0


def test_experiment_with_a_user_model(tmp_path):
    map_path = tmp_path / "city.npz"
    synthetic_city(seed=0).save(map_path)
    out = tmp_path / "cmp"
    assert main(["experiment", "compare", "--map", str(map_path), "--out", str(out), "--methods", "bayes,viterbi",
                 "--routes", "10", "--length", "10", "--observations", "bsd", "--observations",
                 'compass:{"sigma_deg": 15}']) == 0
    curves = json.loads((out / "compare_details.json").read_text())["curves"]
    assert curves["bayes"]["observations"] == ["bsd", 'compass:{"sigma_deg": 15}']


def test_dense_experiment_with_a_simulated_compass(tmp_path):
    """The trial pipeline (localise_sequence, score) with the example sensor, on virtual users."""
    map_path = tmp_path / "dense.npz"
    synthetic_city(seed=2, spacing=2.0).save(map_path)
    out = tmp_path / "dense"
    assert main(["experiment", "dense", "--map", str(map_path), "--out", str(out), "--routes", "4", "--length", "15",
                 "--methods", "bayes", "--sensor", 'compass:{"sigma_deg": 15}']) == 0
    assert json.loads((out / "dense.json").read_text())["curves"]["bayes"]["within_5m"]


class NotAModel:
    def log_likelihood(self, observation, graph):
        return np.zeros(graph.n_states)


class ReturnsNaN(ObservationModel):
    def __init__(self, value: float = float("nan")) -> None:
        self.value = value

    def log_likelihood(self, observation, graph):
        out = np.zeros(graph.n_states)
        out[3] = self.value
        return out

    def simulate(self, state, graph, rng):
        return 0


@pytest.mark.parametrize("spec, match", [
    ("nosuch_module_xyz:Model", "cannot import module 'nosuch_module_xyz'"),
    ("observation_models.bsd:NoSuchClass", "has no 'NoSuchClass'"),
    ("test_sensors_pluggable:NotAModel", "missing simulate"),
    ("bsd:{not json}", "not valid JSON"),
    ('bsd:{"frobnicate": 1}', "takes no argument 'frobnicate'"),
    ('bsd:{"q": 7}', "q: expected a classifier accuracy"),
    ("justaname", "registered name"),
])
def test_bad_model_specs_are_one_line(spec, match):
    with pytest.raises(DataError, match=match) as info:
        load_model(spec, ObservationModel)
    assert "\n" not in str(info.value)


def test_bad_model_on_the_command_line_exits_2(tmp_path, capsys):
    map_path = tmp_path / "city.npz"
    synthetic_city(seed=0).save(map_path)
    assert main(["evaluate", "--map", str(map_path), "--method", "bayes", "--observations", "nosuch:Model",
                 "--json", str(tmp_path / "o.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nosuch" in err[0]
    assert not (tmp_path / "o.json").exists()


@pytest.mark.parametrize("value, word", [(float("nan"), "NaN"), (float("inf"), r"\+inf")])
def test_model_returning_nan_or_inf_is_named(city, value, word):
    bad = ReturnsNaN(value)
    for filt in (HistogramFilter(city, [BSDModel(0.8), bad]), ParticleFilter(city, bad, 100)):
        with pytest.raises(DataError, match=f"ReturnsNaN.*{word}"):
            filt.step([city.bsd[0], 0] if len(filt.observation_models) == 2 else 0)
    with pytest.raises(DataError, match=f"ReturnsNaN.*{word}"):
        HistogramFilter(city, bad).run_batch(np.zeros((2, 3)))


def test_transition_model_protocol_is_checked(city):
    with pytest.raises(DataError, match="not a observation_models.base.TransitionModel"):
        HistogramFilter(city, BSDModel(0.8), transitions=[BSDModel(0.8)])
    with pytest.raises(DataError, match="not a observation_models.base.ObservationModel"):
        HistogramFilter(city, NotAModel())
    assert issubclass(TurnModel, TransitionModel)


# ----------------------------------------------------------------------------- issue 21: plug-ins fail as input
@pytest.mark.parametrize("source, spec, message", [
    ("1 / 0\n", "boom:Thing", "cannot import module 'boom' for spec 'boom:Thing': ZeroDivisionError: division by zero"),
    ("def broken(:\n", "boom:Thing", "cannot import module 'boom' for spec 'boom:Thing': SyntaxError: invalid syntax"),
    ("import nosuch_dependency_xyz\n", "boom:Thing", "ModuleNotFoundError: No module named 'nosuch_dependency_xyz'"),
    ("raise SystemError('half installed')\n", "boom:Thing", "SystemError: half installed"),
    (("from observation_models.base import ObservationModel\n"
      "class Thing(ObservationModel):\n"
      "    def __init__(self, level: int = 1):\n"
      "        if level > 3:\n            raise ValueError(f'level {level} is too high')\n"
      "    def log_likelihood(self, observation, graph):\n        return 0\n"
      "    def simulate(self, state, graph, rng):\n        return 0\n"),
     'boom:Thing:{"level": 7}', "boom:Thing:{\"level\": 7}': Thing refused its arguments: ValueError: level 7 is too high"),
    (("from observation_models.base import ObservationModel\n"
      "class Thing(ObservationModel):\n"
      "    def __init__(self, level: int = 1, name: str = 'x', scale: float = 1.0):\n        pass\n"
      "    def log_likelihood(self, observation, graph):\n        return 0\n"
      "    def simulate(self, state, graph, rng):\n        return 0\n"),
     'boom:Thing:{"level": "high"}', 'level: expected an integer, got "high"'),
])
def test_a_plug_in_that_cannot_load_is_one_line_naming_the_spec(tmp_path, monkeypatch, source, spec, message):
    """Issue 21 cases 7 and 9: whatever a plug-in raises while it loads is bad input naming the spec, not our bug."""
    (tmp_path / "boom.py").write_text(source)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(__import__("sys").modules, "boom", raising=False)
    with pytest.raises(DataError) as info:
        load_model(spec, ObservationModel)
    assert message in str(info.value) and "\n" not in str(info.value)


SHIPPED_BAD = [
    ('bsd:{"q": "high"}', 'q: expected a number, got "high"'), ('bsd:{"q": NaN}', "q: expected a classifier accuracy"),
    ('bsd:{"q": true}', "q: expected a number, got true"), ('bsd:{"q": 0.2}', "q: expected a classifier accuracy"),
    ('compass:{"sigma_deg": 0}', "sigma_deg: expected degrees > 0"), ('compass:{"sigma_deg": "10"}', "sigma_deg"),
    ('compass:{"outlier_weight": 1}', "compass outlier_weight: expected a weight in [0, 1)"),
    ('junction-detector:{"hit_rate": 2}', "hit_rate: expected a probability in [0, 1], got 2"),
    ('junction-detector:{"hit_rate": NaN}', "hit_rate: expected a probability in [0, 1], got nan"),
    ('junction-detector:{"false_alarm": -0.1}', "false_alarm: expected a probability in [0, 1]"),
    ('soft-bsd:{"eps": 0.7}', "eps: expected a value in (0, 0.5)"), ('soft-bsd:{"tpr": 1.5}', "tpr: expected a prob"),
    ('soft-bsd:{"confidence": -1}', "confidence: expected a value > 0"),
]
SHIPPED_BAD_TRANSITIONS = [
    ('turns:{"mode": "sideways"}', "turn mode: expected one of"), ('turns:{"mode": ["lr"]}', "mode: expected text"),
    ('turns:{"eps": 1}', "turn eps: expected an error rate in [0, 1)"), ('turns:{"threshold": "30"}', "threshold"),
    ('heading-change:{"sigma_deg": Infinity}', "heading-change sigma: expected degrees > 0"),
    ('heading-change:{"outlier_weight": 1}', "outlier_weight: expected a weight in [0, 1)"),
    ('odometry:{"sigma_rel": -0.1}', "odometry sigma_rel: expected a finite value >= 0"),
    ('odometry:{"cutoff_sigmas": 0}', "odometry cutoff_sigmas: expected a value > 0"),
]


@pytest.mark.parametrize("spec, message", SHIPPED_BAD + SHIPPED_BAD_TRANSITIONS)
def test_every_shipped_model_checks_its_parameters_when_built(spec, message):
    """Issue 21 cases 8 and 10: range-checked at load (exit 2 naming the spec and the parameter), not per line."""
    protocol = ObservationModel if (spec, message) in SHIPPED_BAD else TransitionModel
    with pytest.raises(DataError) as info:
        load_model(spec, protocol)
    assert message in str(info.value) and spec in str(info.value), str(info.value)


@pytest.mark.parametrize("model, good, bad", [
    (BSDModel(0.8), [1, 0, 0, 1], [[1, 0, 0], [1, 0, 0, 2], [True, False, True, False], "1001", None, {"a": 1}]),
    (Compass(15.0), 359.5, [360, -90, 720, "north", [1, 2], True, float("nan")]),
    (JunctionDetector(0.9, 0.1), 1, [2, 0.5, True, "1", [1]]),
])
def test_shipped_models_check_each_observation(model, good, bad):
    model.check_observation(good)
    for value in bad:
        with pytest.raises(DataError):
            model.check_observation(value)


@pytest.mark.parametrize("model, good, bad", [
    (OdometryModel(0.1, 1.0), 10.5, [-1, "10", True, [10.0], float("inf")]),
    (TurnModel("lr", 0.0, 60), 2, [3, 1.5, True, "1", [1]]),
    (HeadingChangeModel(10.0), -179.0, [181, "x", False, float("nan")]),
])
def test_shipped_transition_models_check_each_measurement(model, good, bad):
    model.check(good)
    for value in bad:
        with pytest.raises(DataError):
            model.check(value)


def test_a_model_raising_on_a_value_is_named_and_the_filter_is_unchanged(city):
    """What a user's model raises in a step is a DataError naming it, raised before the belief moves."""
    class Fussy(ObservationModel):
        def log_likelihood(self, observation, graph):
            if observation < 0:
                raise TypeError("negative observations are not my kind")
            return np.zeros(graph.n_states) - observation * (graph.bsd[:, 0] == 1)

        def simulate(self, state, graph, rng):
            return 0

    filt, ref = HistogramFilter(city, Fussy(), motion=NoUTurn()), HistogramFilter(city, Fussy(), motion=NoUTurn())
    for f in (filt, ref):
        f.step(1.0)
    with pytest.raises(DataError, match=r"observation \(Fussy\): Fussy.log_likelihood refused -1 \(TypeError"):
        filt.step(-1)
    assert filt.t == ref.t == 1
    np.testing.assert_array_equal(filt.step(2.0).probabilities, ref.step(2.0).probabilities)


def test_a_bad_value_is_named_at_a_plain_index(city):
    """Issue 21: model errors said ``index (np.int64(3),)``; now ``index 3``."""
    with pytest.raises(DataError) as info:
        HistogramFilter(city, ReturnsNaN()).step(0)
    assert "returned NaN at index 3" in str(info.value) and "np.int64" not in str(info.value)
