"""The software prefetch of the numba kernels (mapfilter._prefetch): it compiles to a prefetch and changes nothing."""

from __future__ import annotations

import platform

import numpy as np
import pytest
from numba import njit
from numba.core.errors import TypingError

from mapfilter._prefetch import prefetch


@njit
def _sum_prefetching(a, ahead):
    """Σ a, each element's line named ``ahead`` elements before it is read."""
    total = 0.0
    n = a.shape[0]
    for i in range(n):
        if i + ahead < n:
            prefetch(a, i + ahead)
        total += a[i]
    return total


@njit
def _prefetch_2d(a):
    prefetch(a, 0)


@pytest.mark.parametrize("dtype", [np.float64, np.uint16, np.int32])
def test_a_kernel_that_prefetches_computes_what_it_would_without(dtype: type) -> None:
    a = (np.arange(5000) % 251).astype(dtype)
    for ahead in (0, 1, 64, 10_000):
        assert _sum_prefetching(a, ahead) == float(a.astype(np.float64).sum())


def test_an_unsigned_index_is_taken() -> None:
    a = np.arange(100.0)
    assert _sum_prefetching(a, np.uint64(8)) == a.sum()


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"),
                    reason="the instruction checked is x86-64's (prefetcht0)")
def test_it_compiles_to_a_prefetch_instruction() -> None:
    a = np.arange(100.0)
    _sum_prefetching(a, 8)
    asm = _sum_prefetching.inspect_asm(_sum_prefetching.signatures[0])
    assert "prefetcht0" in asm


def test_it_refuses_an_array_of_two_dimensions() -> None:
    with pytest.raises(TypingError):
        _prefetch_2d(np.zeros((2, 2)))
