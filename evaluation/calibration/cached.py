"""Per-step log-likelihoods computed once, for the many filter runs of a fit.

A fit runs the filter over the same observations for every trial value of the
parameters. Where a parameter only rescales a model's log-likelihood (a
temperature, the embedding's distance scale, a compass' σ, a joint
exponent: :attr:`observation_models.parameters.FreeParameter.rescale_power`)
the log-likelihoods are computed once, for the *distinct* observations of the
batch (16 BSD patterns; one embedding per panorama), and each trial is a
cheap filter run over a rescaled table: :class:`CachedLikelihood` is a
tabulated model whose outcomes are those distinct observations, so the
filters' fast paths gather from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from maps.errors import DataError
from maps.location_graph import LocationGraph
from observation_models.base import ObservationModel

#: distinct observations whose log-likelihoods are computed per call (bounds the temporaries)
_ROWS_PER_CALL = 512


@dataclass(frozen=True)
class DistinctObservations:
    """The distinct observations of a batch and where each step's observation is among them.

    Attributes
    ----------
    log_table
        (U, N) ``log p(observation u | state)`` of every distinct observation.
    ids
        (R, L) index into ``log_table`` of the observation of each route and step.
    """

    log_table: np.ndarray
    ids: np.ndarray


def distinct_observations(model: ObservationModel, batch: Any, graph: LocationGraph,
                          max_bytes: float = float("inf")) -> DistinctObservations | None:
    """The log-likelihoods of the distinct observations of ``batch`` (R, L, ...) under ``model``.

    Observations are compared by value (each step's observation as an array);
    a batch whose observations are not arrays of numbers gets one row per step.
    None when the table would take more than ``max_bytes`` (a compass read at
    every step of a dense map: the model is then evaluated per trial instead).
    """
    n_routes, n_steps = model.batch_shape(batch)
    steps = [np.asarray(model.select(batch, slice(None), m)) for m in range(n_steps)]
    if any(s.dtype == object or s.shape[:1] != (n_routes,) for s in steps):
        if n_routes * n_steps * graph.n_states * 8 > max_bytes:
            return None
        flat = [model.item(batch, r, m) for r in range(n_routes) for m in range(n_steps)]
        rows = [model.log_likelihood(o, graph) for o in flat]
        return DistinctObservations(np.asarray(rows, dtype=np.float64),
                                    np.arange(n_routes * n_steps, dtype=np.int64).reshape(n_routes, n_steps))
    stacked = np.stack(steps, axis=1)  # (R, L, ...)
    flat = stacked.reshape(n_routes * n_steps, -1)
    uniq, inverse = np.unique(flat, axis=0, return_inverse=True)
    uniq = uniq.reshape((-1,) + stacked.shape[2:])
    if uniq.shape[0] * graph.n_states * 8 > max_bytes:
        return None
    table = np.empty((uniq.shape[0], graph.n_states))
    for lo in range(0, uniq.shape[0], _ROWS_PER_CALL):
        part = uniq[lo:lo + _ROWS_PER_CALL]
        values = np.asarray(model.log_likelihood_many(part, graph), dtype=np.float64)
        if values.shape != (part.shape[0], graph.n_states):
            raise DataError(f"{type(model).__name__}.log_likelihood_many: expected shape "
                            f"{(part.shape[0], graph.n_states)}, got {values.shape}")
        table[lo:lo + part.shape[0]] = values
    if np.isnan(table).any() or np.isposinf(table).any():
        raise DataError(f"{type(model).__name__}: log-likelihoods of the calibration observations hold NaN or +inf")
    return DistinctObservations(table, inverse.reshape(n_routes, n_steps).astype(np.int64))


class CachedLikelihood(ObservationModel):
    """Log-likelihoods computed once, times ``factor``: an observation is the id of a distinct observation.

    Parameters
    ----------
    log_table
        (U, N) log-likelihood of each distinct observation at each state.
    factor
        What the log-likelihoods are multiplied by (> 0): the rescaling a trial value gives.

    Examples
    --------
    >>> import numpy as np
    >>> m = CachedLikelihood(np.log([[0.5, 0.25], [0.25, 0.5]]), factor=2.0)
    >>> np.exp(m.log_likelihood(1, None)).tolist()
    [0.0625, 0.25]
    """

    consumes = "id of a distinct observation (int) of the cached batch"

    def __init__(self, log_table: np.ndarray, factor: float = 1.0) -> None:
        if not (np.isfinite(factor) and factor > 0):
            raise DataError(f"CachedLikelihood: factor must be > 0, got {factor}")
        self.log_table, self.factor = np.asarray(log_table, dtype=np.float64), float(factor)
        self._table: np.ndarray | None = None

    def table(self, graph: LocationGraph) -> np.ndarray:
        """(N, U) ``factor · log_table``, transposed (a view of one contiguous (U, N) array)."""
        if self._table is None:
            self._table = self.log_table if self.factor == 1.0 else self.factor * self.log_table
            self._table.flags.writeable = False  # shared by every trial: nobody may write into it
        return self._table.T

    def encode(self, observations: Any) -> np.ndarray:
        return np.asarray(observations, dtype=np.int64)

    def log_likelihood(self, observation: Any, graph: LocationGraph | None) -> np.ndarray:
        return self.factor * self.log_table[int(observation)]

    def log_likelihood_many(self, observations: Any, graph: LocationGraph | None) -> np.ndarray:
        return self.factor * self.log_table[np.asarray(observations, dtype=np.int64)]

    def simulate(self, state: int, graph: LocationGraph, rng: np.random.Generator) -> Any:
        raise DataError("CachedLikelihood holds computed log-likelihoods: it cannot simulate observations")

    def __repr__(self) -> str:
        return f"CachedLikelihood({self.log_table.shape[0]} distinct observations, factor={self.factor:.4g})"
