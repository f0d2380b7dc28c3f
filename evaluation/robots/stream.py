"""A sequence file as ``mapfilter localise``'s live input: one JSON line per row, in the trial's model order.

``localise`` reads JSON Lines ``{"time", "observation", "between"}`` whose
values follow the models given on its command line. A recorded route (a
sequence file, e.g. from ``import-bag``) becomes that stream with the same
mapping ``trial --sequence`` uses (:func:`evaluation.dense.recorded.recorded_to_trial`):
the observation is the bits (``[bits, heading]`` with ``--compass``); between
two rows, ``[distance_m, turn code]`` (``--turns none``: the distance alone;
``--heading-change``: the change of heading appended). So::

    python -m evaluation.robots.stream walk.csv | mapfilter localise --map city_2m.npz \\
        --observations bsd --transitions odometry --transitions 'turns:{"mode": "lr", "threshold": 60}'

A file of views is refused: the bits come from images through ``trial
--bsd-model``, not from a live stream.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence

import numpy as np

from evaluation.arguments import CommandParser, existing_file, turn_threshold
from evaluation.dense.recorded import RecordedSensors, recorded_to_trial
from evaluation.dense.sequence_files import RecordedSequence, read_sequence
from evaluation.exits import script
from maps.errors import DataError
from maps.turns import TURN_MODES, default_turn_threshold


def stream_lines(seq: RecordedSequence, sensors: RecordedSensors) -> Iterator[str]:
    """One ``localise`` input line per row of ``seq`` (module docstring).

    Raises
    ------
    DataError
        A file without bits (views only), or without the columns ``sensors`` needs.
    """
    if seq.bits is None:
        raise DataError(f"{seq.path or seq.name}: the rows give views, not bits; localise needs bits (turn the views "
                        "into bits with trial --bsd-model, or predict-bsd)")
    trial, _ = recorded_to_trial(seq, sensors, np.random.default_rng(0))

    def value(v: np.ndarray) -> object:
        return v.tolist() if np.ndim(v) else (int(v) if np.issubdtype(np.asarray(v).dtype, np.integer) else float(v))

    for k in range(seq.n_steps):
        obs = [value(o[k]) for o in trial.observations]
        row: dict[str, object] = {"time": float(seq.time_s[k]), "observation": obs[0] if len(obs) == 1 else obs}
        if k:
            between = [value(b[k - 1]) for b in trial.between]
            row["between"] = between[0] if len(between) == 1 else between
        yield json.dumps(row, allow_nan=False)


@script("python -m evaluation.robots.stream")
def main(argv: Sequence[str] | None = None) -> int:
    """``python -m evaluation.robots.stream FILE [--turns lr|binary|none] [--compass] [--heading-change]``."""
    p = CommandParser(prog="python -m evaluation.robots.stream",
                                description="Write a sequence file as mapfilter localise's JSON Lines input.")
    p.add_argument("sequence", type=existing_file, help="a sequence file (docs/sequences.md) with bits")
    p.add_argument("--turns", default="lr", choices=TURN_MODES, help="turn codes between rows")
    p.add_argument("--turn-threshold", type=turn_threshold, default=None, help="degrees (default 30 binary, 60 lr)")
    p.add_argument("--compass", action="store_true", help="observation: [bits, heading_deg]")
    p.add_argument("--heading-change", action="store_true", help="append the change of heading to between")
    args = p.parse_args(argv)
    threshold = default_turn_threshold(args.turns, True) if args.turn_threshold is None else args.turn_threshold
    sensors = RecordedSensors(args.turns, threshold, compass=args.compass, heading_change=args.heading_change)
    for line in stream_lines(read_sequence(args.sequence), sensors):
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
