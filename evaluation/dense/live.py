"""Live localisation: a filter fed one observation at a time from a stream, one JSON line out per line in.

Input, JSON Lines (one object per observation)::

    {"time": 12.5, "observation": [1, 0, 1, 0], "between": 11.8}
    {"time": 20.1, "observation": [[0, 0, 1, 0], 87.0], "between": [10.9, 0]}

``observation`` holds the value of the single observation model, or a list
with one value per model in the order given (``null`` where a sensor gave
nothing); ``between`` the same for the transition models (what was measured
since the previous line; ignored on the first). ``time`` is optional.

Output, one JSON object per input line, flushed at once (so the process can
sit in a robot's pipe)::

    {"step": 3, "time": 20.1, "lat": 40.7061, "lon": -74.0089, "state": 1234, "heading_deg": 28.9,
     "mode_probability": 0.61, "entropy": 2.3, "localised": true, "smoothed_lat": ..., "smoothed_lon": ...,
     "latency_ms": 4.1}

``mode_probability`` is the posterior mass of the best mode, the states
within ``mode_radius_m`` (10 m) of the most probable one: the filter's
probability that the truth lies within 10 m of the reported ``state``.
``mapfilter trial`` checks that it means what it says
(``posterior_calibration``, :mod:`evaluation.dense.posterior`).
*localised* means the best mode has held at least ``localised_mass`` of the
posterior for ``hold`` observations in a row (the trial reports the flag's
precision, ``localised_flag``).

**Any line may be bad; the stream survives it.** A line is checked as
strictly as a sequence file (:mod:`evaluation.dense.sequence_files`): UTF-8
JSON (nested at most as deep as Python's parser goes), an object with known
keys, ``time`` a finite number of seconds that never goes backwards, and each
value checked by its own model (:meth:`~observation_models.base.ObservationModel.check_observation`,
:meth:`~observation_models.base.TransitionModel.check`: a compass of 720 or
``"north"``, a distance ``true`` or ``"10"`` are refused; no list of models is
kept here). A refused line is one error line on stderr naming the line and
the field or the model, and whatever a model raises on a value (a user's
``ValueError``, ``TypeError`` ...) is refused the same way. A refused line
changes nothing: the next good line gives the estimate it would have given
without it (``tests/test_fuzz_stream.py`` checks this on arbitrary bytes and
JSON values). :func:`run_stream` returns the counts; the command prints one
summary line and exits 0 when any observation was localised, 2 when none was.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np

from evaluation.dense.posterior import LOCALISED_HOLD, LOCALISED_MASS, localised_run
from mapfilter.smoothing import FixedLagSmoother, LocalFrame, StepInput
from maps.errors import DataError
from maps.location_graph import LocationGraph

KEYS = ("time", "observation", "between")


def _one_line(text: str) -> str:
    """A message on one line (a user's exception text may hold line breaks)."""
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())


def decode_line(raw: bytes | str) -> str:
    """One input line as text: UTF-8 (a byte-order mark is dropped); DataError otherwise."""
    if isinstance(raw, str):
        return raw.lstrip("\ufeff")
    try:
        return raw.decode("utf-8").lstrip("\ufeff")
    except UnicodeDecodeError as exc:
        raise DataError(f"not UTF-8 text ({exc.reason} at byte {exc.start + 1})") from None


def parse_line(text: bytes | str, n_observation_models: int, n_transition_models: int
               ) -> tuple[float | None, Any, Any]:
    """(time, observation, between) of one input line; DataError naming what is wrong.

    Only the line's form is checked here (JSON, keys, time, one value per
    model); each value is checked by its model when the filter steps.
    """
    line = decode_line(text)
    try:
        obj = json.loads(line)
    except json.JSONDecodeError as exc:
        raise DataError(f"not JSON ({exc.msg} at column {exc.colno})") from None
    except RecursionError:
        raise DataError("not JSON this parser can read: nested too deeply") from None
    except (ValueError, MemoryError) as exc:  # e.g. an integer of more than 4300 digits
        raise DataError(f"not JSON this parser can read ({_one_line(str(exc))[:80]})") from None
    if not isinstance(obj, dict):
        raise DataError(f"expected a JSON object, got {_json_type(obj)}")
    unknown = sorted(set(obj) - set(KEYS))
    if unknown:
        raise DataError(f"unknown key(s) {[k[:40] for k in unknown[:5]]}; expected {', '.join(KEYS)}")
    if "observation" not in obj:
        raise DataError("missing 'observation'")
    t = obj.get("time")
    if t is not None:
        try:
            seconds = float(t) if isinstance(t, (int, float)) and not isinstance(t, bool) else math.nan
        except OverflowError:  # an integer too large for a float
            seconds = math.nan
        if not math.isfinite(seconds):
            raise DataError(f"'time': expected a finite number of seconds, got {_short(t)}")
        t = seconds
    obs = _per_model(obj["observation"], n_observation_models, "observation")
    between = _per_model(obj.get("between"), n_transition_models, "between") if n_transition_models else None
    return t, obs, between


def _json_type(value: Any) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "true/false", type(None): "null"}.get(
        type(value), "a number")


def _short(value: Any, limit: int = 60) -> str:
    try:
        text = json.dumps(value)
    except (ValueError, TypeError, RecursionError):
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _per_model(value: Any, n: int, key: str) -> Any:
    if n <= 1 or value is None:
        return value
    if not isinstance(value, list) or len(value) != n:
        raise DataError(f"'{key}': expected a list of {n} values (one per model, null where not measured), "
                        f"got {_short(value)}")
    return value


@dataclass
class LiveLocaliser:
    """A filter with the bookkeeping of a live run: localised flag, smoother, latency.

    Parameters
    ----------
    filt
        A :class:`~mapfilter.HistogramFilter` or :class:`~mapfilter.ParticleFilter`.
    graph
        Its graph (with lat/lon).
    odometry_index
        Which transition model measures the distance travelled (feeds the smoother); None: no smoother.
    mode_radius_m, localised_mass, hold
        The estimate is the best mode's mean within ``mode_radius_m``;
        *localised* once that mode held ``localised_mass`` for ``hold`` steps.
    """

    filt: Any
    graph: LocationGraph
    odometry_index: int | None = None
    mode_radius_m: float = 10.0
    localised_mass: float = LOCALISED_MASS
    hold: int = LOCALISED_HOLD
    smoother_lag: int = 10
    _run: int = field(default=0, init=False)
    _smoother: FixedLagSmoother | None = field(default=None, init=False)
    _frame: LocalFrame | None = field(default=None, init=False)
    _last_time: float | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        if self.graph.latlon is None:
            raise DataError(f"{self.graph.name}: live localisation needs a map with lat/lon")
        self.reset()

    def reset(self) -> None:
        """Start a new stream: the filter from its prior, no time seen, the smoother empty."""
        assert self.graph.latlon is not None
        self._run, self._last_time, self._smoother = 0, None, None
        if self.odometry_index is not None:
            self._frame = LocalFrame(tuple(np.mean(self.graph.latlon, axis=0)))
            self._smoother = FixedLagSmoother(lag=self.smoother_lag, origin_latlon=self._frame.origin_latlon)
        self.filt.reset()

    def feed(self, time_s: float | None, observation: Any, between: Any) -> dict[str, Any]:
        """Absorb one observation; the output record of this step.

        Raises
        ------
        DataError
            A time before the last one, or a value a model refuses; nothing changed.
        """
        t0 = time.perf_counter()
        if time_s is not None and self._last_time is not None and time_s < self._last_time:
            raise DataError(f"'time': time goes backwards ({time_s:g} after {self._last_time:g})")
        first = self.filt.t == 0
        belief = self.filt.step(observation, None if first else between)  # checks every value before it moves
        if time_s is not None:
            self._last_time = time_s
        self.last_belief = belief
        latlon = belief.mode_position(self.mode_radius_m)
        _, mass = belief.mode(self.mode_radius_m)
        self._run = localised_run(self._run, mass, self.localised_mass)
        state = belief.argmax
        out: dict[str, Any] = {"step": belief.step, "time": time_s, "lat": round(float(latlon[0]), 7),
                               "lon": round(float(latlon[1]), 7), "state": int(state),
                               "heading_deg": round(float(self.graph.heading[state]), 2),
                               "mode_probability": round(float(mass), 6), "entropy": round(belief.entropy, 4),
                               "localised": self._run >= self.hold, "reinitialised": belief.reinitialised}
        if self._smoother is not None and self._frame is not None:
            odo = None
            if not first and between is not None:
                odo_value = between if len(self.filt.transition_models) == 1 else between[self.odometry_index]
                odo = None if odo_value is None else float(odo_value)
            if first or odo is not None:
                res = self._smoother.add(StepInput(xy=self._frame.to_xy(latlon), road_heading_deg=out["heading_deg"],
                                                   odometry_m=odo, dominant=mass >= self.localised_mass))
                if res.latlon is not None:
                    out["smoothed_lat"] = round(float(res.latlon[0]), 7)
                    out["smoothed_lon"] = round(float(res.latlon[1]), 7)
        out["latency_ms"] = round(1e3 * (time.perf_counter() - t0), 3)
        return out

    def feed_line(self, text: bytes | str) -> dict[str, Any]:
        """Parse one input line and absorb it (:func:`parse_line`, :meth:`feed`); DataError when refused."""
        t, obs, between = parse_line(text, len(self.filt.observation_models), len(self.filt.transition_models))
        return self.feed(t, obs, between)


@dataclass
class StreamCounts:
    """What a stream held: observations localised, lines refused, and whether the reader closed the output."""

    localised: int = 0
    refused: int = 0
    closed: bool = False


def run_stream(localiser: LiveLocaliser, lines: Iterable[bytes | str], out: IO[str], err: IO[str],
               source: str = "stdin", prog: str = "mapfilter localise") -> StreamCounts:
    """Feed every line to the localiser, one JSON line out per observation; a refused line is one line on ``err``.

    No line stops the stream: a :class:`DataError` (the line, a value a model
    refuses), a ``RecursionError`` or ``MemoryError`` of an absurd line, and
    any other exception (named as a bug) are reported with the line number
    and the stream goes on. When the reader of ``out`` goes away (a broken
    pipe: ``localise | head -1``) the stream ends quietly (``closed``).
    """
    counts = StreamCounts()
    for lineno, raw in enumerate(lines, start=1):
        if not raw.strip():
            continue
        try:
            record = localiser.feed_line(raw)
        except DataError as exc:
            why = _one_line(str(exc))
        except (RecursionError, MemoryError) as exc:
            why = f"the line is too large or too deeply nested to read ({type(exc).__name__})"
        except Exception as exc:  # noqa: BLE001 - a live stream must outlive one bad line, even our bug's
            why = f"internal error: {type(exc).__name__}: {_one_line(str(exc))} (a bug; the stream goes on)"
        else:
            try:
                out.write(json.dumps(record) + "\n")
                out.flush()
            except BrokenPipeError:
                counts.closed = True
                return counts
            counts.localised += 1
            continue
        counts.refused += 1
        err.write(f"{prog}: {source}: line {lineno}: {why}\n")
        err.flush()
    return counts


class RecordingLocaliser(LiveLocaliser):
    """A live localiser that also keeps what the GeoJSON and the viewer page need."""

    def __init__(self, filt: Any, graph: LocationGraph, odometry_index: int | None, keep_top: int) -> None:
        super().__init__(filt, graph, odometry_index)
        self.keep_top = keep_top
        self.records: list[dict[str, Any]] = []
        self.top: list[Any] = []
        self.observed: list[Any] = []

    def feed(self, time_s: float | None, observation: Any, between: Any) -> dict[str, Any]:
        out = super().feed(time_s, observation, between)
        self.records.append(out)
        if self.keep_top:
            self.top.append(self.last_belief.top_k(self.keep_top))
        self.observed.append(observation)
        return out

    def write_outputs(self, geojson: str | os.PathLike[str] | None = None, html: str | os.PathLike[str] | None = None,
                      observations: str = "", html_max_steps: int | None = None) -> int | None:
        """After the stream: the estimated track as GeoJSON, and the viewer page of the run (at most
        ``html_max_steps`` observations shown); returns the page's size in bytes (None: no page)."""
        from evaluation.dense.run import TrialRun
        from evaluation.dense.views import track_features, write_route_outputs
        from maps.geojson import write_geojson

        live, graph = self, self.graph
        recs = live.records
        est = np.array([[r["lat"], r["lon"]] for r in recs])
        smoothed = (np.array([[r["smoothed_lat"], r["smoothed_lon"]] for r in recs])
                    if all("smoothed_lat" in r for r in recs) else None)
        run = TrialRun(estimate_latlon=est, estimate_state=np.array([r["state"] for r in recs]), seconds=0.0,
                       smoothed_latlon=smoothed, posterior_top=live.top or None)
        if geojson:
            n = len(recs)
            write_geojson(geojson, track_features([run], [None], {0: list(range(0, n, max(1, n // 8)))}, graph))
        if not html:
            return None
        bits = None
        try:  # the first observation model's observations, shown beside the map's bits when they are BSD bits
            first = [o if len(live.filt.observation_models) == 1 else o[0] for o in live.observed]
            arr = np.asarray(first, dtype=np.float64)
            bits = arr.astype(np.uint8) if arr.shape == (len(recs), 4) and np.isin(arr, (0, 1)).all() else None
        except (TypeError, ValueError):  # a sensor that gave nothing (null) at some step, or no bits at all
            bits = None
        times = [r["time"] for r in recs]
        return write_route_outputs(html, run, None, graph, None, f"{graph.name} · live run",
                                   {"observations": observations, "steps": str(len(recs))}, observed_bits=bits,
                                   time_s=None if None in times else np.array(times, dtype=float),
                                   max_steps=html_max_steps)
