"""BK-tree against brute force."""

from __future__ import annotations

import numpy as np
import pytest

from mapfilter.bktree import BKTree


def hamming(a: int, b: int) -> int:
    return (a ^ b).bit_count()
from maps.errors import DataError


@pytest.fixture(scope="module")
def data() -> tuple[list[int], BKTree]:
    rng = np.random.default_rng(0)
    # 24-bit descriptors with many duplicates (like masked bits)
    values = [int(v) for v in rng.integers(0, 1 << 24, 1500)] + [5] * 20 + [0] * 10
    return values, BKTree(zip(values, range(len(values))))


def test_size_and_duplicates_share_nodes(data: tuple[list[int], BKTree]) -> None:
    values, tree = data
    assert len(tree) == len(values)
    assert tree.n_nodes == len(set(values))


@pytest.mark.parametrize("radius", [0, 3, 8, 12])
def test_range_search_equals_brute_force(data: tuple[list[int], BKTree], radius: int) -> None:
    values, tree = data
    rng = np.random.default_rng(radius)
    for q in [5, *(int(v) for v in rng.integers(0, 1 << 24, 20))]:
        want = sorted((hamming(v, q), i) for i, v in enumerate(values) if hamming(v, q) <= radius)
        assert sorted(tree.range_search(q, radius)) == want


@pytest.mark.parametrize("k", [1, 7, 40])
def test_nearest_equals_brute_force_distances(data: tuple[list[int], BKTree], k: int) -> None:
    values, tree = data
    rng = np.random.default_rng(k)
    for q in (int(v) for v in rng.integers(0, 1 << 24, 25)):
        got = tree.nearest(q, k)
        brute = sorted(hamming(v, q) for v in values)[:k]
        assert [d for d, _ in got] == brute
        assert all(hamming(values[i], q) == d for d, i in got)
        assert len({i for _, i in got}) == k


def test_empty_and_bad_arguments() -> None:
    t = BKTree()
    assert t.nearest(3, 2) == [] and t.range_search(3, 1) == []
    with pytest.raises(DataError):
        t.add(-1, 0)
    with pytest.raises(DataError):
        t.nearest(1, 0)
    with pytest.raises(DataError):
        t.range_search(1, -1)
