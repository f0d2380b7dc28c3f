"""Binary semantic descriptors (BSD): validation, the integer code, the Hamming distance.

The one place for these three ideas; every layer (map loaders, observation
models, route matchers, plots) uses them.

Bit order: **[front junction, right gap, back junction, left gap]**. The
integer code of a BSD sets bit ``k`` of the integer for descriptor bit ``k``
(front junction = 1, right gap = 2, back junction = 4, left gap = 8), and a
route descriptor puts location ``i`` in bits ``4i .. 4i+3``. The label of a
pattern is its bits in descriptor order, e.g. ``"1010"`` = junctions ahead
and behind, no gaps.
"""

from __future__ import annotations

import numpy as np

from maps.errors import DataError

N_BSD_BITS = 4
N_PATTERNS = 1 << N_BSD_BITS  # 16
_WEIGHTS = (1 << np.arange(N_BSD_BITS)).astype(np.int64)
#: (16, 4) the bits of each pattern code.
PATTERN_BITS = ((np.arange(N_PATTERNS)[:, None] >> np.arange(N_BSD_BITS)[None, :]) & 1).astype(np.uint8)
PATTERN_BITS.flags.writeable = False


def check_bsd(bits: np.ndarray, where: str = "BSD observation") -> np.ndarray:
    """Validate (..., 4) bits (0/1 only, no NaN) and return them as uint8.

    Raises
    ------
    DataError
        Naming ``where`` and what is wrong.
    """
    arr = np.asarray(bits)
    if arr.shape[-1:] != (N_BSD_BITS,):
        raise DataError(f"{where}: expected {N_BSD_BITS} bits per observation, got shape {arr.shape}")
    if arr.dtype.kind == "f" and np.isnan(arr).any():
        raise DataError(f"{where}: contains NaN")
    if arr.dtype.kind not in "biuf":
        raise DataError(f"{where}: expected bits 0/1, got values of type {arr.dtype}")
    bad = (arr != 0) & (arr != 1)
    if bad.any():
        raise DataError(f"{where}: expected bits 0/1, found {np.unique(arr[bad])[:5].tolist()}")
    return arr.astype(np.uint8)


def bsd_codes(bits: np.ndarray, where: str = "BSD observation") -> np.ndarray:
    """Pattern code 0..15 of (..., 4) bits (validated): ``Σ_k bit_k 2^k``."""
    return (check_bsd(bits, where).astype(np.int64) * _WEIGHTS).sum(axis=-1)


def pattern_label(code: int) -> str:
    """The bits of a pattern code in descriptor order, e.g. ``5 -> "1010"``."""
    return "".join(str(b) for b in PATTERN_BITS[int(code)])


def pattern_labels() -> list[str]:
    """Labels of the 16 pattern codes, in code order."""
    return [pattern_label(c) for c in range(N_PATTERNS)]


def hamming_table(map_bits: np.ndarray) -> np.ndarray:
    """(16, N) Hamming distance between every pattern code and every map BSD (N, 4)."""
    bits = check_bsd(map_bits, "map bits")
    return (PATTERN_BITS[:, None, :] != bits[None, :, :]).sum(axis=2).astype(np.float64)


def hamming_costs(map_bits: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """(L, N) Hamming distance between each observed BSD (L, 4) and each map BSD (N, 4)."""
    return hamming_table(map_bits)[bsd_codes(observed, "observations")]


def pack_route(bits: np.ndarray) -> int:
    """Route descriptor of (L, 4) bits as one integer: location ``i`` in bits ``4i .. 4i+3``."""
    codes = bsd_codes(np.asarray(bits).reshape(-1, N_BSD_BITS), "route bits")
    return int(sum(int(c) << (N_BSD_BITS * i) for i, c in enumerate(codes.tolist())))
