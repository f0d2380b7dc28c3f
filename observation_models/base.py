"""The two sensor protocols every filter and matcher accepts.

A filter step is: move by the motion model, weigh each possible move by what
was measured *between* the two observations, then weigh each state by what
is observed *at* it. One protocol on each side of that step:

* :class:`ObservationModel` — per-state evidence. Turns **one** observation
  into log-likelihoods over **all** N states of a
  :class:`~maps.location_graph.LocationGraph` in one vectorised call
  (``log_likelihood(observation, graph) -> (N,)``) and simulates one at a
  state. BSD bits, embeddings, LDD descriptors, a compass are observation
  models.
* :class:`TransitionModel` — per-transition evidence. Scores a measurement
  taken between consecutive observations against every possible move
  (:class:`Moves`: start state, end state, path length, heading change) in
  one vectorised call and simulates one along a true move. Turn codes, a
  continuous heading change (visual odometry, IMU yaw) and the odometry
  distance are transition models.

Both check what they are given, one value at a time, before a filter's belief
changes: :meth:`ObservationModel.check_observation` and
:meth:`TransitionModel.check` return the value in canonical form or raise a
:class:`~maps.errors.DataError` saying what was expected (a live stream's
lines are checked this way; no command keeps a list of models). A model that
does not override them is checked by its own ``log_likelihood``: whatever it
raises on a value refuses that value.

Both may expose a discrete fast path — integer codes plus a small log table
— so numba kernels gather log-likelihoods instead of calling back into
Python: :meth:`ObservationModel.table` / :meth:`~ObservationModel.encode`, and
:meth:`TransitionModel.move_codes` / :meth:`~TransitionModel.code_log_likelihood`.

A batch of observations for many routes is, for most models, one array
(R, L, ...); a model whose observations are several arrays (e.g. a fused
model: one per component) says how to slice its batch through
:meth:`~ObservationModel.batch_shape` and :meth:`~ObservationModel.select`, so
filters never look inside.

Examples
--------
>>> import numpy as np
>>> from observation_models import BSDModel
>>> from maps.location_graph import LocationGraph, csr_from_lists
>>> ip, ix = csr_from_lists([[1], [0]])
>>> g = LocationGraph(xy=np.zeros((2, 2)), heading=np.zeros(2), succ_indptr=ip, succ_indices=ix,
...                   bsd=np.array([[1, 0, 0, 0], [0, 0, 0, 0]]))
>>> BSDModel(0.9).log_likelihood(np.array([1, 0, 0, 0]), g).round(3)
array([-0.421, -2.619])
"""

from __future__ import annotations

import functools
from abc import ABC, abstractmethod
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Any

import numpy as np

from maps.errors import DataError
from maps.location_graph import LocationGraph
from maps.turns import heading_change
from observation_models.parameters import FreeParameter, construct_like, discovered_parameters
from observation_models.values import real


class Parametrised:
    """What a calibration may fit on a model (:mod:`observation_models.parameters`).

    ``FREE_PARAMETERS`` declares them (None: discovered, a ``temperature`` or
    ``scale`` constructor argument kept as an attribute); :meth:`with_parameters`
    rebuilds the model with other values.
    """

    #: the constructor arguments a calibration may fit; None: discovered (``temperature`` / ``scale``)
    FREE_PARAMETERS: tuple[FreeParameter, ...] | None = None

    def free_parameters(self) -> tuple[FreeParameter, ...]:
        """The parameters a calibration may fit (declared, else discovered)."""
        if self.FREE_PARAMETERS is not None:
            return tuple(self.FREE_PARAMETERS)
        return discovered_parameters(self)

    def with_parameters(self, **values: float) -> Any:
        """The same model with ``values`` for some free parameters (rebuilt through the constructor)."""
        return construct_like(self, values)


class _Batched:
    """How a batch of per-route sequences (R, L, ...) is shaped and sliced; override for composite batches."""

    def batch_shape(self, batch: Any) -> tuple[int, int]:
        """(routes, steps) of a batch."""
        shape = np.shape(batch)
        if len(shape) < 2:
            raise DataError(f"{type(self).__name__}: expected a (routes, steps, ...) batch, got shape {shape}")
        return int(shape[0]), int(shape[1])

    def select(self, batch: Any, routes: Any = slice(None), step: int | None = None) -> Any:
        """The rows ``routes`` of a batch, at one ``step`` if given (then (R', ...))."""
        part = np.asarray(batch)[routes]
        return part if step is None else part[:, step]

    def item(self, batch: Any, route: int, step: int) -> Any:
        """The single observation (or measurement) of ``route`` at ``step``."""
        return np.asarray(batch)[route, step]


class ObservationModel(Parametrised, _Batched, ABC):
    """Abstract observation model ``p(observation | state)``.

    Subclasses implement :meth:`log_likelihood` and :meth:`simulate` and set
    :attr:`consumes`; they may override :meth:`check_observation`. Discrete
    models may also implement :meth:`table` and :meth:`encode` (the numba fast
    path), and :meth:`class_table` when a state's row of the table depends on
    the state only through a few classes (then the filters hold the classes,
    not the table); :meth:`log_likelihood_many` and :meth:`simulate_many` batch.
    """

    #: What one observation is, e.g. ``"bsd bits (4,) uint8"``.
    consumes: str = "observation"

    def check_observation(self, observation: Any) -> Any:
        """Validate one observation; return it in the form :meth:`log_likelihood` takes.

        Raise :class:`DataError` saying what was expected (e.g. ``compass:
        expected compass degrees in [0, 360), got 720``). The default accepts
        the value as it is: :meth:`log_likelihood` is then its check, and
        whatever it raises on a value refuses that value (the filters name
        the model).
        """
        return observation

    @abstractmethod
    def log_likelihood(self, observation: Any, graph: LocationGraph) -> np.ndarray:
        """(N,) float64 ``log p(observation | state)`` for every state (no NaN, no +inf; -inf allowed)."""

    @abstractmethod
    def simulate(self, state: int, graph: LocationGraph, rng: np.random.Generator) -> Any:
        """One observation drawn at ``state``."""

    def simulate_many(self, states: np.ndarray, graph: LocationGraph, rng: np.random.Generator) -> Any:
        """Observations at every entry of ``states`` (any shape), as a batch of that leading shape."""
        states = np.asarray(states, dtype=np.int64)
        drawn = [self.simulate(int(s), graph, rng) for s in states.reshape(-1)]
        arr = np.asarray(drawn)
        return arr.reshape(states.shape + arr.shape[1:])

    def log_likelihood_many(self, observations: Any, graph: LocationGraph) -> np.ndarray:
        """(M, N) log-likelihoods of M observations (default: one call each)."""
        return np.stack([self.log_likelihood(o, graph) for o in observations])

    def table(self, graph: LocationGraph) -> np.ndarray | None:
        """(N, K) log-likelihood of each of K discrete outcomes at each state, or None if not discrete."""
        return None

    def class_table(self, graph: LocationGraph) -> tuple[np.ndarray, np.ndarray] | None:
        """:meth:`table` by classes of states, or None: ``(classes, rows)`` with ``classes`` (N,) integers in
        ``0 .. C-1`` and ``rows`` (C, K), so that ``table(graph) == rows[classes]``.

        A BSD model's likelihood depends on a state only through its four map
        bits: 16 classes, so a filter on a 10⁶-state map holds 1 MB of classes
        instead of two 128 MB tables (the model's and its own linear copy).
        """
        return None

    def encode(self, observations: Any) -> np.ndarray:
        """Integer outcome codes (indices into :meth:`table`'s columns) of observations (..., obs shape)."""
        raise NotImplementedError(f"{type(self).__name__} has no discrete outcome table")

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


@dataclass(frozen=True, eq=False)
class Moves:
    """The moves a filter can make in one step, each from a graph state to a graph state.

    For a first-order motion a move is an edge of the graph; on a dense map
    moved by odometry it is any state reachable within a distance along the
    roads. Transition models score measurements against these.

    Attributes
    ----------
    graph
        The location graph.
    src, dst
        (M,) graph state where each move starts and ends.
    length_m
        (M,) path length along the roads in metres (NaN where positions are unknown).
    """

    graph: LocationGraph
    src: np.ndarray
    dst: np.ndarray
    length_m: np.ndarray

    def __len__(self) -> int:
        return int(self.src.shape[0])

    @functools.cached_property
    def heading_change_deg(self) -> np.ndarray:
        """(M,) signed change of heading from ``src`` to ``dst``, degrees in [-180, 180] (positive = right)."""
        h = self.graph.heading
        return heading_change(h[self.src], h[self.dst]).astype(np.float32)

    def take(self, index: np.ndarray) -> Moves:
        """The moves at ``index``."""
        return Moves(self.graph, self.src[index], self.dst[index], self.length_m[index])


class TransitionModel(Parametrised, _Batched, ABC):
    """Abstract model of a measurement taken between two observations, ``p(measurement | move)``.

    Subclasses implement :meth:`log_likelihood` and :meth:`simulate` and set
    :attr:`consumes`; they may add the discrete fast path :meth:`move_codes` +
    :meth:`code_log_likelihood`.

    Attributes
    ----------
    conditional
        False (default): the measurement is *evidence* about the move, and its
        likelihood multiplies each move's probability (a turn code, a heading
        change). True: the measurement is a *control input* (odometry in the
        sense of Thrun et al., *Probabilistic Robotics*, §5.4): the filter
        normalises the weights over each state's moves, so the motion becomes
        ``p(move | state, measurement)`` and no state gains or loses mass by it.
    """

    consumes: str = "measurement between observations"
    conditional: bool = False

    @abstractmethod
    def log_likelihood(self, measurement: Any, moves: Moves) -> np.ndarray:
        """(M,) float64 ``log p(measurement | move)`` for every move (no NaN, no +inf; -inf allowed)."""

    @abstractmethod
    def simulate(self, moves: Moves, rng: np.random.Generator) -> np.ndarray:
        """One measurement along each of the (true) ``moves``: an (M, ...) array."""

    def check(self, measurement: Any) -> Any:
        """Validate one measurement (raise :class:`DataError`); returns it in canonical form.

        The counterpart of :meth:`ObservationModel.check_observation`: the
        default accepts the value, and :meth:`log_likelihood` (or
        :meth:`code_log_likelihood`) is its check.
        """
        return measurement

    def check_many(self, measurements: Any) -> np.ndarray:
        """Validate an array of measurements (one per leading entry); default: :meth:`check` on each."""
        return np.asarray([self.check(v) for v in measurements])

    def move_codes(self, moves: Moves) -> np.ndarray | None:
        """(M,) integer code of each move (e.g. its turn class, its length in bins), or None: no fast path."""
        return None

    def move_codes_key(self) -> Hashable | None:
        """A key of :meth:`move_codes`: two models with equal keys give every move the same code, so filters on
        one graph may share the tables built from them. None (the default): never shared."""
        return None

    def code_log_likelihood(self, measurement: Any, n_codes: int) -> np.ndarray:
        """(n_codes,) ``log p(measurement | move code)`` for codes ``0 .. n_codes-1`` (with :meth:`move_codes`)."""
        raise NotImplementedError(f"{type(self).__name__} has no move codes")

    def code_log_likelihood_many(self, measurements: np.ndarray, n_codes: int) -> np.ndarray:
        """(K, n_codes) :meth:`code_log_likelihood` of K checked measurements; override to vectorise."""
        return np.stack([self.code_log_likelihood(v, n_codes) for v in measurements]) if len(measurements) \
            else np.zeros((0, n_codes))

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class Tempered(ObservationModel):
    """A model's log-likelihood raised to a power ``0 < temperature <= 1`` (a tempered likelihood).

    Tempering discounts evidence whose errors are correlated in time (neighbouring
    street-view panoramas fool a CNN the same way), which the per-step
    independence assumption of a filter otherwise over-counts.

    Examples
    --------
    >>> from observation_models import BSDModel
    >>> m = Tempered(BSDModel(0.8), 0.5)
    >>> m.with_parameters(temperature=0.25).temperature
    0.25
    """

    #: the temperature only rescales the log-likelihood (a calibration caches it)
    FREE_PARAMETERS = (FreeParameter("temperature", 1e-3, 1.0, search=(0.01, 1.0), rescale_power=1.0),)

    def __init__(self, model: ObservationModel, temperature: float) -> None:
        temperature = real(temperature, "temperature", "a value in (0, 1]", lambda v: 0.0 < v <= 1.0)
        self.model, self.temperature = model, float(temperature)
        self.consumes = model.consumes

    def check_observation(self, observation: Any) -> Any:
        return self.model.check_observation(observation)

    def log_likelihood(self, observation: Any, graph: LocationGraph) -> np.ndarray:
        return self.temperature * self.model.log_likelihood(observation, graph)

    def log_likelihood_many(self, observations: Any, graph: LocationGraph) -> np.ndarray:
        return self.temperature * self.model.log_likelihood_many(observations, graph)

    def simulate(self, state: int, graph: LocationGraph, rng: np.random.Generator) -> Any:
        return self.model.simulate(state, graph, rng)

    def simulate_many(self, states: np.ndarray, graph: LocationGraph, rng: np.random.Generator) -> Any:
        return self.model.simulate_many(states, graph, rng)

    def batch_shape(self, batch: Any) -> tuple[int, int]:
        return self.model.batch_shape(batch)

    def select(self, batch: Any, routes: Any = slice(None), step: int | None = None) -> Any:
        return self.model.select(batch, routes, step)

    def item(self, batch: Any, route: int, step: int) -> Any:
        return self.model.item(batch, route, step)

    def table(self, graph: LocationGraph) -> np.ndarray | None:
        t = self.model.table(graph)
        return None if t is None else self.temperature * t

    def class_table(self, graph: LocationGraph) -> tuple[np.ndarray, np.ndarray] | None:
        ct = self.model.class_table(graph)
        return None if ct is None else (ct[0], self.temperature * np.asarray(ct[1], dtype=np.float64))

    def encode(self, observations: Any) -> np.ndarray:
        return self.model.encode(observations)

    def __repr__(self) -> str:
        return f"Tempered({self.model!r}, {self.temperature:g})"
