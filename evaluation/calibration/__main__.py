"""``python -m evaluation.calibration``: fit models through the filter and write calibration files."""

from evaluation.calibration.command import main

raise SystemExit(main())
