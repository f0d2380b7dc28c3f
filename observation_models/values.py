"""Checks of the plain values a model is built from or given: real numbers, bits, probabilities.

A value that arrives from a user (a model spec's JSON keyword arguments, a
line of a live stream) may be text, a boolean, a list or ``null`` where a
number is meant. Python converts more than it should (``float("1e3")``,
``float(True)``), and numpy's answer to text is a ``TypeError`` from deep
inside a ufunc. These helpers accept exactly a real number (an ``int``, a
``float``, a numpy number or a 0-d numeric array; never ``bool`` or text) and
answer everything else with one :class:`~maps.errors.DataError` line naming
the value and what was expected.

Examples
--------
>>> real(0.8, "q", "a classifier accuracy in [0.5, 1]", lambda v: 0.5 <= v <= 1)
0.8
>>> real("high", "q", "a classifier accuracy in [0.5, 1]")
Traceback (most recent call last):
...
maps.errors.DataError: q: expected a classifier accuracy in [0.5, 1], got 'high'
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from maps.errors import DataError


def is_real(value: Any) -> bool:
    """Whether ``value`` is one real number: int, float, a numpy integer/float or 0-d array of one (not bool)."""
    if isinstance(value, (bool, np.bool_)):
        return False
    if isinstance(value, (int, float, np.integer, np.floating)):
        return True
    return isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf"


def shown(value: Any, limit: int = 40) -> str:
    """``repr`` of a value for a message, cut to ``limit`` characters."""
    try:
        text = repr(value.tolist() if isinstance(value, np.ndarray) else value)
    except Exception:  # noqa: BLE001 - a value whose repr fails is named by its type
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _as_float(value: Any) -> float:
    """``float(value)``, NaN for an integer too large for a float (10**400)."""
    try:
        return float(value)
    except OverflowError:
        return math.nan


def real(value: Any, where: str, expected: str = "a finite number",
         ok: Callable[[float], bool] | None = None) -> float:
    """``value`` as a float: a finite real number (see :func:`is_real`) that passes ``ok``.

    Raises
    ------
    DataError
        ``{where}: expected {expected}, got {value!r}``.
    """
    v = _as_float(value) if is_real(value) else math.nan
    if not math.isfinite(v) or (ok is not None and not ok(v)):
        raise DataError(f"{where}: expected {expected}, got {shown(value)}")
    return v


def probability(value: Any, where: str) -> float:
    """A probability in [0, 1] (finite, a real number)."""
    return real(value, where, "a probability in [0, 1]", lambda v: 0.0 <= v <= 1.0)


def bit(value: Any, where: str) -> int:
    """One bit: the integer 0 or 1 (also 0.0 / 1.0; not ``true`` / ``false``, not text)."""
    if not is_real(value) or _as_float(value) not in (0.0, 1.0):
        raise DataError(f"{where}: expected a bit 0 or 1, got {shown(value)}")
    return int(value)


def numeric_array(value: Any, where: str, expected: str) -> np.ndarray:
    """``value`` as a numeric numpy array (no bools, no text, no ragged or deeply nested lists)."""
    if isinstance(value, (str, bytes, dict)):
        raise DataError(f"{where}: expected {expected}, got {shown(value)}")
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError, RecursionError, OverflowError):
        raise DataError(f"{where}: expected {expected}, got {shown(value)}") from None
    if arr.dtype.kind not in "iuf":
        raise DataError(f"{where}: expected {expected}, got {shown(value)}")
    return arr
