"""numba kernels of the synthetic city: street removal (union-find) and building placement along streets."""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def _find(parent: np.ndarray, a: int) -> int:
    root = a
    while parent[root] != root:
        root = parent[root]
    while parent[a] != root:  # path compression
        nxt = parent[a]
        parent[a] = root
        a = nxt
    return root


@nb.njit(cache=True)
def removable_streets(n_nodes: int, u: np.ndarray, v: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Which candidate streets the sequential "remove unless it disconnects the city" rule removes.

    The rule visits ``candidates`` in order and removes each street whose
    removal keeps the (connected) network connected. That is reverse-delete
    with the candidates as the heaviest edges, heaviest first, so a candidate
    stays exactly when it belongs to the minimum spanning forest: when its ends
    are not yet joined by the other streets and the candidates visited *after*
    it. Kruskal's order (the other streets, then the candidates backwards) with
    a union-find finds that in O(E α(E)) instead of one connectivity search per
    candidate.

    Returns
    -------
    removed
        (len(candidates),) bool, aligned with ``candidates``.
    """
    parent = np.arange(n_nodes)
    is_candidate = np.zeros(u.shape[0], dtype=np.bool_)
    for c in candidates:
        is_candidate[c] = True
    for e in range(u.shape[0]):
        if not is_candidate[e]:
            a, b = _find(parent, u[e]), _find(parent, v[e])
            if a != b:
                parent[a] = b
    removed = np.zeros(candidates.shape[0], dtype=np.bool_)
    for i in range(candidates.shape[0] - 1, -1, -1):
        e = candidates[i]
        a, b = _find(parent, u[e]), _find(parent, v[e])
        if a == b:
            removed[i] = True
        else:
            parent[a] = b
    return removed


@nb.njit(cache=True)
def place_buildings(length: np.ndarray, first_street: int, clear_m: float, frontage_lo: float, frontage_hi: float,
                    gap_prob: float, gap_lo: float, gap_hi: float, draws: np.ndarray, street: np.ndarray,
                    side: np.ndarray, start: np.ndarray, width: np.ndarray) -> tuple[int, int, int]:
    """Buildings along both sides of streets ``first_street, first_street + 1, …``, from uniform ``draws``.

    The same arithmetic and the same order of draws as the generator calls of
    the per-street loop it replaces (``uniform(lo, hi) = lo + (hi - lo) · u``):
    per street, side +1 then -1; per building one draw for its frontage, one
    for the gap test and, on a gap, one for its width; one more frontage draw
    that does not fit ends the side.

    Returns
    -------
    next_street, n_buildings, n_draws
        The first street not placed (the draws ran out or all streets were
        placed), how many buildings were written to ``street``/``side``/``start``/
        ``width`` and how many draws were used by the streets placed.
    """
    n_b = 0
    used = 0
    f_range = frontage_hi - frontage_lo
    g_range = gap_hi - gap_lo
    for e in range(first_street, length.shape[0]):
        end = length[e] - clear_m
        k, b = used, n_b
        ok = True
        for sd in range(2):
            s = clear_m
            while True:
                if k + 3 > draws.shape[0] or b >= street.shape[0]:
                    ok = False
                    break
                w = frontage_lo + f_range * draws[k]
                k += 1
                if s + w > end:
                    break
                street[b] = e
                side[b] = sd
                start[b] = s
                width[b] = w
                b += 1
                if draws[k] < gap_prob:
                    k += 1
                    s += w + (gap_lo + g_range * draws[k])
                    k += 1
                else:
                    k += 1
                    s += w + 0.0
            if not ok:
                break
        if not ok:
            return e, n_b, used
        used, n_b = k, b
    return length.shape[0], n_b, used
