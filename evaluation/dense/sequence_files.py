"""Sequence files: one recorded route, one observation per row, as CSV or JSON Lines (see ``docs/sequences.md``).

Columns (CSV header names; JSON Lines keys are the same):

=============================  ==========  ============================================================
column                         required    meaning
=============================  ==========  ============================================================
``time``                       yes         seconds, non-decreasing
``front,right,back,left``      one of the  observed BSD bits 0/1 (junction ahead, gap right, junction
                               two sets    behind, gap left); JSON Lines may give ``bits`` instead:
                                           ``"1010"`` or ``[1, 0, 1, 0]``
``front_image`` … ``left_image``           paths of the four views, relative to the file's folder
                                           (JSON Lines: or ``images``, a list of four)
``heading_deg``                no          compass heading of travel, [0, 360)
``distance_m``                 no          metres travelled since the previous row (≥ 0; the first row's
                                           may be empty)
``lat``, ``lon``               no          ground truth in WGS84 degrees (both or neither)
=============================  ==========  ============================================================

Any other column is refused, so a misspelt optional column cannot be dropped
unnoticed. Every problem is one :class:`~maps.errors.DataError` line naming
the file, the data row (1-based, the header not counted) and the column.

:func:`read_sequence` returns a :class:`RecordedSequence` of plain arrays;
:func:`write_sequence` writes one (atomically; floats round-trip exactly);
:func:`streetlearn_to_sequences` writes the published StreetLearn test routes
in this format.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.arguments import CommandParser, existing_dir, output_dir, positive_int, text
from evaluation.exits import script
from evaluation.outputs import OutputPlan
from maps.atomic import atomic_open
from maps.errors import DataError

BIT_COLUMNS: tuple[str, ...] = ("front", "right", "back", "left")
IMAGE_COLUMNS: tuple[str, ...] = ("front_image", "right_image", "back_image", "left_image")
COLUMNS: tuple[str, ...] = ("time", *BIT_COLUMNS, *IMAGE_COLUMNS, "heading_deg", "distance_m", "lat", "lon")
SUFFIXES: dict[str, str] = {".csv": "csv", ".jsonl": "jsonl", ".ndjson": "jsonl"}
WALKING_SPEED_M_S = 1.4  # the converter's clock: StreetLearn has no timestamps


@dataclass(frozen=True, eq=False)
class RecordedSequence:
    """One recorded route of L observations.

    Attributes
    ----------
    time_s
        (L,) seconds, non-decreasing.
    bits
        (L, 4) uint8 observed bits [front junction, right gap, back junction, left gap], or None.
    image_paths
        L tuples of the four views' paths (front, right, back, left), or None.
    heading_deg
        (L,) compass heading of travel in [0, 360), or None.
    distance_m
        (L,) metres travelled since the previous row (the first entry: before
        the first observation, 0 where not given), or None.
    truth_latlon
        (L, 2) ground-truth latitude/longitude, or None.
    name
        Route name (the file name without its suffix).
    path
        The file read, or None.
    """

    time_s: np.ndarray
    bits: np.ndarray | None = None
    image_paths: list[tuple[Path, Path, Path, Path]] | None = None
    heading_deg: np.ndarray | None = None
    distance_m: np.ndarray | None = None
    truth_latlon: np.ndarray | None = None
    name: str = ""
    path: Path | None = None

    @property
    def n_steps(self) -> int:
        """Number of observations L."""
        return int(np.asarray(self.time_s).shape[0])

    @property
    def odometry_m(self) -> np.ndarray | None:
        """(L-1,) distance between consecutive observations, or None."""
        return None if self.distance_m is None else np.asarray(self.distance_m)[1:]


# ------------------------------------------------------------------------ parsing
class _Where:
    """Formats one-line errors: ``FILE: row R, column 'C': message`` (``header`` for the header row)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.header: int | str = "header"  # what a column-level problem points at (JSON Lines: row 1)

    def __call__(self, row: int | str | None, column: str | None, message: str) -> DataError:
        where = [f"row {row}" if isinstance(row, int) else row or "", f"column {column!r}" if column else ""]
        prefix = ", ".join(w for w in where if w)
        return DataError(f"{self.path}: {prefix + ': ' if prefix else ''}{message}")

    def column(self, column: str, message: str) -> DataError:
        """An error about a whole column (missing, unknown, incomplete group)."""
        return self(self.header, column, message)


def _csv_rows(text: str, err: _Where) -> tuple[list[str], list[tuple[int, dict[str, Any]]]]:
    reader = csv.reader(io.StringIO(text))
    header: list[str] | None = None
    rows: list[tuple[int, dict[str, Any]]] = []
    for fields in reader:
        if not fields or all(not f.strip() for f in fields):
            continue  # blank line
        if header is None:
            header = [f.strip() for f in fields]
            seen = set()
            for name in header:
                if name in seen:
                    raise err.column(name, "appears twice in the header")
                seen.add(name)
            continue
        row = len(rows) + 1
        if len(fields) > len(header):
            raise err(row, None, f"{len(fields)} values but the header has {len(header)} columns")
        values = {name: (fields[i] if i < len(fields) else "") for i, name in enumerate(header)}
        rows.append((row, values))
    if header is None:
        raise err(None, None, "empty file: expected a header row naming the columns (time, front, right, …)")
    return header, rows


def _jsonl_rows(text: str, err: _Where) -> tuple[list[str], list[tuple[int, dict[str, Any]]]]:
    rows: list[tuple[int, dict[str, Any]]] = []
    header: list[str] | None = None
    for line in text.splitlines():
        if not line.strip():
            continue
        row = len(rows) + 1
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            raise err(row, None, f"not a JSON object ({exc.msg} at character {exc.pos + 1})") from None
        except RecursionError:
            raise err(row, None, "not a JSON object this reader can read: nested too deeply") from None
        except ValueError as exc:  # e.g. an integer of more than 4300 digits
            raise err(row, None, f"not a JSON object this reader can read ({str(exc)[:80]})") from None
        if not isinstance(obj, dict):
            raise err(row, None, f"expected a JSON object, got {type(obj).__name__}")
        for group, key in ((BIT_COLUMNS, "bits"), (IMAGE_COLUMNS, "images")):
            if key in obj:
                if any(c in obj for c in group):
                    raise err(row, key, f"give either {key!r} or the columns {list(group)}, not both")
                obj.update(_split_group(obj.pop(key), group, key, row, err))
        keys = list(obj)
        if header is None:
            header = keys
        else:
            if row == 2 and "distance_m" in obj and "distance_m" not in header:
                # the first row's distance may be left out (there is no previous row to measure from)
                header.append("distance_m")
                rows[0][1]["distance_m"] = None
            missing = [c for c in header if c not in obj]
            if missing:
                raise err(row, missing[0], "missing (the first row has it)")
            extra = [c for c in keys if c not in header]
            if extra:
                raise err(row, extra[0], "not in the first row; every row must have the same columns")
        rows.append((row, obj))
    if header is None:
        raise err(None, None, "empty file: expected one JSON object per line")
    return header, rows


def _split_group(value: Any, group: tuple[str, ...], key: str, row: int, err: _Where) -> dict[str, Any]:
    if key == "bits" and isinstance(value, str) and len(value.strip()) == 4:
        value = list(value.strip())
    if not isinstance(value, (list, tuple)) or len(value) != 4:
        want = '4 bits, e.g. "1010" or [1, 0, 1, 0]' if key == "bits" else "a list of 4 image paths"
        raise err(row, key, f"expected {want} (front, right, back, left), got {value!r}")
    return dict(zip(group, value))


def _number(value: Any, row: int, column: str, err: _Where) -> float:
    if value is None or (isinstance(value, str) and not value.strip()):
        raise err(row, column, "missing value")
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise err(row, column, f"expected a number, got {value!r}")
    try:
        v = float(value)
    except ValueError:
        raise err(row, column, f"expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise err(row, column, f"expected a finite number, got {value!r}")
    return v


def _bit(value: Any, row: int, column: str, err: _Where) -> int:
    if isinstance(value, str):
        value = value.strip()
        if value in ("0", "1"):
            return int(value)
    elif isinstance(value, int) and not isinstance(value, bool) and value in (0, 1):
        return int(value)
    if value is None or value == "":
        raise err(row, column, "missing value")
    raise err(row, column, f"expected a bit 0 or 1, got {value!r}")


def _image(value: Any, row: int, column: str, folder: Path, err: _Where) -> Path:
    if not isinstance(value, str) or not value.strip():
        raise err(row, column, "missing value" if value in (None, "") else f"expected a path, got {value!r}")
    p = Path(value.strip())
    full = p if p.is_absolute() else folder / p
    if not full.is_file():
        raise err(row, column, f"image not found: {full}")
    return full


def read_sequence(path: str | os.PathLike[str]) -> RecordedSequence:
    """Read and check one sequence file (``.csv``, ``.jsonl`` or ``.ndjson``).

    Raises
    ------
    DataError
        One line naming the file, the row (1-based data row) and the column:
        a missing column or value, a non-numeric or NaN value, a bit that is
        not 0/1, an image that does not exist, a time that goes backwards, a
        heading outside [0, 360), a negative distance, a latitude/longitude out
        of range, or an unknown column.
    """
    path = Path(path)
    err = _Where(path)
    fmt = SUFFIXES.get(path.suffix.lower())
    if fmt is None:
        raise DataError(f"{path}: unknown sequence format; expected {', '.join(SUFFIXES)}")
    if not path.is_file():
        raise DataError(f"{path}: sequence file not found")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    if fmt == "jsonl":
        err.header = 1
    header, rows = (_csv_rows if fmt == "csv" else _jsonl_rows)(text, err)
    unknown = [c for c in header if c not in COLUMNS]
    if unknown:
        raise err.column(unknown[0], f"unknown column; expected some of {list(COLUMNS)}"
                         + (" (JSON Lines may also use 'bits' and 'images')" if fmt == "jsonl" else ""))
    if "time" not in header:
        raise err.column("time", "missing column (seconds since the start, one per row)")
    has_bits = [c in header for c in BIT_COLUMNS]
    has_images = [c in header for c in IMAGE_COLUMNS]
    for group, present in ((BIT_COLUMNS, has_bits), (IMAGE_COLUMNS, has_images)):
        if any(present) and not all(present):
            raise err.column(group[present.index(False)], f"missing column (give all four of {list(group)})")
    if not any(has_bits) and not any(has_images):
        raise err.column("front", f"missing column: give the observed bits {list(BIT_COLUMNS)} or the image "
                         f"paths {list(IMAGE_COLUMNS)}")
    if ("lat" in header) != ("lon" in header):
        missing = "lon" if "lat" in header else "lat"
        raise err.column(missing, "missing column (lat and lon go together)")
    if not rows:
        raise err(None, None, "no data rows after the header")

    times = np.array([_number(v["time"], r, "time", err) for r, v in rows])
    back = np.flatnonzero(np.diff(times) < 0)
    if back.size:
        i = int(back[0]) + 1
        raise err(rows[i][0], "time", f"time goes backwards ({times[i]:g} after {times[i - 1]:g})")
    bits = None
    if all(has_bits):
        bits = np.array([[_bit(v[c], r, c, err) for c in BIT_COLUMNS] for r, v in rows], dtype=np.uint8)
    images = None
    if all(has_images):
        folder = path.parent
        images = [tuple(_image(v[c], r, c, folder, err) for c in IMAGE_COLUMNS) for r, v in rows]
    heading = None
    if "heading_deg" in header:
        heading = np.array([_number(v["heading_deg"], r, "heading_deg", err) for r, v in rows])
        bad = np.flatnonzero((heading < 0) | (heading >= 360))
        if bad.size:
            i = int(bad[0])
            raise err(rows[i][0], "heading_deg", f"expected compass degrees in [0, 360), got {heading[i]:g}")
    distance = None
    if "distance_m" in header:
        first = rows[0][1]["distance_m"]
        d0 = 0.0 if first is None or (isinstance(first, str) and not first.strip()) else \
            _number(first, rows[0][0], "distance_m", err)
        distance = np.array([d0] + [_number(v["distance_m"], r, "distance_m", err) for r, v in rows[1:]])
        bad = np.flatnonzero(distance < 0)
        if bad.size:
            i = int(bad[0])
            raise err(rows[i][0], "distance_m", f"expected a distance >= 0 metres, got {distance[i]:g}")
    truth = None
    if "lat" in header:
        truth = np.array([[_number(v[c], r, c, err) for c in ("lat", "lon")] for r, v in rows])
        for col, limit in ((0, 90.0), (1, 180.0)):
            bad = np.flatnonzero(np.abs(truth[:, col]) > limit)
            if bad.size:
                i = int(bad[0])
                name = ("lat", "lon")[col]
                raise err(rows[i][0], name, f"expected degrees in [-{limit:g}, {limit:g}], got {truth[i, col]:g}")
    return RecordedSequence(time_s=times, bits=bits, image_paths=images, heading_deg=heading, distance_m=distance,
                            truth_latlon=truth, name=path.name.split(".")[0], path=path)


def read_sequences(paths: Iterable[str | os.PathLike[str]]) -> list[RecordedSequence]:
    """Read several files, checking every one before returning (the first bad file raises)."""
    return [read_sequence(p) for p in paths]


# ------------------------------------------------------------------------ writing
def _check(seq: RecordedSequence, target: Path) -> None:
    n = seq.n_steps
    if n == 0:
        raise DataError(f"{target}: the sequence has no observation")
    if seq.bits is None and seq.image_paths is None:
        raise DataError(f"{target}: the sequence has neither bits nor image paths")
    shapes = {"bits": (seq.bits, (n, 4)), "heading_deg": (seq.heading_deg, (n,)),
              "distance_m": (seq.distance_m, (n,)), "truth_latlon": (seq.truth_latlon, (n, 2))}
    for name, (value, shape) in shapes.items():
        if value is not None and np.asarray(value).shape != shape:
            raise DataError(f"{target}: {name} has shape {np.asarray(value).shape}, expected {shape}")
    if seq.image_paths is not None and (len(seq.image_paths) != n or any(len(t) != 4 for t in seq.image_paths)):
        raise DataError(f"{target}: image_paths must hold 4 paths for each of the {n} rows")


def _row_values(seq: RecordedSequence, i: int, folder: Path) -> dict[str, Any]:
    row: dict[str, Any] = {"time": float(seq.time_s[i])}
    if seq.bits is not None:
        row.update(zip(BIT_COLUMNS, (int(b) for b in seq.bits[i])))
    if seq.image_paths is not None:
        for col, p in zip(IMAGE_COLUMNS, seq.image_paths[i]):
            p = Path(p)
            row[col] = Path(os.path.relpath(p.resolve(), folder.resolve())).as_posix() if p.is_absolute() else \
                p.as_posix()
    if seq.heading_deg is not None:
        row["heading_deg"] = float(seq.heading_deg[i])
    if seq.distance_m is not None:
        row["distance_m"] = float(seq.distance_m[i])
    if seq.truth_latlon is not None:
        row["lat"], row["lon"] = float(seq.truth_latlon[i, 0]), float(seq.truth_latlon[i, 1])
    return row


def write_sequence(target: str | os.PathLike[str], seq: RecordedSequence) -> Path:
    """Write a sequence as CSV or JSON Lines (from the suffix), atomically.

    Floats are written in Python's shortest round-trip form, so reading the
    file back gives the same numbers bit for bit. Absolute image paths are
    written relative to the target's folder.

    Raises
    ------
    DataError
        On an unknown suffix or a misshaped sequence.
    """
    target = Path(target)
    fmt = SUFFIXES.get(target.suffix.lower())
    if fmt is None:
        raise DataError(f"{target}: unknown sequence format; expected {', '.join(SUFFIXES)}")
    _check(seq, target)
    rows = [_row_values(seq, i, target.parent) for i in range(seq.n_steps)]
    with atomic_open(target) as fh:
        if fmt == "csv":
            writer = csv.writer(fh, lineterminator="\n")
            writer.writerow(list(rows[0]))
            for row in rows:
                writer.writerow([repr(v) if isinstance(v, float) else v for v in row.values()])
        else:
            for row in rows:
                if seq.bits is not None:  # the compact form: "bits": "1010"
                    bits = "".join(str(row.pop(c)) for c in BIT_COLUMNS)
                    row = {"time": row.pop("time"), "bits": bits, **row}
                fh.write(json.dumps(row, allow_nan=False) + "\n")
    return target


# --------------------------------------------------------------------- StreetLearn
def streetlearn_to_sequences(area: Any, source: str, out_dir: str | os.PathLike[str],
                             routes: Sequence[int] | None = None, fmt: str = "csv",
                             speed_m_s: float = WALKING_SPEED_M_S) -> list[Path]:
    """Write StreetLearn's published test routes as sequence files, one per route.

    Each row is one panorama of the route: the CNN bits of ``source``
    (``bsd:<net>``), the heading of travel (``area.graph.heading``: StreetLearn's
    ``gsv_yaw`` is the heading of travel), ``distance_m`` the haversine distance
    from the previous panorama (0 on the first row), ``lat``/``lon`` from
    ``coords.csv``, and ``time`` = distance travelled / ``speed_m_s``
    (StreetLearn has no timestamps).

    Parameters
    ----------
    area
        A :class:`maps.streetlearn.StreetLearnArea` or its folder.
    source
        ``bsd:<net>``.
    out_dir
        Folder for the files ``<area>-<net>-route<NNN>.<fmt>`` (NNN: the 0-based route index).
    routes
        Route indices (default: all published test routes).
    fmt
        ``"csv"`` or ``"jsonl"``.
    speed_m_s
        Walking speed for the clock.

    Returns
    -------
    list of Path
        The files written, in route order.

    Raises
    ------
    DataError
        Before anything is written: an area without ``coords.csv``, a source
        that is not ``bsd:<net>``, a route index out of range, a bad format or
        speed, or ``out_dir`` being a file.
    """
    from maps.geodesy import haversine_m
    from maps.streetlearn import StreetLearnArea

    area = area if isinstance(area, StreetLearnArea) else StreetLearnArea(area)
    if fmt not in ("csv", "jsonl"):
        raise DataError(f"format {fmt!r}: expected 'csv' or 'jsonl'")
    if not math.isfinite(speed_m_s) or speed_m_s <= 0:
        raise DataError(f"speed {speed_m_s!r}: expected a positive speed in m/s")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise DataError(f"{out_dir}: exists and is not a folder")
    if area.latlon is None:
        raise DataError(f"{area.folder}: no coords.csv; sequence files need each panorama's lat/lon")
    table = area.observations(source)
    if table.kind != "bsd":
        raise DataError(f"--observations {source!r}: sequence files hold BSD bits (bsd:<net>)")
    all_routes = area.test_routes
    chosen = list(range(len(all_routes))) if routes is None else [int(r) for r in routes]
    bad = [r for r in chosen if not 0 <= r < len(all_routes)]
    if bad:
        raise DataError(f"routes {bad[:5]}: expected indices in [0, {len(all_routes)}) of {area.name}'s test routes")
    heading = np.mod(np.asarray(area.graph.heading, dtype=np.float64), 360.0)
    net = source.partition(":")[2]
    written = []
    for r in chosen:
        idx = all_routes[r]
        ll = area.latlon[idx]
        distance = np.concatenate([[0.0], haversine_m(ll[:-1], ll[1:])])
        seq = RecordedSequence(time_s=np.cumsum(distance) / speed_m_s, bits=table.query[idx], heading_deg=heading[idx],
                               distance_m=distance, truth_latlon=ll, name=f"{area.name}-{net}-route{r:03d}")
        written.append(write_sequence(out_dir / f"{seq.name}.{fmt}", seq))
    return written


@script("python -m evaluation.dense.sequence_files")
def main(argv: Sequence[str] | None = None) -> int:
    """``python -m evaluation.dense.sequence_files AREA --out DIR``: the published test routes as sequence files."""

    from maps.streetlearn import StreetLearnArea

    p = CommandParser(description="Write a StreetLearn area's published test routes as sequence files.")
    p.add_argument("area", type=existing_dir, help="StreetLearn area folder")
    p.add_argument("--out", type=output_dir, required=True, help="output folder")
    p.add_argument("--observations", type=text, default="bsd:resnet18", help="bsd:<net> (default bsd:resnet18)")
    p.add_argument("--routes", type=positive_int, default=None, help="the first N routes (default all)")
    p.add_argument("--format", default="csv", choices=("csv", "jsonl"))
    args = p.parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)
        area = StreetLearnArea(args.area)
        routes = None if args.routes is None else range(args.routes)
        files = streetlearn_to_sequences(area, args.observations, args.out, routes, args.format)
    print(f"wrote {len(files)} sequence files to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
