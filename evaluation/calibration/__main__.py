"""``python -m evaluation.calibration AREA...``: fit the shipped StreetLearn calibrations."""

from evaluation.calibration.shipped import main

raise SystemExit(main())
