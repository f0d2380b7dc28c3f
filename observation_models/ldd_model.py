"""LDD as an observation model: image-to-image similarity turned into a likelihood over map states.

States that have a reference image get ``log softmax(s / T)`` over all
reference images, where ``s`` is the LDD similarity of the query to each
reference and ``T`` a temperature fitted on matched pairs
(:func:`fit_softmax_temperature`). States without a reference image get ``-log M``
(``M`` references): the average of the softmax, i.e. no evidence either way.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping, Sequence

import numpy as np

from maps.errors import DataError
from maps.location_graph import LocationGraph
from observation_models.base import ObservationModel
from observation_models.ldd_matching import LDDescriptor, PackedDescriptors, similarity_matrix


def _log_softmax(z: np.ndarray, axis: int = -1) -> np.ndarray:
    z = z - z.max(axis=axis, keepdims=True)
    return z - np.log(np.exp(z).sum(axis=axis, keepdims=True))


def fit_softmax_temperature(sim: np.ndarray, correct: np.ndarray,
                    grid: np.ndarray = np.exp(np.linspace(np.log(1e-3), np.log(10.0), 301))) -> float:
    """Temperature maximising ``Σ_q log Σ_{j correct} softmax(sim[q] / T)_j``.

    Parameters
    ----------
    sim
        (n_q, n_r) similarities of queries to references.
    correct
        (n_q, n_r) bool, the references that count as a correct match.
    """
    sim = np.asarray(sim, dtype=np.float64)
    correct = np.asarray(correct, dtype=bool)
    if sim.shape != correct.shape or not correct.any(axis=1).all():
        raise DataError("fit_softmax_temperature: every query needs at least one correct reference of the same shape")
    best, best_t = -np.inf, float(grid[0])
    for t in grid:
        lp = _log_softmax(sim / t, axis=1)
        score = np.logaddexp.reduce(np.where(correct, lp, -np.inf), axis=1).sum()
        if score > best:
            best, best_t = score, float(t)
    return best_t


class LDDModel(ObservationModel):
    """Likelihood of states from the LDD similarity of a query descriptor to reference images.

    Parameters
    ----------
    references
        ``{state: LDDescriptor}`` or a sequence aligned with the states
        (``None`` where a state has no reference image).
    n_states
        Number of graph states (default: the length of a sequence, or max key + 1).
    temperature
        Softmax temperature (see :func:`fit_softmax_temperature`).
    dropout
        :meth:`simulate` drops each landmark with this probability.
    rule
        LDD matching rule (:func:`observation_models.ldd_matching.similarity_matrix`).
    """

    consumes = "LDDescriptor of the current image"

    def __init__(self, references: Mapping[int, LDDescriptor] | Sequence[LDDescriptor | None],
                 temperature: float = 0.05, n_states: int | None = None, dropout: float = 0.2,
                 rule: str = "best-pair") -> None:
        items = (sorted(references.items()) if isinstance(references, Mapping)
                 else [(i, d) for i, d in enumerate(references) if d is not None])
        if not items:
            raise DataError("LDDModel: no reference descriptor")
        if not (temperature > 0 and np.isfinite(temperature)):
            raise DataError(f"LDDModel: temperature must be positive, got {temperature}")
        self.states = np.array([i for i, _ in items], dtype=np.int64)
        self.refs = [d for _, d in items]
        self.packed = PackedDescriptors.pack(self.refs)
        self.temperature, self.dropout, self.rule = float(temperature), float(dropout), rule
        default_n = len(references) if not isinstance(references, Mapping) else int(self.states.max()) + 1
        self.n_states = int(n_states or default_n)
        self._memo: OrderedDict[int, tuple[LDDescriptor, np.ndarray]] = OrderedDict()

    def similarities(self, observation: LDDescriptor) -> np.ndarray:
        """(M,) LDD similarity of the observation to each reference (memoised for the last 256)."""
        key = id(observation)
        hit = self._memo.get(key)
        if hit is not None and hit[0] is observation:
            return hit[1]
        if not isinstance(observation, LDDescriptor):
            raise DataError(f"LDDModel: expected an LDDescriptor, got {type(observation).__name__}")
        sims = similarity_matrix([observation], self.packed, self.rule)[0]
        self._memo[key] = (observation, sims)
        if len(self._memo) > 256:
            self._memo.popitem(last=False)
        return sims

    def check_observation(self, observation: LDDescriptor) -> LDDescriptor:
        if not isinstance(observation, LDDescriptor):
            raise DataError(f"LDDModel: expected an LDDescriptor, got {type(observation).__name__}")
        return observation

    def log_likelihood(self, observation: LDDescriptor, graph: LocationGraph) -> np.ndarray:
        if graph.n_states < self.n_states or self.states.max() >= graph.n_states:
            raise DataError(f"LDDModel: references cover {self.n_states} states, graph has {graph.n_states}")
        out = np.full(graph.n_states, -np.log(len(self.refs)))
        out[self.states] = _log_softmax(self.similarities(observation) / self.temperature)
        return out

    def simulate(self, state: int, graph: LocationGraph, rng: np.random.Generator) -> LDDescriptor:
        """The state's reference descriptor with landmarks dropped at random (a different view of the place)."""
        where = np.flatnonzero(self.states == state)
        if not len(where):
            raise DataError(f"LDDModel.simulate: state {state} has no reference image")
        ref = self.refs[int(where[0])]
        keep = [rng.random(len(f)) >= self.dropout for f in ref.features]
        return LDDescriptor([f[k] for f, k in zip(ref.features, keep)], [b[k] for b, k in zip(ref.boxes, keep)],
                            ref.centre_x, ref.image_shape, ref.name + " (simulated)")

    def __repr__(self) -> str:
        return f"LDDModel({len(self.refs)} references, T={self.temperature:g})"
