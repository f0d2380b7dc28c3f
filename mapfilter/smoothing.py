"""Metric refinement of a filter's dominant mode: a fixed-lag pose-graph smoother (gtsam).

A filter on a dense map knows *which road* the user is on long before it knows
*where along it*: BSD bits change only at junctions and gaps, so the best mode
is tight across the road and loose along it. Odometry, on the other hand, knows
the distances between observations well. The smoother fuses the two over the
last ``lag`` observations:

* one ``Pose2`` per observation (x east, y north in a local metric frame,
  theta counter-clockwise from east);
* a **road prior** tying each pose to the mode: a position prior whose
  covariance is aligned with the road (σ along, σ across) and a heading prior
  on the road direction; both robust (Huber or Cauchy) because a mode can be
  wrong;
* an **odometry factor** (``BetweenFactorPose2``) between consecutive poses: the
  measured distance ``d`` as the chord of a sharp turn by Δ (length
  ``d cos(Δ/2)`` at ``Δ/2`` from the first pose's heading), with forward and
  lateral σ ``max(σ_rel d, σ_min)``, the lateral one widened by
  ``d sin(|Δ|/2) / √3`` because the turn may happen anywhere along the step.
  Δ is the measured heading change when a heading-change sensor is given (its
  σ), otherwise the turn between the two modes' roads, held loosely
  (``turn_sigma_deg``): then the road priors carry the heading;
* a **compass factor** (a prior on theta only) when an absolute heading is given.

``gtsam.BatchFixedLagSmoother`` keeps the last ``lag + 1`` poses and
marginalises older ones, so each step costs a small Levenberg–Marquardt solve.

Why not ``PriorFactorPose2`` for the road prior: its error is the SE(2)
logarithm, which mixes a heading error into the across-road residual (about
half the heading error in radians times the along-road error), so a tight
across-road σ would pull the pose off the road whenever the heading is off.
The translation and rotation priors used here keep across-road error exactly
the distance from the road line through the mode.

How it fails: the filter's estimates are not independent measurements — the
filter has already used the odometry, so its errors are correlated from step
to step and the smoother's gain on real filter output is smaller than on
independent noise (see ``evaluation/studies/smoother_lag.py``). A mode on the
wrong road is only caught by the robust kernel (one step) or by the reset
(``reset_distance_m``, a lasting jump); a slowly drifting wrong mode is
followed.

Headings in and out are compass degrees (0 = north, 90 = east), as everywhere
in mapfilter; theta = radians(90 − heading).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

import gtsam
import numpy as np

from maps.errors import DataError
from maps.geodesy import latlon_from_xy, local_xy

Status = Literal["inactive", "started", "reset", "smoothing"]


def compass_to_theta(heading_deg: float | np.ndarray) -> float | np.ndarray:
    """Compass degrees (0 = north, clockwise) → radians counter-clockwise from east, wrapped to (−π, π]."""
    t = np.radians(90.0 - np.asarray(heading_deg, dtype=np.float64))
    t = np.pi - np.mod(np.pi - t, 2 * np.pi)
    return float(t) if t.ndim == 0 else t


def theta_to_compass(theta: float | np.ndarray) -> float | np.ndarray:
    """Radians counter-clockwise from east → compass degrees in [0, 360)."""
    h = np.mod(90.0 - np.degrees(np.asarray(theta, dtype=np.float64)), 360.0)
    return float(h) if h.ndim == 0 else h


@dataclass(frozen=True)
class LocalFrame:
    """A local equirectangular frame about ``origin_latlon``: x metres east, y metres north.

    ``to_latlon`` is the exact inverse of ``to_xy``, so a round trip loses
    nothing. Distances in the frame differ from great-circle ones by about
    ``Δlat · tan(lat0)`` relative in the east–west direction (Δlat in radians
    from the origin): under 0.05 % (0.5 m per km) within 2 km of the origin
    below 60° latitude, far less than the map's own accuracy.
    """

    origin_latlon: tuple[float, float]

    def __post_init__(self) -> None:
        lat, lon = (float(v) for v in self.origin_latlon)
        if not (np.isfinite(lat) and np.isfinite(lon) and -85.0 < lat < 85.0):
            raise DataError(f"origin_latlon {self.origin_latlon}: expected finite (lat, lon) with |lat| < 85")
        object.__setattr__(self, "origin_latlon", (lat, lon))

    def to_xy(self, latlon: np.ndarray) -> np.ndarray:
        """(…, 2) lat/lon degrees → (…, 2) metres east, north."""
        return local_xy(latlon, np.asarray(self.origin_latlon))

    def to_latlon(self, xy: np.ndarray) -> np.ndarray:
        """(…, 2) metres east, north → (…, 2) lat/lon degrees."""
        return latlon_from_xy(xy, np.asarray(self.origin_latlon))


@dataclass(frozen=True)
class StepInput:
    """What the filter and the sensors give the smoother at one observation.

    Attributes
    ----------
    xy
        (2,) position of the filter's best mode, metres east/north in the smoother's frame.
    road_heading_deg
        Compass direction of travel of the road at the mode (the mode state's heading).
    odometry_m
        Measured distance since the previous observation; ignored (may be None)
        at the first step of a track.
    dominant
        Whether the filter has one dominant mode now; smoothing runs only then.
    along_sigma_m, across_sigma_m
        This step's spread of the mode along / across the road (e.g. the
        posterior std); None takes the smoother's defaults.
    compass_deg, compass_sigma_deg
        Absolute heading measured at this observation and its σ (None: the
        smoother's ``compass_sigma_deg``).
    heading_change_deg, heading_change_sigma_deg
        Measured change of heading since the previous observation (compass
        sense: clockwise positive) and its σ (None: the smoother's default).
    """

    xy: Sequence[float] | np.ndarray
    road_heading_deg: float
    odometry_m: float | None = None
    dominant: bool = True
    along_sigma_m: float | None = None
    across_sigma_m: float | None = None
    compass_deg: float | None = None
    compass_sigma_deg: float | None = None
    heading_change_deg: float | None = None
    heading_change_sigma_deg: float | None = None


@dataclass(frozen=True)
class SmoothedStep:
    """The smoother's answer after one observation.

    Attributes
    ----------
    step
        Index of this observation (counted from the last :meth:`FixedLagSmoother.reset`).
    xy
        (2,) smoothed current position (the raw mode while inactive).
    heading_deg
        Smoothed current heading (the road heading while inactive).
    status
        ``"inactive"`` (no dominant mode: raw mode returned), ``"started"`` (first
        pose of a new track), ``"reset"`` (the mode jumped away from the track,
        which was restarted here), ``"smoothing"``.
    window_steps
        (W,) the observations whose poses the smoother holds, oldest first; the
        last is this one. The caller may overwrite its track with these.
    window_xy, window_heading_deg
        (W, 2) and (W,) their refined positions and headings.
    latlon, window_latlon
        The same positions as lat/lon when the smoother has a :class:`LocalFrame`, else None.
    """

    step: int
    xy: np.ndarray
    heading_deg: float
    status: Status
    window_steps: np.ndarray
    window_xy: np.ndarray
    window_heading_deg: np.ndarray
    latlon: np.ndarray | None = None
    window_latlon: np.ndarray | None = None

    @property
    def active(self) -> bool:
        """Whether the smoother (rather than the raw mode) produced ``xy``."""
        return self.status != "inactive"


def _positive(name: str, value: float | None, allow_none: bool = False) -> float | None:
    if value is None:
        if allow_none:
            return None
        raise DataError(f"{name}: expected a positive number, got None")
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise DataError(f"{name}: expected a positive finite number, got {value}")
    return v


def _wrap(a: float) -> float:
    return float(np.pi - np.mod(np.pi - a, 2 * np.pi))


class FixedLagSmoother:
    """Fixed-lag smoother of the dominant mode's track with odometry, road priors and heading sensors.

    Parameters
    ----------
    lag
        Number of earlier observations kept and refined with the current one
        (the window holds ``lag + 1`` poses).
    odometry_sigma_rel, odometry_sigma_min_m
        σ of the odometry distance: ``max(odometry_sigma_rel · d, odometry_sigma_min_m)``.
    along_road_sigma_m, across_road_sigma_m
        Default σ of the mode along and across its road (a step may override them).
    road_heading_sigma_deg
        σ of the heading prior tying the pose to its road's direction.
    turn_sigma_deg
        σ of the odometry factor's turn when no heading change is measured
        (the turn between the two modes' roads stands in for it).
    compass_sigma_deg, heading_change_sigma_deg
        Default σ of the compass and of the heading-change sensor; None means a
        step that gives the measurement must give its σ.
    robust
        Robust kernel on the road priors: ``True`` or ``"huber"`` (k = 1.345),
        ``"cauchy"`` (k = 1), ``False`` or ``None`` for plain least squares.
    reset_distance_m
        The track restarts when the mode lies farther than this from where the
        odometry puts the last smoothed pose (the filter has re-localised).
    origin_latlon
        If given, the frame of ``xy`` is the :class:`LocalFrame` about this
        point and the answers carry lat/lon too.
    """

    def __init__(self, lag: int = 10, odometry_sigma_rel: float = 0.1, odometry_sigma_min_m: float = 1.0,
                 along_road_sigma_m: float = 6.0, across_road_sigma_m: float = 1.5,
                 road_heading_sigma_deg: float = 15.0, turn_sigma_deg: float = 45.0,
                 compass_sigma_deg: float | None = None, heading_change_sigma_deg: float | None = None,
                 robust: bool | str | None = True, reset_distance_m: float = 30.0,
                 origin_latlon: tuple[float, float] | None = None) -> None:
        if isinstance(lag, bool) or not isinstance(lag, (int, np.integer)) or lag < 1:
            raise DataError(f"lag: expected a whole number of observations >= 1, got {lag!r}")
        if not (np.isfinite(odometry_sigma_rel) and odometry_sigma_rel >= 0):
            raise DataError(f"odometry_sigma_rel: expected a relative σ >= 0, got {odometry_sigma_rel}")
        self.lag = int(lag)
        self.odometry_sigma_rel = float(odometry_sigma_rel)
        self.odometry_sigma_min_m = _positive("odometry_sigma_min_m", odometry_sigma_min_m)
        self.along_road_sigma_m = _positive("along_road_sigma_m", along_road_sigma_m)
        self.across_road_sigma_m = _positive("across_road_sigma_m", across_road_sigma_m)
        self.road_heading_sigma_deg = _positive("road_heading_sigma_deg", road_heading_sigma_deg)
        self.turn_sigma_deg = _positive("turn_sigma_deg", turn_sigma_deg)
        self.compass_sigma_deg = _positive("compass_sigma_deg", compass_sigma_deg, allow_none=True)
        self.heading_change_sigma_deg = _positive("heading_change_sigma_deg", heading_change_sigma_deg,
                                                  allow_none=True)
        self.reset_distance_m = _positive("reset_distance_m", reset_distance_m)
        if robust is True:
            robust = "huber"
        if robust not in (False, None, "huber", "cauchy"):
            raise DataError(f"robust: expected True, False, 'huber' or 'cauchy', got {robust!r}")
        self.robust: str | None = robust or None
        self.frame = None if origin_latlon is None else LocalFrame(tuple(origin_latlon))  # type: ignore[arg-type]
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget everything: the next step is step 0 and starts a new track."""
        self._step = 0
        self._end_track()

    def _end_track(self) -> None:
        self._smoother = gtsam.BatchFixedLagSmoother(float(self.lag))
        self._last_key: int | None = None
        self._last_road_theta = 0.0

    # ---------------------------------------------------------------- factors
    def _robust(self, base: gtsam.noiseModel.Base) -> gtsam.noiseModel.Base:
        if self.robust == "huber":
            return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345), base)
        if self.robust == "cauchy":
            return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(1.0), base)
        return base

    def _odometry(self, d: float, turn: float, turn_sigma: float) -> tuple[gtsam.Pose2, gtsam.noiseModel.Base]:
        """The measured relative pose of a step of length ``d`` turning by ``turn`` (radians), and its noise."""
        half = 0.5 * turn
        chord = d * np.cos(half)  # a sharp turn anywhere along the step: forward reach is d cos(Δ/2)
        measured = gtsam.Pose2(chord * np.cos(half), chord * np.sin(half), turn)
        s = max(self.odometry_sigma_rel * d, self.odometry_sigma_min_m)
        lateral = np.hypot(s, d * abs(np.sin(half)) / np.sqrt(3.0))
        # the error's translation lives in the measured pose's frame, rotated by Δ from the first pose;
        # the chord's frame is at Δ/2, i.e. −Δ/2 from the measured one
        c, sn = np.cos(-half), np.sin(-half)
        rot = np.array([[c, -sn], [sn, c]])
        cov = np.zeros((3, 3))
        cov[:2, :2] = rot @ np.diag([s * s, lateral * lateral]) @ rot.T
        cov[2, 2] = turn_sigma * turn_sigma
        return measured, gtsam.noiseModel.Gaussian.Covariance(cov)

    def _road_position_noise(self, road_theta: float, along: float, across: float) -> gtsam.noiseModel.Base:
        c, s = np.cos(road_theta), np.sin(road_theta)
        rot = np.array([[c, -s], [s, c]])  # columns: along-road and left-of-road unit vectors
        cov = rot @ np.diag([along * along, across * across]) @ rot.T
        return self._robust(gtsam.noiseModel.Gaussian.Covariance(cov))

    # ------------------------------------------------------------------- step
    def add(self, step: StepInput) -> SmoothedStep:
        """Add one observation's mode and sensors; returns the smoothed current pose and the refined window."""
        xy = np.asarray(step.xy, dtype=np.float64)
        if xy.shape != (2,) or not np.all(np.isfinite(xy)):
            raise DataError(f"xy: expected 2 finite metres (east, north), got {step.xy!r}")
        road_deg = float(step.road_heading_deg)
        if not np.isfinite(road_deg):
            raise DataError(f"road_heading_deg: expected finite compass degrees, got {step.road_heading_deg}")
        along = _positive("along_sigma_m", step.along_sigma_m, allow_none=True) or self.along_road_sigma_m
        across = _positive("across_sigma_m", step.across_sigma_m, allow_none=True) or self.across_road_sigma_m
        compass = self._heading_measurement("compass", step.compass_deg, step.compass_sigma_deg,
                                            self.compass_sigma_deg)
        change = self._heading_measurement("heading_change", step.heading_change_deg,
                                           step.heading_change_sigma_deg, self.heading_change_sigma_deg)
        road_theta = float(compass_to_theta(road_deg))
        index = self._step
        self._step += 1
        if not step.dominant:
            self._end_track()
            return self._answer(index, "inactive", np.array([index]), xy[None], np.array([road_deg]))

        status: Status = "smoothing"
        between = None
        if self._last_key is None:
            status = "started"
        else:
            if step.odometry_m is None or not np.isfinite(step.odometry_m) or step.odometry_m < 0:
                raise DataError(f"odometry_m: expected a finite distance >= 0 after step 0 of a track, "
                                f"got {step.odometry_m}")
            if change is not None:
                turn, turn_sigma = -np.radians(change[0]), np.radians(change[1])  # compass sense → theta sense
            else:
                turn, turn_sigma = _wrap(road_theta - self._last_road_theta), np.radians(self.turn_sigma_deg)
            measured, noise = self._odometry(float(step.odometry_m), turn, turn_sigma)
            predicted = self._smoother.calculateEstimatePose2(self._last_key).compose(measured)
            if np.hypot(predicted.x() - xy[0], predicted.y() - xy[1]) > self.reset_distance_m:
                self._end_track()
                status = "reset"
            else:
                between = gtsam.BetweenFactorPose2(self._last_key, index, measured, noise)

        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PoseTranslationPrior2D(index, xy, self._road_position_noise(road_theta, along, across)))
        heading_noise = gtsam.noiseModel.Isotropic.Sigma(1, np.radians(self.road_heading_sigma_deg))
        graph.add(gtsam.PoseRotationPrior2D(index, gtsam.Rot2(road_theta), self._robust(heading_noise)))
        if compass is not None:
            graph.add(gtsam.PoseRotationPrior2D(index, gtsam.Rot2(float(compass_to_theta(compass[0]))),
                                                gtsam.noiseModel.Isotropic.Sigma(1, np.radians(compass[1]))))
        if between is not None:
            graph.add(between)
        initial = gtsam.Values()
        initial.insert(index, gtsam.Pose2(xy[0], xy[1], road_theta))
        self._smoother.update(graph, initial, {index: float(index)})
        self._last_key, self._last_road_theta = index, road_theta

        keys = np.array(sorted(self._smoother.timestamps().keys()), dtype=np.int64)
        poses = [self._smoother.calculateEstimatePose2(int(k)) for k in keys]
        window_xy = np.array([[p.x(), p.y()] for p in poses])
        window_heading = np.asarray(theta_to_compass(np.array([p.theta() for p in poses])))
        return self._answer(index, status, keys, window_xy, window_heading)

    def _heading_measurement(self, name: str, value: float | None, sigma: float | None,
                             default_sigma: float | None) -> tuple[float, float] | None:
        if value is None:
            return None
        if not np.isfinite(value):
            raise DataError(f"{name}_deg: expected finite degrees, got {value}")
        s = _positive(f"{name}_sigma_deg", sigma, allow_none=True) or default_sigma
        if s is None:
            raise DataError(f"{name}_sigma_deg: a {name.replace('_', ' ')} was given without its σ "
                            f"(set it on the step or on the smoother)")
        return float(value), float(s)

    def _answer(self, index: int, status: Status, keys: np.ndarray, window_xy: np.ndarray,
                window_heading: np.ndarray) -> SmoothedStep:
        latlon = window_latlon = None
        if self.frame is not None:
            window_latlon = self.frame.to_latlon(window_xy)
            latlon = window_latlon[-1]
        return SmoothedStep(step=index, xy=window_xy[-1].copy(), heading_deg=float(window_heading[-1]), status=status,
                            window_steps=keys, window_xy=window_xy, window_heading_deg=window_heading,
                            latlon=latlon, window_latlon=window_latlon)


def smooth_track(inputs: Iterable[StepInput], causal: bool = True, **smoother_options: object) -> np.ndarray:
    """Smooth a whole sequence; returns (L, 2) positions in the inputs' frame.

    Parameters
    ----------
    inputs
        One :class:`StepInput` per observation, in order.
    causal
        True: each step's position as the smoother gave it when that step
        arrived (what a live user sees; comparable with the filter's own
        estimate at that step). False: each step's last refinement, after up
        to ``lag`` later observations (a delayed, better estimate).
    **smoother_options
        Passed to :class:`FixedLagSmoother`.

    Examples
    --------
    A walk east whose modes are 6 m off along the road at every other step:

    >>> steps = [StepInput(xy=[12.0 * k + (6.0 if k % 2 else 0.0), 0.0], road_heading_deg=90.0,
    ...                    odometry_m=None if k == 0 else 12.0) for k in range(8)]
    >>> track = smooth_track(steps, causal=False, lag=5)
    >>> bool(abs(track[4, 0] - 48.0) < 3.0)
    True
    """
    smoother = FixedLagSmoother(**smoother_options)  # type: ignore[arg-type]
    out: list[np.ndarray] = []
    for step in inputs:
        res = smoother.add(step)
        out.append(res.xy)
        if not causal:
            for k, p in zip(res.window_steps, res.window_xy):
                out[int(k)] = p
    if not out:
        raise DataError("inputs: expected at least one step")
    return np.array(out)
