"""Several observation models at once.

* :class:`FusedModel` — independent sensors: the log-likelihoods add.
* :class:`MixtureModel` — alternative models of one sensor: the likelihoods average.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from maps.errors import DataError
from maps.location_graph import LocationGraph
from observation_models.base import ObservationModel


class FusedModel(ObservationModel):
    """Sum of the components' log-likelihoods; an observation is a sequence, one entry per component.

    Examples
    --------
    >>> import numpy as np
    >>> from observation_models import BSDModel
    >>> m = FusedModel([BSDModel(0.8), BSDModel(0.7)])
    >>> m.consumes
    'tuple of 2: (bsd bits ..., bsd bits ...)'
    """

    def __init__(self, models: Sequence[ObservationModel]) -> None:
        if len(models) < 1:
            raise DataError("FusedModel: expected at least one component model")
        self.models = list(models)
        self.consumes = f"tuple of {len(self.models)}: (" + ", ".join(
            m.consumes.split(" (")[0] + " ..." for m in self.models) + ")"

    def _split(self, observation: Any) -> Sequence[Any]:
        if len(observation) != len(self.models):
            raise DataError(f"FusedModel: expected {len(self.models)} observations (one per component), "
                            f"got {len(observation)}")
        return observation

    def check_observation(self, observation: Any) -> list[Any]:
        """One observation per component, each checked by its component."""
        if not isinstance(observation, (list, tuple)):
            raise DataError(f"FusedModel: expected a list of {len(self.models)} observations (one per component), "
                            f"got {type(observation).__name__}")
        return [m.check_observation(o) for m, o in zip(self.models, self._split(observation))]

    def log_likelihood(self, observation: Any, graph: LocationGraph) -> np.ndarray:
        parts = self._split(observation)
        return np.sum([m.log_likelihood(o, graph) for m, o in zip(self.models, parts)], axis=0)

    def log_likelihood_many(self, observations: Any, graph: LocationGraph) -> np.ndarray:
        """``observations`` is a sequence of per-component arrays, each (M, ...)."""
        parts = self._split(observations)
        return np.sum([m.log_likelihood_many(o, graph) for m, o in zip(self.models, parts)], axis=0)

    def simulate(self, state: int, graph: LocationGraph, rng: np.random.Generator) -> tuple[Any, ...]:
        return tuple(m.simulate(state, graph, rng) for m in self.models)

    def simulate_many(self, states: np.ndarray, graph: LocationGraph, rng: np.random.Generator) -> list[Any]:
        """One batch per component (the batch form of a fused model)."""
        return [m.simulate_many(states, graph, rng) for m in self.models]

    def batch_shape(self, batch: Any) -> tuple[int, int]:
        """(routes, steps) shared by the components' batches."""
        parts = self._split(batch)
        shapes = {m.batch_shape(b) for m, b in zip(self.models, parts)}
        if len(shapes) != 1:
            raise DataError(f"FusedModel: components disagree in (routes, steps): {sorted(shapes)}")
        return shapes.pop()

    def select(self, batch: Any, routes: Any = slice(None), step: int | None = None) -> list[Any]:
        return [m.select(b, routes, step) for m, b in zip(self.models, self._split(batch))]

    def item(self, batch: Any, route: int, step: int) -> tuple[Any, ...]:
        return tuple(m.item(b, route, step) for m, b in zip(self.models, self._split(batch)))

    def __repr__(self) -> str:
        return f"FusedModel({self.models!r})"


class MixtureModel(ObservationModel):
    """A weighted average of the components' *likelihoods* (not log-likelihoods): model averaging.

    Where :class:`FusedModel` combines independent sensors, a mixture hedges
    between alternative models of the *same* sensor, e.g. a detailed
    calibration and a plain one fitted on another area, when it is unknown
    which transfers better to the test area. All components see the same observation.

    Examples
    --------
    >>> import numpy as np
    >>> from observation_models import BSDModel
    >>> m = MixtureModel([BSDModel(0.9), BSDModel(0.6)])
    >>> m.weights.tolist()
    [0.5, 0.5]
    """

    def __init__(self, models: Sequence[ObservationModel], weights: Sequence[float] | None = None) -> None:
        if len(models) < 1:
            raise DataError("MixtureModel: expected at least one component model")
        w = np.full(len(models), 1.0 / len(models)) if weights is None else np.asarray(weights, dtype=np.float64)
        if w.shape != (len(models),) or np.any(~np.isfinite(w)) or np.any(w < 0) or not w.sum() > 0:
            raise DataError(f"MixtureModel: expected {len(models)} non-negative weights, got {weights}")
        self.models, self.weights = list(models), w / w.sum()
        self.consumes = self.models[0].consumes
        self._log_w = np.log(np.maximum(self.weights, 1e-300))

    def _mix(self, parts: list[np.ndarray]) -> np.ndarray:
        stacked = np.stack(parts) + self._log_w.reshape((-1,) + (1,) * parts[0].ndim)
        hi = np.max(stacked, axis=0)
        safe = np.where(np.isfinite(hi), hi, 0.0)
        with np.errstate(divide="ignore"):
            return safe + np.log(np.exp(stacked - safe).sum(axis=0))

    def check_observation(self, observation: Any) -> Any:
        """The observation every component sees, checked by each."""
        for m in self.models[1:]:
            m.check_observation(observation)
        return self.models[0].check_observation(observation)

    def log_likelihood(self, observation: Any, graph: LocationGraph) -> np.ndarray:
        return self._mix([m.log_likelihood(observation, graph) for m in self.models])

    def log_likelihood_many(self, observations: Any, graph: LocationGraph) -> np.ndarray:
        table = self.table(graph)
        if table is not None:  # discrete components: gather from the mixed table
            return table[:, self.encode(observations)].T
        return self._mix([m.log_likelihood_many(observations, graph) for m in self.models])

    def table(self, graph: LocationGraph) -> np.ndarray | None:
        cached = getattr(self, "_cache", None)
        if cached is not None and cached[0] is graph:
            return cached[1]
        tables = [m.table(graph) for m in self.models]
        mixed = None if any(t is None for t in tables) else self._mix(tables)  # type: ignore[arg-type]
        self._cache = (graph, mixed)
        return mixed

    def encode(self, observations: Any) -> np.ndarray:
        return self.models[0].encode(observations)

    def simulate(self, state: int, graph: LocationGraph, rng: np.random.Generator) -> Any:
        k = int(rng.choice(len(self.models), p=self.weights))
        return self.models[k].simulate(state, graph, rng)

    def __repr__(self) -> str:
        return f"MixtureModel({self.models!r}, weights={np.round(self.weights, 3).tolist()})"
