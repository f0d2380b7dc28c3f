"""Fixed-lag metric smoother (mapfilter.smoothing): gains on synthetic roads, heading sensors, resets, and a scipy oracle."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from evaluation.studies.smoother_lag import along_across, road_walk
from mapfilter.smoothing import (
    FixedLagSmoother,
    LocalFrame,
    StepInput,
    compass_to_theta,
    smooth_track,
    theta_to_compass,
)
from maps.errors import DataError


def _inputs(walk, **extra):
    return [StepInput(xy=walk.mode_xy[k], road_heading_deg=float(walk.mode_heading_deg[k]),
                      odometry_m=None if k == 0 else float(walk.odometry_m[k - 1]),
                      **{name: (v[k] if v is not None else None) for name, v in extra.items()})
            for k in range(len(walk.mode_xy))]


def _rms_along(shape, causal, n_walks=12, lag=10, seed=3):
    rng = np.random.default_rng(seed)
    raw, smooth = [], []
    for _ in range(n_walks):
        w = road_walk(shape, 40, rng, along_sigma_m=6.0, across_sigma_m=1.0)
        est = smooth_track(_inputs(w), causal=causal, lag=lag, along_road_sigma_m=6.0, across_road_sigma_m=1.0)
        raw.append(along_across(w.mode_xy, w.truth_xy, w.truth_heading_deg)[0])
        smooth.append(along_across(est, w.truth_xy, w.truth_heading_deg)[0])
    return float(np.sqrt(np.mean(np.square(raw)))), float(np.sqrt(np.mean(np.square(smooth))))


def test_heading_conventions():
    assert compass_to_theta(90.0) == pytest.approx(0.0)  # east
    assert compass_to_theta(0.0) == pytest.approx(np.pi / 2)  # north
    assert compass_to_theta(180.0) == pytest.approx(-np.pi / 2)  # south
    assert abs(compass_to_theta(270.0)) == pytest.approx(np.pi)  # west
    np.testing.assert_allclose(theta_to_compass(compass_to_theta(np.array([0.0, 45.0, 181.0, 359.0]))),
                               [0.0, 45.0, 181.0, 359.0], atol=1e-9)


@pytest.mark.parametrize("shape", ["straight", "L"])
def test_smoothed_track_is_closer_to_the_truth_than_the_modes(shape):
    raw, causal = _rms_along(shape, causal=True)
    _, delayed = _rms_along(shape, causal=False)
    assert raw > 5.0  # the simulated modes really are loose along the road
    assert causal < 0.6 * raw  # measured ≈ 0.48 (independent mode errors, 10 % odometry)
    assert delayed < 0.85 * causal  # later observations refine a step further


def test_across_road_error_stays_small_at_the_corner():
    rng = np.random.default_rng(5)
    worst, worst_raw = [], []
    for _ in range(8):
        w = road_walk("L", 40, rng)
        est = smooth_track(_inputs(w), causal=False, lag=10)
        worst.append(np.abs(along_across(est, w.truth_xy, w.truth_heading_deg)[1]).max())
        worst_raw.append(np.abs(along_across(w.mode_xy, w.truth_xy, w.truth_heading_deg)[1]).max())
    # a mode past the corner while the truth is before it is off the truth's road; the track must cut
    # that, not be thrown off by it (measured: median worst 1.8 m smoothed, 2.9 m raw)
    assert np.median(worst) < 0.75 * np.median(worst_raw)
    assert max(worst) < 3.0


def test_compass_fixes_a_wrong_road_heading():
    rng = np.random.default_rng(2)
    w = road_walk("straight", 30, rng)
    biased = [StepInput(xy=s.xy, road_heading_deg=s.road_heading_deg + 30.0, odometry_m=s.odometry_m)
              for s in _inputs(w)]
    compass = w.truth_heading_deg + 5.0 * rng.standard_normal(len(w.truth_heading_deg))
    with_compass = [StepInput(xy=s.xy, road_heading_deg=s.road_heading_deg, odometry_m=s.odometry_m,
                              compass_deg=float(c)) for s, c in zip(biased, compass)]

    def heading_error(inputs, **kw):
        sm = FixedLagSmoother(lag=5, **kw)
        h = np.array([sm.add(s).heading_deg for s in inputs])
        return np.abs((h - w.truth_heading_deg + 180.0) % 360.0 - 180.0)

    assert np.median(heading_error(biased)) > 20.0
    assert np.median(heading_error(with_compass, compass_sigma_deg=5.0)) < 6.0


def test_heading_change_sensor_carries_the_turn():
    """A measured heading change (compass sense, clockwise positive) turns the odometry factor: on a
    curve bending right 10° per step, fed a wrong straight-road heading, the smoothed headings follow
    the measured turns."""
    n, turn = 12, 10.0
    heading = turn * np.arange(n)  # truth: compass heading at each pose
    chord_dir = np.radians(heading[:-1] + turn / 2)
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(10.0 * np.column_stack([np.sin(chord_dir), np.cos(chord_dir)]),
                                                 axis=0)])
    d = 10.0 / np.cos(np.radians(turn / 2))

    def final_heading_error(change):
        sm = FixedLagSmoother(lag=20, road_heading_sigma_deg=90.0, robust=False, heading_change_sigma_deg=1.0)
        for k in range(n):
            res = sm.add(StepInput(xy=xy[k], road_heading_deg=0.0, odometry_m=None if k == 0 else d,
                                   heading_change_deg=None if k == 0 or change is None else change))
        return np.abs((res.window_heading_deg - heading + 180.0) % 360.0 - 180.0)

    assert final_heading_error(turn).max() < 1.0
    assert final_heading_error(None).max() > 3 * final_heading_error(turn).max()
    with pytest.raises(DataError, match="heading_change_sigma_deg"):
        FixedLagSmoother().add(StepInput(xy=[0, 0], road_heading_deg=0.0, heading_change_deg=5.0))


def test_a_mode_jump_restarts_the_track():
    rng = np.random.default_rng(4)
    a = road_walk("straight", 20, rng)
    sm = FixedLagSmoother(lag=10)
    out = [sm.add(s) for s in _inputs(a)]
    assert out[0].status == "started" and all(o.status == "smoothing" for o in out[1:])
    far = a.mode_xy[-1] + np.array([0.0, 300.0])  # the filter re-localised on another street
    r = sm.add(StepInput(xy=far, road_heading_deg=90.0, odometry_m=12.0))
    assert r.status == "reset"
    np.testing.assert_array_equal(r.window_steps, [20])
    assert np.linalg.norm(r.xy - far) < 1e-6  # nothing of the old track drags the new one
    nxt = sm.add(StepInput(xy=far + [12.0, 0.0], road_heading_deg=90.0, odometry_m=12.0))
    assert nxt.status == "smoothing" and list(nxt.window_steps) == [20, 21]


def test_no_dominant_mode_returns_the_raw_mode_and_ends_the_track():
    sm = FixedLagSmoother(lag=3)
    sm.add(StepInput(xy=[0, 0], road_heading_deg=90.0))
    r = sm.add(StepInput(xy=[50.0, 7.0], road_heading_deg=10.0, odometry_m=10.0, dominant=False))
    assert r.status == "inactive" and not r.active
    np.testing.assert_array_equal(r.xy, [50.0, 7.0])
    assert r.heading_deg == 10.0
    again = sm.add(StepInput(xy=[60.0, 7.0], road_heading_deg=10.0, odometry_m=10.0))
    assert again.status == "started" and again.step == 2


def test_robust_prior_resists_one_wrong_mode():
    n, k_bad = 15, 10
    truth = np.column_stack([12.0 * np.arange(n), np.zeros(n)])
    modes = truth.copy()
    modes[k_bad, 1] += 20.0  # one mode on a parallel street 20 m away

    def deviation(robust, causal):
        inputs = [StepInput(xy=modes[k], road_heading_deg=90.0, odometry_m=None if k == 0 else 12.0)
                  for k in range(n)]
        est = smooth_track(inputs, causal=causal, lag=5, robust=robust, across_road_sigma_m=1.5)
        return float(np.linalg.norm(est[k_bad] - truth[k_bad]))

    # measured: plain 15.9 / 12.7 m, Huber 12.0 / 4.7 m, Cauchy 0.6 / 0.3 m (as it arrives / last refinement)
    assert deviation(False, True) > 12.0
    assert deviation("cauchy", True) < 0.1 * deviation(False, True)
    assert deviation("huber", False) < 0.5 * deviation(False, False)


# ------------------------------------------------------------------ oracle
def _logmap(x, y, th):
    """SE(2) logarithm (textbook form: translation V(θ)^-1 t)."""
    if abs(th) < 1e-10:
        return np.array([x, y, th])
    a, b = np.sin(th) / th, (1 - np.cos(th)) / th
    v = np.array([[a, -b], [b, a]])
    return np.concatenate([np.linalg.solve(v, [x, y]), [th]])


def _between(p, q):
    """p^-1 q for poses (x, y, θ)."""
    c, s = np.cos(p[2]), np.sin(p[2])
    d = np.array([q[0] - p[0], q[1] - p[1]])
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], q[2] - p[2]])


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _sqrt_info(cov):
    return np.linalg.cholesky(np.linalg.inv(cov)).T


def _rot(a):
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def test_gtsam_equals_scipy_least_squares_of_the_documented_factors():
    """Oracle: the documented model written out by hand, solved by scipy, equals the gtsam window."""
    modes = np.array([[0.0, 0.0], [11.0, 1.0], [19.0, 6.0], [24.0, 15.0]])
    road = np.array([90.0, 80.0, 45.0, 20.0])  # compass; the road bends left
    odo = [None, 10.0, 9.0, 11.5]
    compass = [None, 70.0, None, 25.0]
    change = [None, None, -30.0, None]  # heading change, compass sense (−30 = 30° left)
    opts = dict(lag=10, odometry_sigma_rel=0.1, odometry_sigma_min_m=1.0, along_road_sigma_m=5.0,
                across_road_sigma_m=1.5, road_heading_sigma_deg=15.0, turn_sigma_deg=45.0, compass_sigma_deg=8.0,
                heading_change_sigma_deg=4.0, robust=False)
    sm = FixedLagSmoother(**opts)
    for k in range(4):
        res = sm.add(StepInput(xy=modes[k], road_heading_deg=road[k], odometry_m=odo[k], compass_deg=compass[k],
                               heading_change_deg=change[k]))
    theta_road = np.radians(90.0 - road)

    def residuals(v):
        poses = v.reshape(4, 3)
        r = []
        for k in range(4):
            w = np.diag([1 / 5.0, 1 / 1.5]) @ _rot(theta_road[k]).T
            r.extend(w @ (poses[k, :2] - modes[k]))
            r.append(_wrap(poses[k, 2] - theta_road[k]) / np.radians(15.0))
            if compass[k] is not None:
                r.append(_wrap(poses[k, 2] - np.radians(90.0 - compass[k])) / np.radians(8.0))
            if k:
                d = odo[k]
                if change[k] is not None:
                    turn, s_turn = -np.radians(change[k]), np.radians(4.0)
                else:
                    turn, s_turn = _wrap(theta_road[k] - theta_road[k - 1]), np.radians(45.0)
                chord = d * np.cos(turn / 2)
                meas = np.array([chord * np.cos(turn / 2), chord * np.sin(turn / 2), turn])
                s = max(0.1 * d, 1.0)
                lat = np.hypot(s, d * abs(np.sin(turn / 2)) / np.sqrt(3))
                cov = np.zeros((3, 3))
                cov[:2, :2] = _rot(-turn / 2) @ np.diag([s * s, lat * lat]) @ _rot(-turn / 2).T
                cov[2, 2] = s_turn ** 2
                e = _between(meas, _between(poses[k - 1], poses[k]))
                e = _logmap(e[0], e[1], _wrap(e[2]))
                r.extend(_sqrt_info(cov) @ e)
        return np.array(r)

    x0 = np.column_stack([modes, theta_road]).ravel()
    sol = least_squares(residuals, x0, xtol=1e-12, ftol=1e-12, gtol=1e-12).x.reshape(4, 3)
    np.testing.assert_array_equal(res.window_steps, [0, 1, 2, 3])
    np.testing.assert_allclose(res.window_xy, sol[:, :2], atol=1e-4)
    np.testing.assert_allclose(_wrap(compass_to_theta(res.window_heading_deg) - sol[:, 2]), 0.0, atol=1e-5)


def test_marginalising_smoother_keeps_the_current_pose_of_the_full_batch():
    rng = np.random.default_rng(8)
    w = road_walk("L", 25, rng)
    inputs = _inputs(w)
    short = smooth_track(inputs, causal=True, lag=2, robust=False)
    full = FixedLagSmoother(lag=100, robust=False)
    for s in inputs:
        last = full.add(s)
    assert np.linalg.norm(short[-1] - last.xy) < 0.05


# --------------------------------------------------------------- frame, bad input
def test_local_frame_round_trip_and_accuracy():
    from maps.geodesy import haversine_m

    frame = LocalFrame((40.71, -74.01))
    xy = np.array([[0.0, 0.0], [1500.0, -800.0], [-2000.0, 2000.0]])
    ll = frame.to_latlon(xy)
    np.testing.assert_allclose(frame.to_xy(ll), xy, atol=1e-6)
    # distance from the origin within 0.05 % of the great circle inside 3 km
    np.testing.assert_allclose(haversine_m(ll[0], ll[1:]), np.linalg.norm(xy[1:], axis=1), rtol=5e-4)
    sm = FixedLagSmoother(origin_latlon=(40.71, -74.01))
    r = sm.add(StepInput(xy=[100.0, 50.0], road_heading_deg=90.0))
    np.testing.assert_allclose(frame.to_xy(r.latlon), r.xy, atol=1e-6)


@pytest.mark.parametrize("kwargs, match", [
    (dict(lag=0), "lag"), (dict(lag=2.5), "lag"), (dict(along_road_sigma_m=0.0), "along_road_sigma_m"),
    (dict(across_road_sigma_m=float("nan")), "across_road_sigma_m"), (dict(robust="tukey"), "robust"),
    (dict(compass_sigma_deg=-1.0), "compass_sigma_deg"), (dict(origin_latlon=(95.0, 0.0)), "origin_latlon"),
])
def test_bad_options(kwargs, match):
    with pytest.raises(DataError, match=match):
        FixedLagSmoother(**kwargs)


def test_bad_steps():
    sm = FixedLagSmoother()
    with pytest.raises(DataError, match="xy"):
        sm.add(StepInput(xy=[np.nan, 0.0], road_heading_deg=0.0))
    with pytest.raises(DataError, match="compass_sigma_deg"):
        sm.add(StepInput(xy=[0.0, 0.0], road_heading_deg=0.0, compass_deg=10.0))
    sm.add(StepInput(xy=[0.0, 0.0], road_heading_deg=0.0))
    with pytest.raises(DataError, match="odometry_m"):
        sm.add(StepInput(xy=[0.0, 10.0], road_heading_deg=0.0, odometry_m=-1.0))
    with pytest.raises(DataError, match="inputs"):
        smooth_track([])


def test_lag_study_runs_and_delayed_refinement_helps(tmp_path):
    from evaluation.studies.smoother_lag import main

    assert main(["--walks", "3", "--steps", "20", "--json", str(tmp_path / "s.json"), "--quiet"]) == 0
    import json

    result = json.loads((tmp_path / "s.json").read_text())
    for case in result["cases"]:
        assert case["delayed"][-1]["rms_along_m"] <= case["causal"][-1]["rms_along_m"]
        if case["rho"] == 0.0:  # independent mode errors: a clear gain; correlated ones: little (see the study)
            assert case["causal"][-1]["rms_along_m"] < 0.7 * case["raw"]["rms_along_m"]


def test_filter_fed_study_runs(tmp_path):
    from evaluation.studies.smoother_on_filter import main

    assert main(["--routes", "2", "--accuracy", "0.9", "--json", str(tmp_path / "f.json")]) == 0
    assert (tmp_path / "f.json").stat().st_size > 0
