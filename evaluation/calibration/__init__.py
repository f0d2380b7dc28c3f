"""Calibrations: the fits that ship with the project, how they are chosen, and the rule that they never leak."""

from evaluation.calibration.shipped import (  # noqa: F401
    FORMAT,
    SHIPPED,
    Calibration,
    calibration_on,
    choose_calibration,
    fit_area_calibration,
    fit_calibrations,
    main,
    parse_calibrations,
    shipped_calibrations,
)
