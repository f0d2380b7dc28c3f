"""Calibrations: fitting models through the filter, the fits that ship, how one is chosen, and the leakage rule.

* :mod:`~evaluation.calibration.through_filter` — any model's free parameters fitted by the log score of
  the truth, through the filter itself (the generic machinery);
* :mod:`~evaluation.calibration.streetlearn_fit` — the StreetLearn sources fitted that way;
* :mod:`~evaluation.calibration.shipped` — the shipped fits and calibration files, and the choice of one
  that never saw the evaluated area (:mod:`~evaluation.calibration.leakage`);
* :mod:`~evaluation.calibration.model_fit` — a user's model specs fitted on virtual users of a map;
* :mod:`~evaluation.calibration.reliability` — is the reported posterior what it says (ECE, Brier, diagram).
"""

from evaluation.calibration.shipped import (  # noqa: F401
    FORMAT,
    SHIPPED,
    Calibration,
    choose_calibration,
    parse_calibrations,
    read_calibrations,
    shipped_calibrations,
)
