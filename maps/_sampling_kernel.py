"""numba kernels of :mod:`maps.sampling`: locations along all road polylines in one pass."""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def polyline_lengths(gptr: np.ndarray, seg_len: np.ndarray, cum: np.ndarray, length: np.ndarray) -> None:
    """Cumulative length at every point of every polyline (``cum``) and each polyline's length.

    Polyline ``e`` has points ``gptr[e] .. gptr[e + 1] - 1``; ``seg_len[i]`` is the
    length of the piece from point ``i`` to point ``i + 1``. The sums run point
    by point from 0, as ``np.cumsum`` does per polyline.
    """
    for e in range(gptr.shape[0] - 1):
        a, b = gptr[e], gptr[e + 1]
        total = 0.0
        cum[a] = 0.0
        for i in range(a, b - 1):
            total = total + seg_len[i]
            cum[i + 1] = total
        length[e] = total


@nb.njit(cache=True)
def place_samples(gptr: np.ndarray, seg_len: np.ndarray, cum: np.ndarray, length: np.ndarray, k: np.ndarray,
                  sample_ptr: np.ndarray, piece: np.ndarray, frac: np.ndarray, tangent: np.ndarray,
                  offset: np.ndarray) -> None:
    """The ``k[e]`` locations of every polyline ``e``, at the centres of ``k[e]`` equal parts.

    For each location (``sample_ptr[e] + i``): the piece it lies on (global
    index of the piece's first point), the fraction along that piece, the piece
    whose direction is its tangent (the piece itself, or the next non-degenerate
    one, or the last non-degenerate one; -1 on a polyline of length 0) and the
    offset from the polyline's start.
    """
    for e in range(gptr.shape[0] - 1):
        a, n_pieces = gptr[e], gptr[e + 1] - gptr[e] - 1
        ke = k[e]
        step = length[e] / ke
        last_good = -1
        for i in range(n_pieces - 1, -1, -1):
            if seg_len[a + i] > 0:
                last_good = i
                break
        ptr = 0  # searchsorted(cum, s, side="right") over this polyline's points, s increasing
        for i in range(ke):
            s = (i + 0.5) * step
            while ptr < n_pieces + 1 and cum[a + ptr] <= s:
                ptr += 1
            j = min(max(ptr - 1, 0), n_pieces - 1)
            out = sample_ptr[e] + i
            offset[out] = s
            piece[out] = a + j
            frac[out] = (s - cum[a + j]) / seg_len[a + j] if seg_len[a + j] > 0 else 0.0
            if length[e] > 0:
                jj = j
                while jj < n_pieces and not seg_len[a + jj] > 0:
                    jj += 1
                if jj >= n_pieces:
                    jj = last_good
                tangent[out] = a + jj
            else:
                tangent[out] = -1
