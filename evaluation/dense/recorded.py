"""A user's recorded routes (sequence files, :mod:`evaluation.dense.sequence_files`) as trial sequences.

Everything comes from the recording: the BSD bits (or the four views, turned
into bits by a trained BSD model, as ``mapfilter predict-bsd`` makes), the
heading column (turn codes between rows; a compass reading; the change of
heading between rows) and the distance column (odometry). Only when asked
(``gps_odometry_noise``) does the distance between consecutive GPS fixes,
with multiplicative noise, stand in for a missing distance column — and the
JSON says so. The truth, when the file has lat/lon, is used for scoring only.

What a recording cannot mean is refused before the filter runs, naming the
file, row and column: the same file given twice, a step longer than
``--max-distance`` (or, without it, than any move on the map), and a file
whose GPS fixes lie mostly outside the map's extent (a few outside are
counted and said). A ``--bsd-model`` that no file needs is said too.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from evaluation.dense.design import TrialDesign, TrialSetup
from evaluation.dense.filters import build_filter, sensor_models, with_error_runs
from evaluation.dense.inputs import DenseMap, calibration_area, inside_box, map_around
from evaluation.dense.posterior import posterior_record
from evaluation.dense.run import filter_record, localise_routes
from evaluation.dense.scores import score_runs
from evaluation.dense.sequence import TrialSequence
from evaluation.dense.sequence_files import RecordedSequence, read_sequences
from maps.errors import DataError
from maps.geodesy import haversine_m
from maps.turns import classify_turns, heading_change


@dataclass(frozen=True)
class RecordedSensors:
    """Which recorded columns feed which model, and how.

    Attributes
    ----------
    turn_mode, turn_threshold
        Turn codes from the heading column (``"none"``: no turns).
    compass
        Use the heading column as a compass reading (its σ is the model's).
    heading_change
        Use the change of the heading column between rows as a heading-change measurement.
    gps_odometry_noise
        Without a distance column: the distance between consecutive GPS fixes times
        ``1 + noise · N(0, 1)``; None: a distance column is required.
    """

    turn_mode: str = "lr"
    turn_threshold: float = 60.0
    compass: bool = False
    heading_change: bool = False
    gps_odometry_noise: float | None = None


def bits_from_images(seq: RecordedSequence, model_path: str | os.PathLike[str], threshold: float = 0.5) -> np.ndarray:
    """(L, 4) bits predicted from the four views of every row by a trained BSD model."""
    from observation_models.images.bsd_cnn import TASK_OF_VIEW, VIEWS, load_bsd_model
    from observation_models.images.proposals import read_image

    assert seq.image_paths is not None
    net = load_bsd_model(model_path)
    images = [read_image(p) for row in seq.image_paths for p in row]
    probs = net.predict_proba(images)  # (4L, 2): [p(junction), p(gap)] per view
    p = np.array([probs[4 * i + k, TASK_OF_VIEW[v]] for i in range(seq.n_steps) for k, v in enumerate(VIEWS)])
    return (p.reshape(seq.n_steps, 4) >= threshold).astype(np.uint8)


def recorded_to_trial(seq: RecordedSequence, sensors: RecordedSensors, rng: np.random.Generator,
                      bsd_model: str | os.PathLike[str] | None = None) -> tuple[TrialSequence, list[str]]:
    """One recording as a trial sequence, and notes of what was derived how (for the JSON).

    Observations: [bits, (compass heading)]; between: [odometry, (turn code), (heading change)].
    """
    where = str(seq.path) if seq.path is not None else seq.name
    notes: list[str] = []
    if seq.bits is not None:
        bits = seq.bits
    elif seq.image_paths is not None:
        if bsd_model is None:
            raise DataError(f"{where}: the rows give images, not bits: give --bsd-model (a trained BSD model)")
        bits = bits_from_images(seq, bsd_model)
        notes.append(f"bits predicted from the views by {bsd_model}")
    else:
        raise DataError(f"{where}: no bits and no images")
    needs_heading = sensors.turn_mode != "none" or sensors.compass or sensors.heading_change
    if needs_heading and seq.heading_deg is None:
        raise DataError(f"{where}: column 'heading_deg' is needed for turns, --compass and --heading-change "
                        "(or run with --turns none)")
    n = seq.n_steps
    if seq.distance_m is not None:
        odometry = np.asarray(seq.distance_m[1:], dtype=np.float64)
    elif sensors.gps_odometry_noise is not None:
        if seq.truth_latlon is None:
            raise DataError(f"{where}: no 'distance_m' column and no lat/lon to derive it from")
        steps = haversine_m(seq.truth_latlon[:-1], seq.truth_latlon[1:])
        odometry = np.maximum(steps * (1.0 + sensors.gps_odometry_noise * rng.standard_normal(n - 1)), 0.0)
        notes.append(f"odometry: distance between GPS fixes × (1 + {sensors.gps_odometry_noise:g}·N(0,1)) "
                     "(no distance column)")
    else:
        raise DataError(f"{where}: column 'distance_m' is missing (give --distance-from-gps NOISE to use the GPS "
                        "fixes instead)")
    observations: list[np.ndarray] = [bits]
    between: list[np.ndarray] = [odometry]
    heading = None if seq.heading_deg is None else np.asarray(seq.heading_deg, dtype=np.float64)
    if sensors.compass:
        assert heading is not None
        observations.append(heading)
    if sensors.turn_mode != "none":
        assert heading is not None
        between.append(classify_turns(heading_change(heading[:-1], heading[1:]), sensors.turn_mode,
                                      sensors.turn_threshold).astype(np.int64))
    if sensors.heading_change:
        assert heading is not None
        between.append(heading_change(heading[:-1], heading[1:]))
    if seq.truth_latlon is not None:
        travelled = np.concatenate([[0.0], np.cumsum(haversine_m(seq.truth_latlon[:-1], seq.truth_latlon[1:]))])
        truth = seq.truth_latlon
    else:
        travelled = np.concatenate([[0.0], np.cumsum(odometry)])
        truth = np.full((n, 2), np.nan)
    return TrialSequence(truth_latlon=truth, observations=observations, between=between, travelled_m=travelled,
                         name=seq.name, truth_heading_deg=heading), notes


def refuse_duplicates(paths: Sequence[str | os.PathLike[str]]) -> None:
    """Refuse a sequence file given twice (also through a link): it would count as two routes."""
    from evaluation.outputs import same_file

    for i, a in enumerate(paths):
        for b in paths[:i]:
            if same_file(a, b):
                raise DataError(f"--sequence {a}: given twice (also as {b}); give each recording once")


def check_steps(recs: Sequence[RecordedSequence], sequences: Sequence[TrialSequence], limit: float,
                why: str) -> None:
    """Refuse a measured step (``between[0]``) longer than ``limit`` metres, naming the file, row and column.

    ``why`` says what the limit is (``--max-distance`` or the map's longest move) and is appended to the message.
    """
    for rec, seq in zip(recs, sequences):
        steps = np.asarray(seq.between[0], dtype=np.float64)
        bad = np.flatnonzero(steps > limit)
        if bad.size:
            k = int(bad[0])
            column = "distance_m" if rec.distance_m is not None else "lat"  # else: the distance between GPS fixes
            where = rec.path if rec.path is not None else rec.name
            raise DataError(f"{where}: row {k + 2}, column {column!r}: a step of {steps[k]:g} m {why}")


def check_fixes_inside(recs: Sequence[RecordedSequence], dense: DenseMap, margin_m: float = 150.0) -> dict[str, int]:
    """{route: GPS fixes outside the map's extent}; a file with most of its fixes outside is refused.

    The extent is the box of the map's states widened by ``margin_m``: a fix
    beyond it cannot be on the map (the extract, or the ``--bbox`` the map was
    cut to, ends before it), and scoring against it measures the distance to
    the extract, not the filter.
    """
    from maps.geodesy import margin_degrees

    ll = dense.graph.latlon
    if ll is None or not len(ll):
        return {}
    dlat, dlon = margin_degrees(margin_m, float(np.mean(ll[:, 0])))
    box = (float(ll[:, 1].min() - dlon), float(ll[:, 0].min() - dlat), float(ll[:, 1].max() + dlon),
           float(ll[:, 0].max() + dlat))
    outside: dict[str, int] = {}
    for rec in recs:
        if rec.truth_latlon is None:
            continue
        count = int((~inside_box(rec.truth_latlon, box)).sum())
        if 2 * count > rec.n_steps:
            raise DataError(f"{rec.path or rec.name}: {count} of {rec.n_steps} GPS fixes (lat, lon) lie outside the "
                            f"map's extent (W,S,E,N = {', '.join(f'{v:.5f}' for v in box)}); give the extract "
                            "that covers the recording (--osm), or check the file's lat/lon")
        if count:
            outside[rec.name] = count
    return outside


def recorded_extent(seqs: Sequence[RecordedSequence]) -> np.ndarray | None:
    """(K, 2) every ground-truth position of the recordings (for the map's extent), or None when none has any."""
    fixes = [s.truth_latlon for s in seqs if s.truth_latlon is not None]
    return np.concatenate(fixes) if fixes else None


@dataclass(frozen=True)
class RecordedTrial:
    """The dense trial on a user's recorded routes: the sequence files, the extract, and how bits and distances are
    read (``bsd_model`` turns views into bits; ``gps_odometry_noise`` lets GPS fixes stand in for distances)."""

    paths: tuple[str | os.PathLike[str], ...]
    osm: str | os.PathLike[str]
    bsd_model: str | os.PathLike[str] | None = None
    gps_odometry_noise: float | None = None

    def run(self, setup: TrialSetup, design: TrialDesign, calibrate_on: tuple[Any, Any] | None, cache: Any,
            runner: Any = None, *,
            method: str = "bayes", particles: int = 20_000, smooth: bool = True, keep_top: int = 0,
            keep_index: int = 0, progress: bool = True) -> tuple[dict[str, Any], list, Any, list, tuple]:
        """Localise every recorded route with ``design``: (payload, runs, dense map, sequences, (errors, travelled,
        smoothed errors) or Nones when a route has no ground truth)."""
        refuse_duplicates(self.paths)
        recs = read_sequences(self.paths)
        sensors = RecordedSensors(setup.turns, setup.threshold, compass=bool(setup.compass_deg),
                                  heading_change=bool(setup.heading_change_deg),
                                  gps_odometry_noise=self.gps_odometry_noise)
        rng = np.random.default_rng(setup.seed)
        sequences, notes = [], []
        for rec in recs:
            seq, note = recorded_to_trial(rec, sensors, rng, self.bsd_model)
            sequences.append(seq)
            notes += [f"{rec.name}: {n}" for n in note]
        if keep_index >= len(sequences):
            raise DataError(f"--html-route {keep_index}: expected 0 … {len(sequences) - 1} ({len(sequences)} routes)")
        said: list[str] = []  # printed by the command, kept in the JSON
        if self.bsd_model is not None and all(r.bits is not None for r in recs):
            said.append(f"--bsd-model {self.bsd_model} is not used: every sequence gives its bits")
        if setup.max_distance_m is not None:  # refused before the map is built
            check_steps(recs, sequences, setup.max_distance_m,
                        f"is longer than --max-distance {setup.max_distance_m:g} m")
        calibration = (None if calibrate_on is None
                       else calibration_area(calibrate_on[0], calibrate_on[1], setup, design.map, cache, progress))
        dense = map_around(recorded_extent(recs), self.osm, design.map, setup.bbox, cache, progress)
        outside = check_fixes_inside(recs, dense)
        said += [f"{name}: {count} GPS fixes outside the map's extent (scored as they are)"
                 for name, count in outside.items()]
        other = sensor_models(setup, design, users=False)  # a recording holds bits and a compass
        filt, models = build_filter(dense.graph, sequences, setup, design, calibration, other, method, particles,
                                    setup.seed)
        if setup.max_distance_m is None:
            longest = filt.longest_move_m
            check_steps(recs, sequences, longest, f"is longer than any move on the map ({longest:.1f} m); check "
                        "the column's unit, or give --max-distance M to bound the steps")
        n_trans = len(sequences[0].between) if sequences else 0
        sequences = with_error_runs(sequences, models)
        runs, filtering, smoothing = localise_routes(filt, sequences, dense.graph, setup, design, n_trans, smooth,
                                                     runner, keep_top, keep_index, progress, f"trial ({method})")
        payload: dict[str, Any] = {"dataset": f"{len(recs)} recorded route(s)", "osm": str(self.osm),
                                   "method": method, "spacing_m": design.map.spacing_m, "n_routes": len(sequences)}
        arrays: tuple = (None, None, None)
        if bool(np.isfinite(np.concatenate([s.truth_latlon for s in sequences])).all()):
            scores, errors, travelled, smoothed = score_runs(runs, sequences, smooth)
            payload.update(scores)
            payload.update(posterior_record(runs, sequences, dense.graph, design.mode_radius_m))
            arrays = (errors, travelled, smoothed)
        else:
            payload["scored"] = "no: some sequence has no ground truth (lat/lon)"
            payload["estimates_latlon"] = [np.round(r.estimate_latlon, 7).tolist() for r in runs]
        payload.update({
            "observations": "recorded bits",
            **filter_record(setup, design, models, dense, runs, filtering, smoothing, smooth),
            "oracle_bits": {"on": False},
            "sensors": {"compass": "the recorded heading column" if setup.compass_deg else None,
                        "heading_change": "the change of the recorded heading between rows" if setup.heading_change_deg
                        else None, "odometry": "the recorded distance column" if self.gps_odometry_noise is None
                        else "distance column, or GPS fixes where it is missing", "derived": notes},
            "sequence_files": [str(p) for p in self.paths],
            "gps_fixes_outside_map": outside,
            "notes": said,
        })
        return payload, runs, dense, sequences, arrays
