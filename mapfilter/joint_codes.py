"""Joint codes of a group of coded transition models: one code per move for the group, one small table per step.

A filter weighs a move by every transition model of a group (evidence, or
conditional) through one *joint* code: the models' own codes in mixed radix,
``((c_0 · n_1) + c_1) · n_2 + c_2 …``, so that a step's table is the outer sum
of the models' log tables, one entry per combination. That table has the
product of the models' code counts as its size, which several coded models
quickly exceed: odometry aside, a turn code (3), a heading change (1,441) and
the bits' error runs (256) make 1.1 million combinations, beyond what the
filters tabulate. The moves of a map use few of them (71,418 on the trial's
lower-Manhattan map), because the models read the same move — a turn code is
a function of the heading change. :class:`JointCodes` then numbers only the
combinations that occur (the *compact* layout), in the mixed-radix order, so
a model's ascending codes along a row stay ascending, and a step's table is
the sum of the models' log tables read at each occurring combination: the
same numbers as the full table's entries, in the same order of addition.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

#: the largest mixed-radix value a compact layout can number (int64, with room)
_MIXED_LIMIT = 1 << 62


@dataclass(frozen=True, eq=False)
class JointCodes:
    """The layout of one group's joint codes.

    Parameters
    ----------
    radix
        The number of codes of each model of the group, in the group's order.
    occurring
        None: every combination is a code (the full table, ``prod(radix)``
        entries). Else the sorted mixed-radix values of the combinations that
        occur: joint code ``u`` is ``occurring[u]``.
    """

    radix: tuple[int, ...]
    occurring: np.ndarray | None = None
    _digits: list[np.ndarray] = field(default_factory=list, init=False, repr=False)

    @classmethod
    def of_moves(cls, radix: Sequence[int], chunks: Iterable[Sequence[np.ndarray]], limit: int) -> JointCodes | None:
        """The full layout when ``prod(radix) <= limit``, else the combinations occurring among ``chunks`` (each
        one array of codes per model, over some moves); None when even those exceed ``limit`` (or the mixed radix
        would overflow)."""
        radix = tuple(int(n) for n in radix)
        size = int(np.prod(radix, dtype=object)) if radix else 1
        if size <= limit:
            return cls(radix)
        if size > _MIXED_LIMIT:
            return None
        seen = np.zeros(0, dtype=np.int64)
        probe = cls(radix)
        for codes in chunks:
            seen = np.union1d(seen, probe.mixed(codes))
            if seen.size > limit:
                return None
        return cls(radix, seen)

    @property
    def size(self) -> int:
        """Entries of a step's table."""
        if self.occurring is not None:
            return int(self.occurring.shape[0])
        return int(np.prod(self.radix, dtype=np.int64)) if self.radix else 1

    @property
    def compact(self) -> bool:
        """Whether only the occurring combinations are codes."""
        return self.occurring is not None

    def mixed(self, codes: Sequence[np.ndarray]) -> np.ndarray:
        """(M,) int64 mixed-radix value of each move's combination (``codes``: one array per model)."""
        n = len(codes[0]) if codes else 0
        out = np.zeros(n, dtype=np.int64)
        for c, r in zip(codes, self.radix):
            out = out * r + np.asarray(c, dtype=np.int64)
        return out

    def encode(self, codes: Sequence[np.ndarray], n_moves: int) -> np.ndarray:
        """(M,) int64 joint code of each of ``n_moves`` moves (``codes``: one array per model of the group).

        Raises
        ------
        ValueError
            A compact layout given a combination it did not see.
        """
        if not codes:
            return np.zeros(n_moves, dtype=np.int64)
        value = self.mixed(codes)
        if self.occurring is None:
            return value
        at = np.searchsorted(self.occurring, value)
        if value.size and (at.max() >= self.occurring.size or np.any(self.occurring[at] != value)):
            raise ValueError("a combination of move codes that the joint layout did not see")
        return at

    def digits(self) -> list[np.ndarray]:
        """Each model's code at every joint code of a compact layout (computed once)."""
        assert self.occurring is not None
        if not self._digits:
            self._digits.extend(np.unravel_index(self.occurring, self.radix) if self.radix else ())
        return self._digits

    def table(self, parts: Sequence[np.ndarray]) -> np.ndarray:
        """(size,) a step's log table from each model's (radix,) log table."""
        return self.table_many([np.asarray(part)[None, :] for part in parts], 1)[0]

    def table_many(self, parts: Sequence[np.ndarray], n_flat: int) -> np.ndarray:
        """(F, size) log tables from each model's (F, radix) log tables (``n_flat``: F)."""
        if self.occurring is None:
            tab = np.zeros((n_flat, 1))
            for part in parts:
                tab = (tab[:, :, None] + part[:, None, :]).reshape(n_flat, -1)
            return tab
        tab = np.zeros((n_flat, self.size))
        for part, d in zip(parts, self.digits()):
            tab = tab + part[:, d]
        return tab
