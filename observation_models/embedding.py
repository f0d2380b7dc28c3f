"""Likelihood of a learned panorama embedding (ES / MES) given each map tile's embedding.

``log p(y | s) = -||y - x_s|| / scale - D log(scale)`` up to a constant: an
exponential kernel on the Euclidean distance (the distance the published route
search accumulates), with ``scale`` fitted as the mean distance between a
panorama and its *own* map tile on a training area (the maximum-likelihood
scale of an exponential). Fit on another area than the test area.
"""

from __future__ import annotations

import numpy as np

from maps.errors import DataError
from maps.location_graph import LocationGraph
from observation_models.base import ObservationModel
from observation_models.parameters import FreeParameter
from observation_models.values import numeric_array, real


class EmbeddingModel(ObservationModel):
    """Exponential kernel on the Euclidean distance between query and map embeddings.

    Parameters
    ----------
    map_embeddings
        (N, D) embedding ``x`` of each map location of the graph it will be used on.
    scale
        Distance scale (> 0), e.g. from :meth:`fit_scale` on a training area.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.eye(3)
    >>> m = EmbeddingModel(x, scale=0.5)
    >>> int(np.argmax(m.log_likelihood(np.array([0.9, 0.1, 0.0]), None)))
    0
    """

    consumes = "embedding y (D,) float"

    def __init__(self, map_embeddings: np.ndarray, scale: float) -> None:
        x = numeric_array(map_embeddings, "map_embeddings", "a finite (N, D) array").astype(np.float64)
        if x.ndim != 2 or not np.all(np.isfinite(x)):
            raise DataError(f"map_embeddings: expected a finite (N, D) array, got shape {x.shape}")
        self.x, self.scale = x, real(scale, "scale", "a positive distance", lambda v: v > 0)
        self._x2 = np.einsum("nd,nd->n", x, x)

    def free_parameters(self) -> tuple[FreeParameter, ...]:
        """The distance scale: it only rescales the log-likelihood (power -1), searched ×/÷ 100 around its value."""
        return (FreeParameter("scale", 1e-12, 1e12, search=(self.scale / 100.0, self.scale * 100.0),
                              rescale_power=-1.0),)

    def with_parameters(self, **values: float) -> EmbeddingModel:
        return EmbeddingModel(self.x, float(values.get("scale", self.scale)))

    @staticmethod
    def fit_scale(query: np.ndarray, map_embeddings: np.ndarray) -> float:
        """Mean distance between each query and its own map embedding (labelled training area)."""
        d = np.linalg.norm(np.asarray(query, float) - np.asarray(map_embeddings, float), axis=1)
        return float(max(d.mean(), 1e-9))

    def check_observation(self, observation: np.ndarray) -> np.ndarray:
        """One embedding: D finite numbers."""
        y = self._check(numeric_array(observation, "embedding observation", f"{self.x.shape[1]} numbers"))
        if y.ndim != 1:
            raise DataError(f"embedding observation: expected shape ({self.x.shape[1]},), got {y.shape}")
        return y

    def _check(self, y: np.ndarray) -> np.ndarray:
        y = np.asarray(y, dtype=np.float64)
        if y.shape[-1:] != self.x.shape[1:]:
            raise DataError(f"embedding observation: expected last dimension {self.x.shape[1]}, got shape {y.shape}")
        if not np.all(np.isfinite(y)):
            raise DataError("embedding observation: contains NaN or inf")
        return y

    def _check_graph(self, graph: LocationGraph | None) -> None:
        if graph is not None and graph.n_states != self.x.shape[0]:
            raise DataError(f"EmbeddingModel: {self.x.shape[0]} map embeddings, graph has {graph.n_states} states")

    def log_likelihood_many(self, observations: np.ndarray, graph: LocationGraph | None) -> np.ndarray:
        self._check_graph(graph)
        y = self._check(observations).reshape(-1, self.x.shape[1])
        d2 = np.einsum("md,md->m", y, y)[:, None] + self._x2[None, :] - 2.0 * (y @ self.x.T)
        return -np.sqrt(np.maximum(d2, 0.0)) / self.scale - self.x.shape[1] * np.log(self.scale)

    def log_likelihood(self, observation: np.ndarray, graph: LocationGraph | None) -> np.ndarray:
        y = self._check(observation)
        if y.ndim != 1:
            raise DataError(f"embedding observation: expected shape ({self.x.shape[1]},), got {y.shape}")
        return self.log_likelihood_many(y[None], graph)[0]

    def simulate(self, state: int, graph: LocationGraph | None, rng: np.random.Generator) -> np.ndarray:
        # isotropic direction, Gamma(D, scale) radius: the distance density matching the kernel
        d = self.x.shape[1]
        u = rng.standard_normal(d)
        return self.x[state] + u / np.linalg.norm(u) * rng.gamma(d, self.scale)

    def __repr__(self) -> str:
        return f"EmbeddingModel(D={self.x.shape[1]}, scale={self.scale:.4g})"
