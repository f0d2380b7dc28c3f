"""Distances and local metric coordinates on the sphere (one Earth radius for the whole project)."""

from __future__ import annotations

from typing import Any

import numpy as np

from maps.errors import DataError

EARTH_RADIUS_M = 6_371_008.8  # mean Earth radius (IUGG)


def haversine_m(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Great-circle distance in metres between (…, 2) latitude/longitude arrays in degrees."""
    a = np.radians(np.asarray(a, dtype=np.float64))
    b = np.radians(np.asarray(b, dtype=np.float64))
    dlat = b[..., 0] - a[..., 0]
    dlon = b[..., 1] - a[..., 1]
    h = np.sin(dlat / 2) ** 2 + np.cos(a[..., 0]) * np.cos(b[..., 0]) * np.sin(dlon / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(h, 0.0, 1.0)))


def local_xy(latlon: np.ndarray, origin: np.ndarray | None = None) -> np.ndarray:
    """(…, 2) metres east/north of ``origin`` (default: the mean position), equirectangular.

    Exact enough over a few kilometres (the error grows with the square of the
    distance: about 1 m at 10 km); use a projection (:mod:`maps.osm`) for more.
    """
    ll = np.asarray(latlon, dtype=np.float64)
    o = np.nanmean(ll.reshape(-1, 2), axis=0) if origin is None else np.asarray(origin, dtype=np.float64)
    k = np.radians(1.0) * EARTH_RADIUS_M
    return np.stack([(ll[..., 1] - o[1]) * k * np.cos(np.radians(o[0])), (ll[..., 0] - o[0]) * k], axis=-1)


def offset_latlon(latlon: np.ndarray, dxy: np.ndarray) -> np.ndarray:
    """The position ``dxy`` metres (east, north) from ``latlon`` (degrees); exact enough over a few metres."""
    lat, lon = float(latlon[0]), float(latlon[1])
    return np.array([lat + np.degrees(dxy[1] / EARTH_RADIUS_M),
                     lon + np.degrees(dxy[0] / (EARTH_RADIUS_M * np.cos(np.radians(lat))))])


def check_latlon(latlon: Any, what: str, n: int | None = None) -> np.ndarray:
    """(n, 2) float64 latitude/longitude (NaN rows allowed: unknown); DataError naming ``what`` otherwise."""
    a = np.asarray(latlon, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or (n is not None and a.shape[0] != n):
        want = f"({n}, 2)" if n is not None else "(n, 2)"
        raise DataError(f"{what}: expected a {want} latitude/longitude array, got shape {a.shape}")
    ok = np.isfinite(a).all(axis=1)
    if np.any(np.abs(a[ok, 0]) > 90) or np.any(np.abs(a[ok, 1]) > 180):
        raise DataError(f"{what}: latitude must lie in [-90, 90] and longitude in [-180, 180]")
    return a
