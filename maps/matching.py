"""Positions matched to map states: the nearest state heading the same way, within a distance and an angle.

A GPS fix (or a panorama) with a heading of travel is matched to the nearest
of its ``k`` nearest states whose heading differs by less than
``max_heading_deg`` and which lies within ``max_distance_m``; that state's BSD
is *the map's BSD at the fix* (the labels of ``mapfilter label-bsd``, the
oracle and calibration bits of the trial). Distances are taken in an
equirectangular frame at the map's mean latitude (exact to well under a
millimetre over the tens of metres that matter here).

How it fails: a fix farther than ``max_distance_m`` from every state heading
its way (off the mapped roads, on a road the map leaves out, or heading the
wrong way up a one-way street) has no match (``-1``); a fix between two
parallel roads closer together than its GPS error is matched to the nearer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maps.errors import DataError
from maps.geodesy import degree_scale
from maps.location_graph import LocationGraph



@dataclass(frozen=True)
class StateMatch:
    """Where each position met the map.

    Attributes
    ----------
    state
        (P,) the matched state (heading the position's way, within the limits), -1 where none.
    distance_m
        (P,) distance to the matched state (NaN where none).
    nearest_m
        (P,) distance to the nearest state of any heading (about the distance to the nearest road:
        states lie on the roads every ``spacing`` metres, so it is at most half a spacing more).
    heading_difference_deg
        (P,) |heading of the position − heading of the matched state| in [0, 180] (NaN where none).
    """

    state: np.ndarray
    distance_m: np.ndarray
    nearest_m: np.ndarray
    heading_difference_deg: np.ndarray

    @property
    def matched(self) -> np.ndarray:
        """(P,) bool: the positions with a match."""
        return self.state >= 0


def match_states(graph: LocationGraph, latlon: np.ndarray, heading_deg: np.ndarray, max_distance_m: float = 15.0,
                 max_heading_deg: float = 60.0, k: int = 32) -> StateMatch:
    """Match each position to the nearest of its ``k`` nearest states heading its way (module docstring).

    Parameters
    ----------
    graph
        A map with ``latlon``.
    latlon
        (P, 2) positions in degrees.
    heading_deg
        (P,) compass headings of travel in degrees.
    max_distance_m, max_heading_deg
        The limits of a match.
    k
        How many nearest states are looked at.

    Raises
    ------
    DataError
        If the graph has no lat/lon, or the inputs are misshaped or a position is not finite
        (a NaN heading matches nothing).
    """
    from scipy.spatial import cKDTree

    if graph.latlon is None:
        raise DataError(f"graph {graph.name!r}: no lat/lon, so positions cannot be matched to its states")
    ll = np.asarray(latlon, dtype=np.float64).reshape(-1, 2)
    heading = np.asarray(heading_deg, dtype=np.float64).reshape(-1)
    if heading.shape[0] != ll.shape[0] or not np.isfinite(ll).all():
        raise DataError(f"match_states: expected {ll.shape[0]} finite positions and as many headings, got shapes "
                        f"{ll.shape} and {heading.shape}")
    n = len(ll)
    if n == 0 or graph.n_states == 0:
        none = np.full(n, np.nan)
        return StateMatch(np.full(n, -1, dtype=np.int64), none, none.copy(), none.copy())
    lat0 = float(np.mean(graph.latlon[:, 0]))
    scale = degree_scale(lat0)
    kk = min(k, graph.n_states)
    dist, idx = cKDTree(graph.latlon * scale).query(ll * scale, k=kk)
    dist, idx = dist.reshape(n, kk), idx.reshape(n, kk)
    valid = idx < graph.n_states
    idx = np.where(valid, idx, 0)
    dh = np.abs((graph.heading[idx] - heading[:, None] + 180.0) % 360.0 - 180.0)
    ok = valid & (dh < max_heading_deg) & (dist <= max_distance_m)
    first = np.argmax(ok, axis=1)
    rows = np.arange(n)
    found = ok.any(axis=1)
    return StateMatch(state=np.where(found, idx[rows, first], -1).astype(np.int64),
                      distance_m=np.where(found, dist[rows, first], np.nan),
                      nearest_m=np.where(valid[:, 0], dist[:, 0], np.nan),
                      heading_difference_deg=np.where(found, dh[rows, first], np.nan))
