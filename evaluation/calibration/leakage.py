"""The one leakage rule: a model is never fitted on the area it is evaluated on, nor on a copy of it.

Every command that fits on another area (``evaluate --calibrate-on``,
``trial --calibrate-on``, the studies) and every shipped fit goes through
:func:`refuse_leakage` / :func:`leaks`, which compare the two areas'
panoramas by id and by position (:func:`maps.streetlearn.shares_panoramas`):
the same folder, a backup copy, or an area cut from the same panoramas is
refused.
"""

from __future__ import annotations

from typing import Any

from maps.errors import DataError
from maps.streetlearn import StreetLearnArea, shares_panoramas


def leaks(evaluated: StreetLearnArea, fitted_on: StreetLearnArea | dict[str, Any]) -> bool:
    """True when a fit on ``fitted_on`` (an area or a stored fingerprint) may have seen panoramas of ``evaluated``."""
    return shares_panoramas(evaluated, fitted_on)


def refuse_leakage(evaluated: StreetLearnArea, other: StreetLearnArea, flag: str = "--calibrate-on") -> None:
    """Raise :class:`DataError` naming ``flag`` when ``other`` holds panoramas of ``evaluated``."""
    if leaks(evaluated, other):
        raise DataError(f"{flag} {other.folder}: it holds panoramas of the evaluated area {evaluated.name} "
                        "(the same area or a copy of it): fitting there leaks the answer; give another area")
