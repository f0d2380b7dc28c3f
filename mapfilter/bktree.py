"""A BK-tree (Burkhard–Keller) over integer descriptors under Hamming distance.

The thesis indexes its route database with a BK-tree: every node holds one
descriptor, and its children are keyed by their Hamming distance to it. By the
triangle inequality a query at distance ``d`` from a node only needs the
children keyed in ``[d - r, d + r]`` for search radius ``r``.

Cost: this is pure Python (the thesis's algorithm, kept readable). One
distance is ``(a ^ b).bit_count()``, about 0.1 µs, but each visited node costs
about 1 µs of interpreter overhead; building ``n`` items costs ``O(n · depth)``
visits. A query at a radius near the typical distance visits a large share of
the tree, so for a few thousand items an exhaustive numpy scan is as fast;
the tree pays off for small radii in large groups.
"""

from __future__ import annotations

from collections.abc import Iterable
from heapq import heappush, heappushpop

from maps.errors import DataError


class BKTree:
    """BK-tree of non-negative integer descriptors with item ids.

    Equal descriptors share one node (its ``ids`` list), so heavily repeated
    descriptors (e.g. masked bits) keep the tree shallow.

    Examples
    --------
    >>> t = BKTree()
    >>> t.add(0b1010, 0); t.add(0b1011, 1); t.add(0b0101, 2)
    >>> sorted(t.range_search(0b1010, 1))
    [(0, 0), (1, 1)]
    >>> t.nearest(0b0111, k=1)
    [(1, 2)]
    """

    __slots__ = ("_root", "_size", "_n_nodes")

    def __init__(self, items: Iterable[tuple[int, int]] = ()) -> None:
        # A node is [descriptor, ids, children] with children {distance: node}.
        self._root: list | None = None
        self._size = 0
        self._n_nodes = 0
        for value, item in items:
            self.add(value, item)

    def __len__(self) -> int:
        return self._size

    @property
    def n_nodes(self) -> int:
        """Number of distinct descriptors stored."""
        return self._n_nodes

    def add(self, value: int, item: int) -> None:
        """Insert descriptor ``value`` with id ``item``."""
        if value < 0:
            raise DataError(f"BKTree.add: expected a non-negative descriptor, got {value}")
        self._size += 1
        node = self._root
        if node is None:
            self._root = [value, [item], {}]
            self._n_nodes = 1
            return
        while True:
            d = (node[0] ^ value).bit_count()
            if d == 0:
                node[1].append(item)
                return
            child = node[2].get(d)
            if child is None:
                node[2][d] = [value, [item], {}]
                self._n_nodes += 1
                return
            node = child

    def range_search(self, query: int, radius: int) -> list[tuple[int, int]]:
        """All ``(distance, id)`` with Hamming distance ``<= radius`` to ``query`` (unordered)."""
        if radius < 0:
            raise DataError(f"BKTree.range_search: expected radius >= 0, got {radius}")
        out: list[tuple[int, int]] = []
        if self._root is None:
            return out
        stack = [self._root]
        while stack:
            value, ids, children = stack.pop()
            d = (value ^ query).bit_count()
            if d <= radius:
                out.extend((d, i) for i in ids)
            lo, hi = d - radius, d + radius
            for key, child in children.items():
                if lo <= key <= hi:
                    stack.append(child)
        return out

    def nearest(self, query: int, k: int = 1) -> list[tuple[int, int]]:
        """The ``k`` nearest ``(distance, id)``, closest first (ties by insertion order within a node).

        The search radius shrinks to the current k-th best distance as results come in.
        """
        if k < 1:
            raise DataError(f"BKTree.nearest: expected k >= 1, got {k}")
        if self._root is None:
            return []
        best: list[tuple[int, int, int]] = []  # max-heap via negation: (-d, -order, id)
        order = 0
        radius = 1 << 62
        stack = [self._root]
        while stack:
            value, ids, children = stack.pop()
            d = (value ^ query).bit_count()
            if d <= radius:
                for i in ids:
                    order += 1
                    entry = (-d, -order, i)
                    if len(best) < k:
                        heappush(best, entry)
                    elif entry > best[0]:
                        heappushpop(best, entry)
                if len(best) == k:
                    radius = -best[0][0]
            lo, hi = d - radius, d + radius
            for key, child in children.items():
                if lo <= key <= hi:
                    stack.append(child)
        return [(-nd, i) for nd, _, i in sorted(best, key=lambda e: (-e[0], -e[1]))]
