"""Trial scores (evaluation.dense.scores): within 5/10/25 m, along/across-road error, localisation distance, smoothed."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from evaluation.dense.scores import format_scores, score, score_estimates
from evaluation.dense.sequence import TrialSequence, along_across_m, travel_heading_deg
from maps.errors import DataError
from maps.geodesy import haversine_m

M_PER_DEG = 6_371_008.8 * np.pi / 180.0  # at the equator


def _track(east, north, lat0=0.0):
    """Lat/lon of points given in metres east/north of (lat0, 0) (small offsets near the equator)."""
    east, north = np.asarray(east, float), np.asarray(north, float)
    return np.column_stack([lat0 + north / M_PER_DEG, east / (M_PER_DEG * np.cos(np.radians(lat0)))])


def _sequence(truth, name, heading=None):
    n = len(truth)
    steps = haversine_m(truth[:-1], truth[1:])
    return TrialSequence(truth_latlon=truth, observations=[np.zeros((n, 4))], between=[steps],
                         travelled_m=np.concatenate([[0.0], np.cumsum(steps)]), name=name, truth_heading_deg=heading)


# route A walks east, route B north, 10 m between observations; offsets (east, north) of the estimate in metres
OFF_A = np.array([(20, 10), (8, 5), (4, 2), (0, 1), (2, 1), (-1, 0.5)], float)
OFF_B = np.array([(30, 0), (1, 2), (6, 0), (0.5, -3), (0.2, 0.1), (40, 0)], float)
X = 10.0 * np.arange(6)


@pytest.fixture
def two_routes():
    truth_a, truth_b = _track(X, 0 * X), _track(0 * X, X)
    est_a = _track(X + OFF_A[:, 0], OFF_A[:, 1])
    est_b = _track(OFF_B[:, 0], X + OFF_B[:, 1])
    return [_sequence(truth_a, "A"), _sequence(truth_b, "B")], np.stack([est_a, est_b])


def test_travel_heading():
    np.testing.assert_allclose(travel_heading_deg(_track(X, 0 * X)), 90.0, atol=1e-6)
    np.testing.assert_allclose(travel_heading_deg(_track(0 * X, -X)), 180.0, atol=1e-6)
    # central differences: an L corner is split at the corner
    corner = _track([0, 10, 20, 20, 20], [0, 0, 0, 10, 20])
    np.testing.assert_allclose(travel_heading_deg(corner), [90, 90, 45, 0, 0], atol=1e-6)
    # a stop at the start (repeated positions) takes the nearest displacement
    np.testing.assert_allclose(travel_heading_deg(_track([0, 0, 0, 10], [0, 0, 0, 0])), 90.0, atol=1e-6)
    assert np.isnan(travel_heading_deg(_track([5, 5], [1, 1]))).all()


def test_along_across_components():
    truth = _track([0.0], [0.0])
    est = _track([3.0], [4.0])
    a, c = along_across_m(est, truth, np.array([90.0]))  # heading east: north is to the left
    np.testing.assert_allclose([a[0], c[0]], [3.0, -4.0], atol=1e-6)
    a, c = along_across_m(est, truth, np.array([0.0]))  # heading north: east is to the right
    np.testing.assert_allclose([a[0], c[0]], [4.0, 3.0], atol=1e-6)
    a, c = along_across_m(est, truth, np.array([225.0]))  # south-west
    np.testing.assert_allclose([a[0], c[0]], [-7 / np.sqrt(2), 1 / np.sqrt(2)], atol=1e-6)


def test_hand_computed_scores(two_routes):
    seqs, est = two_routes
    s = score_estimates(est, seqs, hold=2)
    err_a, err_b = np.hypot(*OFF_A.T), np.hypot(*OFF_B.T)
    np.testing.assert_allclose(s.errors_m, [err_a, err_b], rtol=1e-5)
    np.testing.assert_allclose(s.along_m, [OFF_A[:, 0], OFF_B[:, 1]], atol=1e-5)
    np.testing.assert_allclose(s.across_m, [-OFF_A[:, 1], OFF_B[:, 0]], atol=1e-5)
    j = s.summary
    assert j["route_length"] == [1, 2, 3, 4, 5, 6]
    assert j["within_5m"] == [0.0, 0.5, 0.5, 1.0, 1.0, 0.5]
    assert j["within_10m"] == [0.0, 1.0, 1.0, 1.0, 1.0, 0.5]
    assert j["within_25m"] == [0.5, 1.0, 1.0, 1.0, 1.0, 0.5]
    np.testing.assert_allclose(j["median_along_road_m"], [10, 5, 2, 1.5, 1.05, 0.5], atol=1e-3)
    np.testing.assert_allclose(j["median_across_road_m"], [20, 3, 4, 0.75, 0.6, 20.25], atol=1e-3)
    # within 25 m: at L=1 only A (22.4 m), at L=6 only A
    assert j["median_along_road_near_m"][0] == pytest.approx(20.0, abs=1e-3)
    assert j["median_across_road_near_m"][5] == pytest.approx(0.5, abs=1e-3)
    at = j["at_route_length"]
    assert at["route_length"] == 6 and at["within_5m"] == 0.5 and at["near_share"] == 0.5
    assert at["median_signed_along_road_near_m"] == pytest.approx(-1.0, abs=1e-3)
    assert at["rms_across_road_near_m"] == pytest.approx(0.5, abs=1e-3)
    # hold 2: A is within 5 m from observation 3 on (20 m travelled); B never for 3 in a row
    d = j["distance_to_localise_m"]
    assert d == {"p50": pytest.approx(20.0, abs=0.01), "p80": None, "localised_share": 0.5}
    assert s.localised_at_m[1] == np.inf
    json.dumps(j, allow_nan=False)  # JSON-ready: no NaN, no numpy


def test_truth_heading_field_is_used(two_routes):
    seqs, est = two_routes
    flipped = [_sequence(seqs[0].truth_latlon, "A", heading=np.full(6, 270.0)), seqs[1]]
    s = score_estimates(est, flipped)
    np.testing.assert_allclose(s.along_m[0], -OFF_A[:, 0], atol=1e-5)
    np.testing.assert_allclose(s.across_m[0], OFF_A[:, 1], atol=1e-5)
    bad = [_sequence(seqs[0].truth_latlon, "A", heading=np.full(5, 90.0)), seqs[1]]
    with pytest.raises(DataError, match="truth_heading_deg"):
        score_estimates(est, bad)


def test_report_at_and_none_where_undefined(two_routes):
    seqs, est = two_routes
    far = est.copy()
    far[:, :, 0] += 1.0  # a degree of latitude off: no route near the truth
    j = score_estimates(far, seqs, report_at=3).summary
    assert j["at_route_length"]["route_length"] == 3
    assert j["median_along_road_near_m"] == [None] * 6
    assert j["at_route_length"]["rms_along_road_near_m"] is None
    assert j["distance_to_localise_m"] == {"p50": None, "p80": None, "localised_share": 0.0}
    json.dumps(j, allow_nan=False)


def test_score_wrapper_keeps_the_old_interface_and_adds_smoothed(two_routes):
    seqs, est = two_routes
    old = score([SimpleNamespace(estimate_latlon=e) for e in est], seqs)
    assert "smoothed" not in old
    for key in ("errors_m", "travelled_m", "localised_at_m"):
        assert isinstance(old.pop(key), np.ndarray)
    json.dumps(old, allow_nan=False)
    smoothed = est.copy()
    smoothed[0] = seqs[0].truth_latlon  # a perfect smoothed track on route A
    new = score([SimpleNamespace(estimate_latlon=e, smoothed_latlon=s) for e, s in zip(est, smoothed)], seqs)
    assert new["smoothed"]["within_5m"] == [0.5, 1.0, 0.5, 1.0, 1.0, 0.5]
    assert new["within_5m"] == old["within_5m"]
    mixed = [SimpleNamespace(estimate_latlon=est[0], smoothed_latlon=smoothed[0]),
             SimpleNamespace(estimate_latlon=est[1], smoothed_latlon=None)]
    with pytest.raises(DataError, match="smoothed"):
        score(mixed, seqs)
    lines = format_scores({k: v for k, v in new.items() if not isinstance(v, np.ndarray)}, steps=(3, 6))
    assert any(ln.startswith("  within 25 m") for ln in lines)
    assert any(ln.startswith("  smoothed: within 5 m (% of routes) at L=3: 50.0, 6: 50.0") for ln in lines)


def test_bad_estimates(two_routes):
    seqs, est = two_routes
    with pytest.raises(DataError, match="one track per route"):
        score_estimates(est[:1], seqs)
    nan = est.copy()
    nan[1, 3, 0] = np.nan
    with pytest.raises(DataError, match=r"estimates\[1\]: NaN .* step 3"):
        score_estimates(nan, seqs)
    with pytest.raises(DataError, match="estimates"):
        score_estimates([est[0], est[1][:4]], seqs)
    with pytest.raises(DataError, match="no route"):
        score([], [])


def test_plot_trial(tmp_path, two_routes):
    from evaluation.dense.plots import plot_trial

    seqs, est = two_routes
    runs = [SimpleNamespace(estimate_latlon=e, smoothed_latlon=e) for e in est]
    result = score(runs, seqs)
    errors, travelled = result.pop("errors_m"), result.pop("travelled_m")
    result.pop("localised_at_m")
    payload = {"dataset": "t", "method": "bayes", "spacing_m": 2.0, "turns": "lr", "n_routes": 2, **result}
    plot_trial(errors, travelled, payload, tmp_path / "t.png", smoothed_errors=errors * 0.5)
    assert (tmp_path / "t.png").stat().st_size > 10_000
    legacy = {k: payload[k] for k in ("dataset", "method", "spacing_m", "turns", "n_routes", "route_length",
                                      "within_5m")}
    plot_trial(errors, travelled, legacy, tmp_path / "legacy.png")
    assert (tmp_path / "legacy.png").exists()
