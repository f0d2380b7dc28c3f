"""Deprecated location of :mod:`evaluation.dense.sequence_files` (sequence files now live with the dense trial).

``from evaluation.dense.sequence_files import read_sequence`` and
``python -m evaluation.dense.sequence_files AREA --out DIR`` keep working; new code
imports :mod:`evaluation.dense.sequence_files`.
"""

import warnings

from evaluation.dense.sequence_files import (  # noqa: F401
    RecordedSequence,
    main,
    read_sequence,
    read_sequences,
    streetlearn_to_sequences,
    write_sequence,
)

warnings.warn("evaluation.dense.sequence_files moved to evaluation.dense.sequence_files", DeprecationWarning, stacklevel=2)

if __name__ == "__main__":
    raise SystemExit(main())
