"""Likelihoods held by classes of states (``ObservationModel.class_table``): the same numbers as the full table.

A BSD model's likelihood depends on a state only through its four map bits,
so the filters hold 16 rows and the class of each state instead of an (N, 16)
table and its linear copy. Every filter must give, from the classes, what it
gives from the table: the same model with its ``class_table`` hidden is the
reference.
"""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.simulate import dense_walks
from mapfilter import HistogramFilter, NoUTurn, OdometryMotion, ParticleFilter, UniformSuccessors
from mapfilter._setup import ObservationSetup
from maps.errors import DataError
from maps.synthetic import CityParams, synthetic_city
from maps.turns import route_turns
from observation_models import BSDModel, ConfusionBSDModel, TurnModel
from observation_models.base import ObservationModel, Tempered
from observation_models.bsd import JointBSDModel, RawConfusionBSDModel, raw_categories
from observation_models.odometry import OdometryModel


@pytest.fixture(scope="module")
def city():
    return synthetic_city(seed=3, params=CityParams(blocks_x=4, blocks_y=3))


@pytest.fixture(scope="module")
def dense_city():
    return synthetic_city(seed=1, params=CityParams(blocks_x=4, blocks_y=3), spacing=2.0)


class TableOnly(ObservationModel):
    """A model as its full table only: ``model`` with its ``class_table`` hidden (the reference)."""

    def __init__(self, model: ObservationModel) -> None:
        self.model = model
        self.consumes = model.consumes

    def check_observation(self, observation):
        return self.model.check_observation(observation)

    def log_likelihood(self, observation, graph):
        return self.model.log_likelihood(observation, graph)

    def simulate(self, state, graph, rng):
        return self.model.simulate(state, graph, rng)

    def table(self, graph):
        return self.model.table(graph)

    def encode(self, observations):
        return self.model.encode(observations)


def _raw_model(graph):
    _, n_cat = raw_categories(graph)
    return RawConfusionBSDModel(np.random.default_rng(2).uniform(0.1, 0.9, (4, n_cat)))


def _models(graph):
    confusion = np.random.default_rng(1).dirichlet(np.ones(16), size=16)
    return [BSDModel(0.8), ConfusionBSDModel(np.array([0.7, 0.9, 0.6, 0.8]), np.array([0.8, 0.6, 0.9, 0.7])),
            JointBSDModel(confusion), Tempered(BSDModel(0.75), 0.6), _raw_model(graph)]


def test_every_class_table_is_its_table(city):
    """Each state's row of a model's table is its class's row, bit for bit; and a BSD pattern model has 16 classes."""
    for model in _models(city):
        classes, rows = model.class_table(city)
        assert classes.shape == (city.n_states,)
        np.testing.assert_array_equal(rows[classes], model.table(city))
    classes, rows = BSDModel(0.8).class_table(city)
    assert rows.shape == (16, 16) and classes.dtype == np.uint8


def _users(graph, n_routes, n_steps, seed):
    from evaluation.simulate import random_routes

    rng = np.random.default_rng(seed)
    routes = random_routes(graph, n_routes, n_steps, rng)
    turns = np.stack([route_turns(graph.heading, r, "binary", 30.0)[: n_steps - 1] for r in routes]).astype(np.int64)
    return routes, rng, turns


@pytest.fixture(params=["classes", "spread"])
def read(request, monkeypatch):
    """How a filter reads a model held by classes: through the classes (a large map's way, forced here), or
    spread out over the states (a small map's)."""
    from mapfilter import _setup

    monkeypatch.setattr(_setup, "SPREAD_CLASSES_BYTES", 0 if request.param == "classes" else 1 << 40)
    return request.param


@pytest.mark.parametrize("motion", [UniformSuccessors(), NoUTurn(jump_probability=0.01)], ids=["uniform", "no-uturn"])
@pytest.mark.parametrize("threshold", [0.0, 1e-8], ids=["exact", "active"])
def test_a_filter_on_classes_steps_as_on_the_table(city, motion, threshold, read):
    """Step by step and in a batch, the histogram filter gives the same posteriors from the classes as from the
    table (read through the classes, the prior's mean likelihood is summed by class: within rounding; spread
    out, exactly); the particle filter the same particles."""
    rtol = 1e-12 if read == "classes" else 0.0
    routes, rng, turns = _users(city, 3, 20, seed=4)
    tm = TurnModel("binary", 0.02, 30.0)
    for model in _models(city):
        obs = model.simulate_many(routes, city, rng)
        on_classes = HistogramFilter(city, model, tm, motion, active_threshold=threshold)
        on_table = HistogramFilter(city, TableOnly(model), tm, motion, active_threshold=threshold)
        assert on_classes.setup.obs.classed[0] is not None and on_table.setup.obs.classed[0] is None
        assert on_classes.setup.obs.reads_classes(0) == (read == "classes")
        for r in range(len(routes)):
            on_classes.reset(), on_table.reset()
            for m in range(obs.shape[1]):
                between = None if m == 0 else int(turns[r, m - 1])
                a, b = on_classes.step(obs[r, m], between), on_table.step(obs[r, m], between)
                assert a.argmax == b.argmax
                np.testing.assert_allclose(a.probabilities, b.probabilities, rtol=rtol, atol=1e-300 if rtol else 0)
        ba, bb = on_classes.run_batch(obs, turns), on_table.run_batch(obs, turns)
        np.testing.assert_array_equal(ba.estimates, bb.estimates)
        np.testing.assert_allclose(ba.max_probability, bb.max_probability, rtol=rtol)
    model = _models(city)[1]
    obs = model.simulate_many(routes, city, rng)
    pa = ParticleFilter(city, model, 300, tm, motion, seed=5)
    pb = ParticleFilter(city, TableOnly(model), 300, tm, motion, seed=5)
    for m in range(obs.shape[1]):
        between = None if m == 0 else int(turns[0, m - 1])
        pa.step(obs[0, m], between), pb.step(obs[0, m], between)
        np.testing.assert_array_equal(pa.state, pb.state)
    np.testing.assert_array_equal(pa.run_batch(obs, turns).estimates, pb.run_batch(obs, turns).estimates)


def test_the_along_road_step_on_classes_is_the_step_on_the_table(dense_city, read):
    """The dense odometry step along the roads (updated as it predicts, or after it with a jump; exact and on the
    active set) reads a class's row."""
    rng = np.random.default_rng(0)
    trans = [OdometryModel(0.15, 2.0), TurnModel("lr", 0.05, 60.0)]
    for model in (BSDModel(0.8), JointBSDModel(np.random.default_rng(1).dirichlet(np.ones(16), size=16))):
        for threshold, jump in ((0.0, 0.0), (0.0, 1e-3), (1e-30, 1e-3)):
            filters = [HistogramFilter(dense_city, m, trans, OdometryMotion(30.0, jump_probability=jump),
                                       active_threshold=threshold) for m in (model, TableOnly(model))]
            assert filters[0].setup.road is not None
            for walk in dense_walks(dense_city, 2, 25, rng):
                obs = model.simulate_many(walk["states"], dense_city, rng)
                codes = route_turns(dense_city.heading, walk["states"], "lr", 60.0)
                between = list(zip(walk["steps_m"], [int(c) for c in codes]))
                for f in filters:
                    f.reset()
                for m in range(len(obs)):
                    a, b = (f.step(obs[m], None if m == 0 else between[m - 1]) for f in filters)
                    assert a.argmax == b.argmax
                    np.testing.assert_allclose(a.probabilities, b.probabilities, rtol=1e-12, atol=1e-300)


def test_a_filter_on_classes_holds_no_table(city, monkeypatch):
    """Neither the model's (N, 16) table nor its linear copy is built: the filter holds the classes."""
    from mapfilter import _setup

    monkeypatch.setattr(_setup, "SPREAD_CLASSES_BYTES", 0)
    model = BSDModel(0.8)
    hf = HistogramFilter(city, model, TurnModel("binary", 0.0, 30.0))
    hf.step(city.bsd[0]), hf.step(city.bsd[1], 0)
    assert getattr(model, "_cache", None) is None
    lik_t = hf._tabulated_likelihood(0)[0]
    assert lik_t.shape == (16, 16)
    assert hf.setup.obs.table_bytes(city.n_states) < 16 * 16 * 8 * city.n_states / 10


@pytest.mark.parametrize("n_rows, dtype", [(16, np.uint8), (256, np.uint8), (257, np.uint16), (65_536, np.uint16),
                                           (65_537, np.int64)])
def test_classes_are_held_in_the_narrowest_index_type(city, n_rows, dtype):
    """Every dense step reads each state's class: one byte per state where the rows allow it, the same classes."""
    n = city.n_states
    classes = (np.arange(n, dtype=np.int64) * 7919) % n_rows
    classes[-1] = n_rows - 1  # the largest class survives the narrowing
    setup = ObservationSetup(city, BadClasses(classes, np.zeros((n_rows, 16))))
    held = setup.classed[0][0]
    assert held.dtype == dtype
    np.testing.assert_array_equal(held.astype(np.int64), classes)


class BadClasses(BSDModel):
    def __init__(self, classes, rows):
        super().__init__(0.8)
        self._bad = (classes, rows)

    def class_table(self, graph):
        return self._bad


@pytest.mark.parametrize("classes, rows, says", [
    (np.zeros(3, dtype=np.int64), np.zeros((1, 16)), "integer classes"),
    (None, np.zeros((1, 16)), "integer classes"),
    ("full", np.zeros((1, 16)), "classes must lie in 0 .. 0"),
    ("zeros", np.full((1, 16), np.nan), "NaN"),
    ("zeros", np.zeros(16), "rows, got shape"),
])
def test_a_bad_class_table_is_refused_with_the_model_named(city, classes, rows, says):
    n = city.n_states
    if isinstance(classes, str):
        classes = np.full(n, 1, dtype=np.int64) if classes == "full" else np.zeros(n, dtype=np.int64)
    elif classes is None:
        classes = np.zeros(n)  # floats
    with pytest.raises(DataError, match="BadClasses") as err:
        ObservationSetup(city, BadClasses(classes, rows))
    assert says in str(err.value)


def test_a_subclass_with_its_own_p_one_is_not_classed_by_its_parents_patterns(city):
    """A user's model that derives from ours and overrides how a state's bits are read is computed its way."""

    class Noisier(BSDModel):
        def p_one(self, graph):
            p = super().p_one(graph).copy()
            p[::2] = 0.5  # every other state: no information, whatever its map bits
            return p

    class OwnTable(JointBSDModel):
        def _log_table(self, graph):
            return np.zeros((graph.n_states, 16))

    for model in (Noisier(0.8), OwnTable(np.full((16, 16), 1 / 16))):
        assert model.class_table(city) is None
    np.testing.assert_array_equal(Noisier(0.8).table(city)[0], np.log(np.full(16, 0.5 ** 4)))
    setup = ObservationSetup(city, Noisier(0.8))
    assert setup.classed[0] is None and setup.tabulated(0)
