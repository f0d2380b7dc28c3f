"""The four resampling schemes of a particle filter, driven by given uniforms.

filterpy's ``monte_carlo`` resamplers draw from numpy's *global* random state
(``numpy.random.random``) and take no generator. A filter must draw only from
its own seeded generator, so that the same seed gives the same result in any
process and thread (Dask workers run filters side by side), and the kernels
must resample inside numba. So the schemes are written here against uniforms
the caller draws (the counter-based generator of
:mod:`mapfilter._particle_kernel`, seeded from the filter's). filterpy is the
test oracle, not a dependency of the filters: each scheme gives the same
indices as filterpy's function of the same name fed the same uniforms
(``tests/test_filters_particle.py``), except residual resampling: filterpy
computes the residual as ``w - floor(N w)``, negative for every particle that
got a copy; here it is the fractional part ``N w - floor(N w)`` of Liu & Chen
(1998).

``uniforms`` is an (N,) array in [0, 1): systematic uses ``uniforms[0]``,
stratified and multinomial all N, residual the first N - Σ floor(N w).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from maps.errors import DataError

SCHEMES: tuple[str, ...] = ("systematic", "stratified", "residual", "multinomial")
SCHEME_CODES = {name: k for k, name in enumerate(SCHEMES)}


@njit(cache=True)
def _search(cum, positions, out, start):
    """``out[start + i] = searchsorted(cum, positions[i], 'right')`` for sorted positions (clipped)."""
    n = cum.shape[0]
    j = 0
    for i in range(positions.shape[0]):
        while j < n - 1 and cum[j] <= positions[i]:
            j += 1
        out[start + i] = j


@njit(cache=True)
def resample_indices(weights, uniforms, scheme, out):
    """Indices of the resampled particles into ``out`` (N,); ``weights`` normalised, ``scheme`` a code of SCHEMES."""
    n = weights.shape[0]
    cum = np.cumsum(weights)
    cum[n - 1] = 1.0  # guard against round-off
    if scheme == 0:  # systematic: one offset, N even steps
        _search(cum, (uniforms[0] + np.arange(n)) / n, out, 0)
    elif scheme == 1:  # stratified: one uniform in each of N strata
        _search(cum, (uniforms + np.arange(n)) / n, out, 0)
    elif scheme == 3:  # multinomial: N independent draws
        out[:] = np.minimum(np.searchsorted(cum, uniforms[:n]), n - 1)
    else:  # residual: floor(N w) copies, then multinomial on the residuals
        k = 0
        residual = np.empty(n)
        for i in range(n):
            copies = int(np.floor(n * weights[i]))
            for _ in range(copies):
                out[k] = i
                k += 1
            residual[i] = n * weights[i] - copies
        if k < n:
            total = residual.sum()
            rc = np.cumsum(residual / total)
            rc[n - 1] = 1.0
            out[k:] = np.minimum(np.searchsorted(rc, uniforms[: n - k]), n - 1)


def check_scheme(scheme: str) -> int:
    """The code of a resampling scheme name (DataError for an unknown one)."""
    if scheme not in SCHEME_CODES:
        raise DataError(f"resampling: expected one of {list(SCHEMES)}, got {scheme!r}")
    return SCHEME_CODES[scheme]
