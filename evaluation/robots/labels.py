"""BSD training labels from the map: the map's bits at each GPS fix of a recorded route with images.

The thesis's way of getting training data for the junction and gap
classifiers: walk (or drive) a route recording the four views and GPS, then
label each view with what the map says is there. Each fix is matched to the
nearest state of the dense map heading its way (:func:`maps.matching.match_states`:
within ``max_distance_m`` and 60°); that state's BSD labels the fix's four
views — front and back for the junction classifier, right and left for the
gap classifier. The heading is the sequence's ``heading_deg`` column, or
where a file has none the heading of travel between consecutive fixes
(printed and recorded).

A fix too far from any road heading its way (GPS off by more than the
distance, a path the map does not have) gets no label: it is dropped and
counted. The table of every fix — its distance to the nearest map state (the
road, to within half a spacing), the matched state, its four bits and the
raw measurements behind them (how far the junction ahead is, how long the
longest free run of gap rays) — is written beside the labels, with a summary
per distance band and bit.

Outputs (the layouts :func:`observation_models.images.bsd_cnn.load_bsd_dataset` reads):

* ``labels.csv`` (``location_id, view, label, path``) and the views copied to ``images/``, or
* ``junctions/ non_junctions/ gaps/ non_gaps/`` with the views copied in;
* ``fixes.csv``: one row per fix (kept or dropped); ``labels.json``: the summary.
"""

from __future__ import annotations

import csv
import itertools
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.dense.sequence_files import RecordedSequence
from maps.errors import DataError
from maps.location_graph import LocationGraph
from maps.matching import match_states

VIEWS: tuple[str, ...] = ("front", "right", "back", "left")  # BSD bit order
TASK_FOLDERS = {("front", 1): "junctions", ("front", 0): "non_junctions", ("back", 1): "junctions",
                ("back", 0): "non_junctions", ("right", 1): "gaps", ("right", 0): "non_gaps",
                ("left", 1): "gaps", ("left", 0): "non_gaps"}
LAYOUTS: tuple[str, ...] = ("csv", "folders")
MAX_ROAD_DISTANCE_M = 15.0  # the trial's off-road limit (evaluation.dense.inputs.OFF_ROAD_M)
MAX_HEADING_DEG = 60.0
DISTANCE_BANDS_M: tuple[float, ...] = (2.0, 5.0, 10.0, 15.0)
RAW_COLUMNS: tuple[str, ...] = ("dist_front_junction_m", "gap_run_max_right", "dist_back_junction_m",
                                "gap_run_max_left")  # the raw measurement behind each bit, in bit order


@dataclass(frozen=True)
class FixLabels:
    """Every fix of the recorded routes and the map's labels for it.

    Attributes
    ----------
    sequence, row
        (P,) the file's name and the fix's 1-based data row.
    location_id
        (P,) ``<sequence>-<row>``: the name of the fix's views in the training layout.
    latlon, heading_deg
        (P, 2), (P,) the fix and the heading used to match it.
    heading_source
        Per sequence: ``"heading_deg column"`` or ``"GPS track"``.
    state, state_distance_m, road_distance_m, heading_difference_deg
        The match (:class:`maps.matching.StateMatch`); ``state`` −1 where dropped.
    bits
        (P, 4) int: the map's bits at the matched state, −1 where dropped.
    raw
        (P, 4) the raw measurement behind each bit (:data:`RAW_COLUMNS`), NaN where dropped.
    images
        P tuples of the four views' paths.
    """

    sequence: list[str]
    row: np.ndarray
    location_id: list[str]
    latlon: np.ndarray
    heading_deg: np.ndarray
    heading_source: dict[str, str]
    state: np.ndarray
    state_distance_m: np.ndarray
    road_distance_m: np.ndarray
    heading_difference_deg: np.ndarray
    bits: np.ndarray
    raw: np.ndarray
    images: list[tuple[Path, ...]]

    @property
    def kept(self) -> np.ndarray:
        """(P,) bool: fixes with labels."""
        return self.state >= 0


def check_labelled_routes(seqs: Sequence[RecordedSequence]) -> None:
    """Refuse a file without the views or without GPS fixes (one line naming it)."""
    for s in seqs:
        where = str(s.path) if s.path is not None else s.name
        if s.image_paths is None:
            raise DataError(f"{where}: no image columns (front_image …): label-bsd labels the views of each fix")
        if s.truth_latlon is None:
            raise DataError(f"{where}: no lat/lon columns: label-bsd needs the GPS fix of each row")
        if s.n_steps < 2 and s.heading_deg is None:
            raise DataError(f"{where}: one row and no heading_deg column: the heading cannot be told")


def label_fixes(seqs: Sequence[RecordedSequence], graph: LocationGraph,
                max_distance_m: float = MAX_ROAD_DISTANCE_M, max_heading_deg: float = MAX_HEADING_DEG) -> FixLabels:
    """Match every fix to the map and read its labels (module docstring).

    Raises
    ------
    DataError
        A file without views or fixes, a track whose heading cannot be told, or a map without lat/lon.
    """
    from evaluation.dense.sequence import travel_heading_deg

    check_labelled_routes(seqs)
    names, rows, ids, ll, heading, images = [], [], [], [], [], []
    source: dict[str, str] = {}
    for s in seqs:
        assert s.truth_latlon is not None and s.image_paths is not None
        if s.heading_deg is not None:
            h, source[s.name] = np.asarray(s.heading_deg, dtype=np.float64), "heading_deg column"
        else:
            h, source[s.name] = travel_heading_deg(s.truth_latlon), "GPS track"
            if not np.isfinite(h).all():
                raise DataError(f"{s.path or s.name}: no heading_deg column and the fixes never move: the heading "
                                "cannot be told")
        names += [s.name] * s.n_steps
        rows.append(np.arange(1, s.n_steps + 1))
        ids += [f"{s.name}-{r:05d}" for r in range(1, s.n_steps + 1)]
        ll.append(np.asarray(s.truth_latlon, dtype=np.float64))
        heading.append(h)
        images += [tuple(p) for p in s.image_paths]
    if len(set(ids)) != len(ids):
        raise DataError("--sequence: two files have the same name; their views would share names")
    latlon, head = np.vstack(ll), np.concatenate(heading)
    match = match_states(graph, latlon, head, max_distance_m, max_heading_deg)
    kept = match.matched
    bits = np.full((len(latlon), 4), -1, dtype=np.int64)
    bits[kept] = graph.bsd[match.state[kept]]
    raw = np.full((len(latlon), 4), np.nan)
    for c, key in enumerate(RAW_COLUMNS):
        if key in graph.raw:
            raw[kept, c] = np.asarray(graph.raw[key])[match.state[kept]]
    return FixLabels(sequence=names, row=np.concatenate(rows), location_id=ids, latlon=latlon, heading_deg=head,
                     heading_source=source, state=match.state, state_distance_m=match.distance_m,
                     road_distance_m=match.nearest_m, heading_difference_deg=match.heading_difference_deg,
                     bits=bits, raw=raw, images=images)


def distance_bands(labels: FixLabels, bands_m: Sequence[float] = DISTANCE_BANDS_M) -> list[dict[str, Any]]:
    """Per band of distance to the road: fixes, labelled fixes and, per bit, how many are 1."""
    edges = [0.0, *bands_m, np.inf]
    out = []
    d = np.nan_to_num(labels.road_distance_m, nan=np.inf)
    for lo, hi in itertools.pairwise(edges):
        inside = (d >= lo) & (d < hi)
        kept = inside & labels.kept
        row: dict[str, Any] = {"from_m": lo, "to_m": None if np.isinf(hi) else hi, "fixes": int(inside.sum()),
                               "labelled": int(kept.sum())}
        for c, view in enumerate(VIEWS):
            row[f"{view}_ones"] = int((labels.bits[kept, c] == 1).sum())
        out.append(row)
    return out


def summary(labels: FixLabels, max_distance_m: float) -> dict[str, Any]:
    """The JSON summary: counts, what was dropped and why, the bits' balance, the distance bands."""
    kept = labels.kept
    d = labels.road_distance_m[~kept]
    return {
        "fixes": len(kept), "labelled": int(kept.sum()),
        "dropped": {"count": int((~kept).sum()),
                    "why": f"no map state heading the fix's way within {max_distance_m:g} m (and "
                           f"{MAX_HEADING_DEG:g} degrees)",
                    "max_road_distance_m": None if not len(d) or not np.isfinite(d).any()
                    else round(float(np.nanmax(d)), 2)},
        "heading": labels.heading_source,
        "views_per_class": {folder: int(sum((labels.bits[kept, VIEWS.index(v)] == lab).sum()
                                            for (v, lab), f in TASK_FOLDERS.items() if f == folder))
                            for folder in ("junctions", "non_junctions", "gaps", "non_gaps")},
        "bit_ones": {v: int((labels.bits[kept, c] == 1).sum()) for c, v in enumerate(VIEWS)},
        "distance_bands": distance_bands(labels),
    }


def _copy(src: Path, dst: Path) -> None:
    from maps.atomic import atomic_path

    with atomic_path(dst) as tmp:
        tmp.write_bytes(Path(src).read_bytes())


def write_labels(labels: FixLabels, out_dir: str | os.PathLike[str], layout: str = "csv") -> int:
    """Write the training layout and ``fixes.csv`` into ``out_dir`` (atomically, file by file); returns the views.

    Raises
    ------
    DataError
        On an unknown layout.
    """
    from maps.atomic import atomic_open

    if layout not in LAYOUTS:
        raise DataError(f"--layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
    out = Path(out_dir)
    n_views = 0
    label_rows = []
    for i in np.flatnonzero(labels.kept):
        for c, view in enumerate(VIEWS):
            src = Path(labels.images[i][c])
            label = int(labels.bits[i, c])
            name = f"{labels.location_id[i]}_{view}{src.suffix.lower()}"
            rel = Path("images" if layout == "csv" else TASK_FOLDERS[(view, label)]) / name
            _copy(src, out / rel)
            label_rows.append((labels.location_id[i], view, label, rel.as_posix()))
            n_views += 1
    if layout == "csv":
        with atomic_open(out / "labels.csv") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(["location_id", "view", "label", "path"])
            w.writerows(label_rows)
    with atomic_open(out / "fixes.csv") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["sequence", "row", "location_id", "lat", "lon", "heading_deg", "road_distance_m", "kept",
                    "state", "state_distance_m", "heading_difference_deg", *VIEWS, *RAW_COLUMNS])
        for i in range(len(labels.row)):
            kept = bool(labels.kept[i])

            def num(v: float, digits: int) -> str:
                return "" if not np.isfinite(v) else repr(round(float(v), digits))

            w.writerow([labels.sequence[i], int(labels.row[i]), labels.location_id[i], repr(float(labels.latlon[i, 0])),
                        repr(float(labels.latlon[i, 1])), num(labels.heading_deg[i], 3),
                        num(labels.road_distance_m[i], 3), int(kept), int(labels.state[i]) if kept else "",
                        num(labels.state_distance_m[i], 3), num(labels.heading_difference_deg[i], 2),
                        *([int(b) for b in labels.bits[i]] if kept else [""] * 4),
                        *(num(v, 3) for v in labels.raw[i])])
    return n_views
