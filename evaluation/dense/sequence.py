"""One observed route of a dense-map trial, and the sensors simulated along its truth.

Images and map locations no longer correspond one to one: the user observes
at continuous positions 8–16 m apart, the map has a state every 1–2 m, the
filter moves by odometry (the measured distance between observations), and
each estimate is scored by its distance to the truth (≤ 5 m counts), as in
the thesis §6.3.3.

* :class:`TrialSequence` — one route: true lat/lon (and heading), what each
  observation model observed and what each transition model measured between
  observations;
* :func:`truth_graph` and :func:`simulate_sequence` — simulated sensors (a
  compass, a heading-change sensor, odometry) at the true poses, through the
  models' own ``simulate``;
* :func:`travel_heading_deg`, :func:`along_across_m` — the truth's direction of
  travel, and an error split along and across it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from evaluation.simulate import simulate_between, simulate_observations
from maps.errors import DataError
from maps.geodesy import east_north_m, local_xy
from maps.location_graph import LocationGraph
from observation_models.base import Moves


@dataclass(frozen=True)
class TrialSequence:
    """One observed route.

    Attributes
    ----------
    truth_latlon
        (L, 2) true positions (degrees).
    observations
        One array (L, ...) per observation model of the trial, in the models' order.
    between
        One array (L-1, ...) per transition model: what was measured between consecutive observations.
    travelled_m
        (L,) true distance travelled up to each observation (0 at the first).
    name
        Identifier (e.g. the test-route index).
    truth_heading_deg
        (L,) true compass heading of travel (e.g. the panoramas' yaw), or None:
        then :meth:`heading` estimates it from consecutive truth positions.
    """

    truth_latlon: np.ndarray
    observations: list[np.ndarray]
    between: list[np.ndarray]
    travelled_m: np.ndarray
    name: str = ""
    truth_heading_deg: np.ndarray | None = None

    @property
    def length(self) -> int:
        return int(self.truth_latlon.shape[0])

    def heading(self) -> np.ndarray:
        """(L,) the true heading of travel: ``truth_heading_deg``, or :func:`travel_heading_deg` of the truth."""
        if self.truth_heading_deg is None:
            return travel_heading_deg(self.truth_latlon)
        h = np.asarray(self.truth_heading_deg, dtype=np.float64)
        if h.shape != (len(self.truth_latlon),) or not np.all(np.isfinite(h)):
            raise DataError(f"route {self.name!r}: truth_heading_deg: expected {len(self.truth_latlon)} finite "
                            f"compass degrees, got shape {h.shape}")
        return h


def truth_graph(latlon: np.ndarray, heading: np.ndarray, like: LocationGraph | None = None,
                matched: np.ndarray | None = None) -> LocationGraph:
    """The true poses of a sequence as a location graph (a chain), so any model can simulate at the truth.

    Each observation is one state: its true position and heading. Map-derived
    attributes (BSD bits, raw measurements) are copied from the ``matched``
    states of ``like`` (the map state at the truth) where given, else zero.
    """
    from maps.location_graph import csr_from_lists

    n = latlon.shape[0]
    ip, ix = csr_from_lists([[i + 1] for i in range(n - 1)] + [[]])
    bsd = np.zeros((n, 4), dtype=np.uint8)
    raw: dict[str, np.ndarray] = {}
    if like is not None and matched is not None:
        ok = matched >= 0
        bsd[ok] = like.bsd[matched[ok]]
        for key, values in like.raw.items():
            col = np.full(n, np.nan)
            col[ok] = values[matched[ok]]
            raw[key] = col
    return LocationGraph(xy=local_xy(latlon), heading=np.asarray(heading, dtype=np.float64) % 360.0,
                         succ_indptr=ip, succ_indices=ix, bsd=bsd, latlon=latlon, raw=raw, name="truth")


def simulate_sequence(truth: LocationGraph, steps_m: np.ndarray, observation_models: Sequence[Any],
                      transition_models: Sequence[Any], rng: np.random.Generator) -> tuple[list[Any], list[Any]]:
    """What the models' sensors observe along a true sequence (a chain graph from :func:`truth_graph`).

    Observations are simulated at every true pose; transition measurements
    along every true move (from one pose to the next, length ``steps_m``).
    """
    n = truth.n_states
    states = np.arange(n)[None, :]
    obs = [o[0] for o in simulate_observations(observation_models, truth, states, rng)]
    moves = Moves(truth, np.arange(n - 1), np.arange(1, n), np.asarray(steps_m, dtype=np.float64))
    between = [b[0] for b in simulate_between(transition_models, moves, (1, n - 1), rng)]
    return obs, between


def travel_heading_deg(latlon: np.ndarray) -> np.ndarray:
    """(L,) compass heading of travel along a track of (L, 2) lat/lon.

    Central differences inside (from the previous to the next position),
    forward / backward at the ends; where that displacement is zero the
    nearest non-zero one is used. NaN for a track that never moves.
    """
    ll = np.asarray(latlon, dtype=np.float64)
    n = len(ll)
    if n < 2:
        return np.full(n, np.nan)
    nxt = np.minimum(np.arange(n) + 1, n - 1)
    prv = np.maximum(np.arange(n) - 1, 0)
    d = east_north_m(ll[prv], ll[nxt])
    moving = np.hypot(d[:, 0], d[:, 1]) > 1e-6
    if not moving.any():
        return np.full(n, np.nan)
    idx = np.flatnonzero(moving)
    nearest = idx[np.argmin(np.abs(np.arange(n)[:, None] - idx[None, :]), axis=1)]
    d = d[nearest]
    return np.degrees(np.arctan2(d[:, 0], d[:, 1])) % 360.0


def along_across_m(estimate_latlon: np.ndarray, truth_latlon: np.ndarray, truth_heading_deg: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Signed error components along the truth's direction of travel (+ ahead) and across it (+ to the right).

    The error vector is taken in a local east/north frame at the truth
    (equirectangular: exact to well under 1 % for errors below a few km), so
    ``hypot(along, across)`` matches :func:`maps.geodesy.haversine_m` closely.
    """
    d = east_north_m(truth_latlon, estimate_latlon)
    h = np.radians(np.asarray(truth_heading_deg, dtype=np.float64))
    return d[..., 0] * np.sin(h) + d[..., 1] * np.cos(h), d[..., 0] * np.cos(h) - d[..., 1] * np.sin(h)
