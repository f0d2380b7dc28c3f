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

*localised* means the best mode (the states within ``mode_radius_m`` of the
most probable one) has held at least ``localised_mass`` of the posterior for
``hold`` observations in a row. A malformed line gives one error line on
stderr naming the line and what is wrong; the stream goes on. A stream that
ends is a clean end.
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

from mapfilter.smoothing import FixedLagSmoother, LocalFrame, StepInput
from maps.errors import DataError
from maps.location_graph import LocationGraph


def _jsonable(value: Any) -> Any:
    if isinstance(value, list):
        return [_jsonable(v) for v in value]
    return value


def parse_line(text: str, n_observation_models: int, n_transition_models: int
               ) -> tuple[float | None, Any, Any]:
    """(time, observation, between) of one input line; DataError naming what is wrong."""
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(f"not JSON ({exc.msg} at column {exc.colno})") from exc
    if not isinstance(obj, dict):
        raise DataError(f"expected a JSON object, got {type(obj).__name__}")
    unknown = sorted(set(obj) - {"time", "observation", "between"})
    if unknown:
        raise DataError(f"unknown key(s) {unknown}; expected time, observation, between")
    if "observation" not in obj:
        raise DataError("missing 'observation'")
    t = obj.get("time")
    if t is not None:
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
            raise DataError(f"'time': expected a finite number of seconds, got {t!r}")
        t = float(t)
    obs = _per_model(obj["observation"], n_observation_models, "observation")
    between = _per_model(obj.get("between"), n_transition_models, "between") if n_transition_models else None
    return t, obs, between


def _per_model(value: Any, n: int, key: str) -> Any:
    if n <= 1 or value is None:
        return value
    if not isinstance(value, list) or len(value) != n:
        raise DataError(f"'{key}': expected a list of {n} values (one per model, null where not measured), "
                        f"got {json.dumps(value)[:60]}")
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
    localised_mass: float = 0.5
    hold: int = 5
    smoother_lag: int = 10
    _run: int = field(default=0, init=False)
    _smoother: FixedLagSmoother | None = field(default=None, init=False)
    _frame: LocalFrame | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        if self.graph.latlon is None:
            raise DataError(f"{self.graph.name}: live localisation needs a map with lat/lon")
        if self.odometry_index is not None:
            self._frame = LocalFrame(tuple(np.mean(self.graph.latlon, axis=0)))
            self._smoother = FixedLagSmoother(lag=self.smoother_lag, origin_latlon=self._frame.origin_latlon)
        self.filt.reset()

    def feed(self, time_s: float | None, observation: Any, between: Any) -> dict[str, Any]:
        """Absorb one observation; the output record of this step."""
        t0 = time.perf_counter()
        first = self.filt.t == 0
        belief = self.filt.step(observation, None if first else between)
        self.last_belief = belief
        latlon = belief.mode_position(self.mode_radius_m)
        _, mass = belief.mode(self.mode_radius_m)
        self._run = self._run + 1 if mass >= self.localised_mass else 0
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


def run_stream(localiser: LiveLocaliser, lines: Iterable[str], out: IO[str], err: IO[str],
               n_observation_models: int, n_transition_models: int, source: str = "stdin") -> tuple[int, int]:
    """Feed every line to the localiser; returns (observations absorbed, lines refused)."""
    done = refused = 0
    for lineno, text in enumerate(lines, start=1):
        if not text.strip():
            continue
        try:
            t, obs, between = parse_line(text, n_observation_models, n_transition_models)
            record = localiser.feed(t, obs, between)
        except DataError as exc:
            refused += 1
            err.write(f"mapfilter localise: {source}: line {lineno}: {exc}\n")
            err.flush()
            continue
        out.write(json.dumps(record) + "\n")
        out.flush()
        done += 1
    return done, refused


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
                      observations: str = "") -> None:
        """After the stream: the estimated track as GeoJSON, and the viewer page of the run."""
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
        if html:
            bits = None
            try:  # the first observation model's observations, shown beside the map's bits when they are BSD bits
                first = [o if len(live.filt.observation_models) == 1 else o[0] for o in live.observed]
                arr = np.asarray(first, dtype=np.float64)
                bits = arr.astype(np.uint8) if arr.shape == (len(recs), 4) and np.isin(arr, (0, 1)).all() else None
            except (TypeError, ValueError):
                bits = None
            times = [r["time"] for r in recs]
            write_route_outputs(html, run, None, graph, None, f"{graph.name} · live run",
                                {"observations": observations, "steps": str(len(recs))},
                                observed_bits=bits, time_s=None if None in times else np.array(times, dtype=float))
