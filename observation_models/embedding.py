"""Likelihood of a learned panorama embedding (ES / MES) given each map tile's embedding.

``log p(y | s) = -||y - x_s|| / scale - D log(scale)`` up to a constant: an
exponential kernel on the Euclidean distance (the distance the published route
search accumulates), with ``scale`` fitted as the mean distance between a
panorama and its *own* map tile on a training area (the maximum-likelihood
scale of an exponential). Fit on another area than the test area.

With ``relative=True`` each distance is divided by the query's distance to
its *nearest* map embedding before the kernel: a label-free normaliser
computed from the observation and the map alone, so ``scale`` is
dimensionless. Two areas whose embeddings are spread differently then want
about the same scale (on StreetLearn's ES s1 the fits through the filter on
unionsquare5k and wallstreet5k are 4.89 and 6.44 in distance units, 0.753 and
0.766 relative: docs/calibration.md), which is what a fit made on one area
and used on another needs.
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
    relative
        Divide each query's distances by its distance to the nearest map
        embedding (``scale`` then has no unit; :meth:`fit_scale` with
        ``relative=True`` gives its moment estimate).

    Examples
    --------
    >>> import numpy as np
    >>> x = np.eye(3)
    >>> m = EmbeddingModel(x, scale=0.5)
    >>> int(np.argmax(m.log_likelihood(np.array([0.9, 0.1, 0.0]), None)))
    0
    """

    consumes = "embedding y (D,) float"

    def __init__(self, map_embeddings: np.ndarray, scale: float, relative: bool = False) -> None:
        x = numeric_array(map_embeddings, "map_embeddings", "a finite (N, D) array").astype(np.float64)
        if x.ndim != 2 or not np.all(np.isfinite(x)):
            raise DataError(f"map_embeddings: expected a finite (N, D) array, got shape {x.shape}")
        if not isinstance(relative, (bool, np.bool_)):
            raise DataError(f"relative: expected true or false, got {relative!r}")
        self.x, self.scale = x, real(scale, "scale", "a positive distance", lambda v: v > 0)
        self.relative = bool(relative)
        self._x2 = np.einsum("nd,nd->n", x, x)
        self._spacing: float | None = None

    def free_parameters(self) -> tuple[FreeParameter, ...]:
        """The distance scale: it only rescales the log-likelihood (power -1), searched ×/÷ 100 around its value."""
        return (FreeParameter("scale", 1e-12, 1e12, search=(self.scale / 100.0, self.scale * 100.0),
                              rescale_power=-1.0),)

    def with_parameters(self, **values: float) -> EmbeddingModel:
        return EmbeddingModel(self.x, float(values.get("scale", self.scale)), self.relative)

    @staticmethod
    def fit_scale(query: np.ndarray, map_embeddings: np.ndarray, relative: bool = False) -> float:
        """Mean distance between each query and its own map embedding (labelled training area).

        ``relative``: the mean of that distance divided by the query's distance
        to its nearest map embedding (the scale of ``relative=True``).
        """
        y, x = np.asarray(query, float), np.asarray(map_embeddings, float)
        d = np.linalg.norm(y - x, axis=1)
        if relative:
            d = d / np.maximum(_nearest_distance(y, x), _TINY)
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
        d = _distances(y, self.x, self._x2)
        if self.relative:  # in units of the query's best match: the same kernel reads alike on any area
            d /= np.maximum(d.min(axis=1, keepdims=True), _TINY)
        return -d / self.scale - self.x.shape[1] * np.log(self.scale)

    def log_likelihood(self, observation: np.ndarray, graph: LocationGraph | None) -> np.ndarray:
        y = self._check(observation)
        if y.ndim != 1:
            raise DataError(f"embedding observation: expected shape ({self.x.shape[1]},), got {y.shape}")
        return self.log_likelihood_many(y[None], graph)[0]

    def simulate(self, state: int, graph: LocationGraph | None, rng: np.random.Generator) -> np.ndarray:
        """A query near ``state``'s embedding: isotropic direction, Gamma(D, scale) radius.

        That is the distance density of the absolute kernel. A relative
        kernel has no closed-form generative model (its normaliser depends on
        the draw); it is simulated as the absolute kernel at ``scale`` times
        the map's median distance between an embedding and its nearest other
        one: an approximation, so a consistency check by simulation should
        use ``relative=False``.
        """
        d = self.x.shape[1]
        u = rng.standard_normal(d)
        scale = self.scale * (self.map_spacing() if self.relative else 1.0)
        return self.x[state] + u / np.linalg.norm(u) * rng.gamma(d, scale)

    def map_spacing(self) -> float:
        """Median distance between a map embedding and its nearest other one (computed once, in blocks)."""
        if self._spacing is None:
            n = self.x.shape[0]
            self._spacing = float(np.median(_nearest_distance(self.x, self.x, skip_self=True))) if n > 1 else 1.0
        return self._spacing

    def __repr__(self) -> str:
        kind = ", relative" if self.relative else ""
        return f"EmbeddingModel(D={self.x.shape[1]}, scale={self.scale:.4g}{kind})"


#: the least nearest distance a relative kernel divides by (a query equal to a map embedding)
_TINY = 1e-12


def _distances(y: np.ndarray, x: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """(M, N) Euclidean distances between queries ``y`` and map embeddings ``x`` (``x2``: their squared norms)."""
    d2 = np.einsum("md,md->m", y, y)[:, None] + x2[None, :] - 2.0 * (y @ x.T)
    return np.sqrt(np.maximum(d2, 0.0))


def _nearest_distance(y: np.ndarray, x: np.ndarray, skip_self: bool = False) -> np.ndarray:
    """Each query's distance to its nearest map embedding, in blocks of 2,048 queries.

    ``skip_self``: the queries are the map embeddings themselves (``y is x``); each one's own is left out.
    """
    x2 = np.einsum("nd,nd->n", x, x)
    nearest = np.empty(len(y))
    for lo in range(0, len(y), 2048):
        block = _distances(y[lo:lo + 2048], x, x2)
        if skip_self:
            block[np.arange(block.shape[0]), np.arange(lo, lo + block.shape[0])] = np.inf
        nearest[lo:lo + 2048] = block.min(axis=1)
    return nearest
