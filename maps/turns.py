"""Turn patterns between consecutive headings.

Three-class codes: :data:`NO_TURN` = 0, :data:`LEFT` = 1, :data:`RIGHT` = 2.
Binary codes: 0 = no turn, 1 = turn. A turn is ``|Δheading| > threshold``
(strictly greater, as the published StreetLearn code and turn files use);
headings are compass degrees, so a positive (clockwise) change is a right turn.
"""

from __future__ import annotations

import numpy as np

from maps.errors import DataError

NO_TURN, LEFT, RIGHT = 0, 1, 2
DEFAULT_THRESHOLD_DEG = 60.0
PUBLISHED_THRESHOLD_DEG = 30.0  # threshold of the StreetLearn reference search
#: the turn observation modes, one vocabulary for the whole project: no turn information, turn / no turn,
#: none / left / right
TURN_MODES: tuple[str, ...] = ("none", "binary", "lr")
#: how many turn codes a mode observes
TURN_CLASSES: dict[str, int] = {"binary": 2, "lr": 3}


def check_turn_mode(mode: str, what: str = "--turns", allow_none: bool = True) -> str:
    """``mode`` if it is a turn mode (``"none"`` only with ``allow_none``), else :class:`DataError` naming ``what``."""
    modes = TURN_MODES if allow_none else tuple(TURN_CLASSES)
    if mode not in modes:
        raise DataError(f"{what} {mode!r}: expected one of {', '.join(modes)}")
    return mode


def default_turn_threshold(mode: str, published: bool = False) -> float:
    """30° for binary turns on the published benchmark (as published), else the thesis' 60°."""
    return PUBLISHED_THRESHOLD_DEG if (published and mode == "binary") else DEFAULT_THRESHOLD_DEG


def heading_change(h_from: np.ndarray | float, h_to: np.ndarray | float) -> np.ndarray:
    """Signed heading change ``h_to - h_from`` wrapped to [-180, 180] degrees.

    The wrap follows the published code: subtract 360 above 180, add 360 below -180.
    """
    d = np.asarray(h_to, dtype=np.float64) - np.asarray(h_from, dtype=np.float64)
    d = np.where(d > 180.0, d - 360.0, d)
    return np.where(d < -180.0, d + 360.0, d)


def binary_turns(delta: np.ndarray, threshold: float = DEFAULT_THRESHOLD_DEG) -> np.ndarray:
    """1 where ``|delta| > threshold`` else 0 (uint8)."""
    return (np.abs(np.asarray(delta)) > threshold).astype(np.uint8)


def lr_turns(delta: np.ndarray, threshold: float = DEFAULT_THRESHOLD_DEG) -> np.ndarray:
    """Three-class turns: 0 none, 1 left (``delta < -threshold``), 2 right (``delta > threshold``)."""
    delta = np.asarray(delta)
    out = np.zeros(delta.shape, dtype=np.uint8)
    out[delta < -threshold] = LEFT
    out[delta > threshold] = RIGHT
    return out


def classify_turns(delta: np.ndarray, mode: str, threshold: float = DEFAULT_THRESHOLD_DEG) -> np.ndarray:
    """Turn codes for ``mode`` ``'binary'`` or ``'lr'``."""
    if mode == "binary":
        return binary_turns(delta, threshold)
    if mode == "lr":
        return lr_turns(delta, threshold)
    check_turn_mode(mode, "turn mode", allow_none=False)
    raise AssertionError(mode)  # pragma: no cover - check_turn_mode raised


def route_turns(heading: np.ndarray, route: np.ndarray, mode: str, threshold: float = DEFAULT_THRESHOLD_DEG) -> np.ndarray:
    """Turn codes along ``route`` (L states → L-1 codes) from the state headings."""
    h = np.asarray(heading)[np.asarray(route)]
    return classify_turns(heading_change(h[:-1], h[1:]), mode, threshold)


def edge_turns(heading: np.ndarray, sources: np.ndarray, targets: np.ndarray, mode: str,
               threshold: float = DEFAULT_THRESHOLD_DEG) -> np.ndarray:
    """Turn code of every directed edge ``sources[k] -> targets[k]``."""
    return classify_turns(heading_change(heading[sources], heading[targets]), mode, threshold)
