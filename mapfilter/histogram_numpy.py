"""The histogram filter in plain numpy: the reference the numba kernels are checked and timed against.

Same models, same chain, same normalisation as :class:`~mapfilter.histogram.HistogramFilter`,
one route at a time, predict as a scatter-add (``np.bincount``) over the transitions.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mapfilter._setup import FilterSetup
from mapfilter.motion import MotionModel
from maps.location_graph import LocationGraph


class NumpyHistogramFilter:
    """Plain-numpy histogram filter (one route at a time).

    Examples
    --------
    >>> import numpy as np
    >>> from maps.location_graph import LocationGraph, csr_from_lists
    >>> from observation_models import BSDModel
    >>> ip, ix = csr_from_lists([[1], [2], [0]])
    >>> bits = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]])
    >>> g = LocationGraph(np.zeros((3, 2)), np.zeros(3), ip, ix, bits)
    >>> int(NumpyHistogramFilter(g, BSDModel(0.9)).run_route(bits[[1, 2]])[-1].argmax())
    2
    """

    def __init__(self, graph: LocationGraph, observations: Any = None, transitions: Any = None,
                 motion: MotionModel | None = None, prior: np.ndarray | None = None) -> None:
        self.graph = graph
        self.setup = FilterSetup(graph, motion, observations, transitions, prior)
        c = self.setup.chain
        self.src = np.repeat(np.arange(c.n_states), np.diff(c.indptr))

    def run_route(self, observations: Any, between: Any = None) -> list[np.ndarray]:
        """Posteriors over graph states (one (N,) array per step) of one route."""
        s, c, n = self.setup, self.setup.chain, self.graph.n_states
        b = s.start.copy()
        out = []
        for m, obs in enumerate(observations):
            if m > 0:
                w = c.weight.copy()
                if between is not None and s.trans.models:
                    logs = s.trans.log_tables(s.trans.measurements(between[m - 1]))
                    w = w * np.exp(logs["evidence"][s.trans.fwd["evidence"]])
                    cond = np.exp(logs["conditional"][s.trans.fwd["conditional"]])
                    z = np.bincount(self.src, weights=c.weight * cond, minlength=c.n_states)
                    w = w * cond / np.where(z > 0, z, np.inf)[self.src]
                moved = np.bincount(c.indices, weights=w * b[self.src], minlength=c.n_states)
                if s.jump > 0:
                    total = moved.sum()
                    moved = (1 - s.jump) * (moved / total if total > 0 else 0.0) + s.jump * s.start
                b = moved
            ll = s.obs.log_likelihood(obs)[c.loc]
            hi = ll.max()
            b = b * np.exp(ll - hi) if np.isfinite(hi) else np.zeros_like(b)
            total = b.sum()
            if not total > 0:  # collapse: restart from the prior × likelihood
                b = s.start * (np.exp(ll - hi) if np.isfinite(hi) else 1.0)
                if not b.sum() > 0:
                    b = s.start.copy()
                total = b.sum()
            b = b / total
            out.append(np.bincount(c.loc, weights=b, minlength=n))
        return out
