"""Degrees and metres, once for the whole project: distances, local metric frames, projections.

Every conversion between latitude/longitude and metres goes through this
module (one Earth radius, one metres-per-degree):

* :func:`haversine_m` — great-circle distance;
* :func:`local_xy` / :func:`latlon_from_xy` — an equirectangular frame at an
  origin, both ways (exact enough over a few kilometres), and
  :func:`east_north_m`, the offset between two positions in a frame at the
  first; :func:`degree_scale` — metres per degree of (lat, lon) at a latitude,
  for nearest-neighbour queries in degrees; :func:`margin_degrees` — a margin in
  metres as degrees of (lat, lon);
* :class:`LocalProjection` (transverse Mercator) and :func:`equidistant_xy`
  (azimuthal equidistant) — pyproj projections, for whole maps.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from maps.errors import DataError

EARTH_RADIUS_M = 6_371_008.8  # mean Earth radius (IUGG)
#: metres per degree of latitude (and of longitude at the equator) on the sphere of :data:`EARTH_RADIUS_M`
METRES_PER_DEGREE = float(np.radians(1.0) * EARTH_RADIUS_M)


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
    k = METRES_PER_DEGREE
    return np.stack([(ll[..., 1] - o[1]) * k * np.cos(np.radians(o[0])), (ll[..., 0] - o[0]) * k], axis=-1)


def latlon_from_xy(xy: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(…, 2) lat/lon of (…, 2) metres east/north of ``origin``: the inverse of :func:`local_xy`."""
    o = np.asarray(origin, dtype=np.float64)
    xy = np.asarray(xy, dtype=np.float64)
    lat = o[0] + xy[..., 1] / METRES_PER_DEGREE
    lon = o[1] + xy[..., 0] / (METRES_PER_DEGREE * np.cos(np.radians(o[0])))
    return np.stack([lat, lon], axis=-1)


def east_north_m(origin_latlon: np.ndarray, latlon: np.ndarray) -> np.ndarray:
    """(…, 2) metres east, north of ``latlon`` from ``origin_latlon``, pairwise (equirectangular at their mean
    latitude, longitudes the short way round): exact to well under 1 % for a few km."""
    o = np.asarray(origin_latlon, dtype=np.float64)
    p = np.asarray(latlon, dtype=np.float64)
    dlon = (p[..., 1] - o[..., 1] + 180.0) % 360.0 - 180.0
    east = dlon * METRES_PER_DEGREE * np.cos(np.radians(0.5 * (o[..., 0] + p[..., 0])))
    north = (p[..., 0] - o[..., 0]) * METRES_PER_DEGREE
    return np.stack([east, north], axis=-1)


def degree_scale(lat0: float) -> np.ndarray:
    """(2,) metres per degree of (latitude, longitude) at latitude ``lat0``: ``latlon * degree_scale(lat0)`` is a
    metric frame for nearest-neighbour queries over a city."""
    return np.array([METRES_PER_DEGREE, METRES_PER_DEGREE * np.cos(np.radians(lat0))])


def margin_degrees(margin_m: float, lat0: float) -> tuple[float, float]:
    """A margin of ``margin_m`` metres at latitude ``lat0`` as (degrees of latitude, degrees of longitude)."""
    dlat = margin_m / METRES_PER_DEGREE
    return dlat, dlat / max(float(np.cos(np.radians(lat0))), 1e-6)


def offset_latlon(latlon: np.ndarray, dxy: np.ndarray) -> np.ndarray:
    """The position ``dxy`` metres (east, north) from ``latlon`` (degrees); exact enough over a few metres."""
    return latlon_from_xy(np.asarray(dxy, dtype=np.float64), np.asarray(latlon, dtype=np.float64)[:2])


def on_globe(latlon: np.ndarray) -> np.ndarray:
    """(n,) whether each (latitude, longitude) row is a location: finite, in [-90, 90] × [-180, 180]."""
    a = np.asarray(latlon, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.isfinite(a).all(axis=1) & (np.abs(a[:, 0]) <= 90.0) & (np.abs(a[:, 1]) <= 180.0)


def check_latlon(latlon: Any, what: str, n: int | None = None) -> np.ndarray:
    """(n, 2) float64 latitude/longitude (NaN rows allowed: unknown); DataError naming ``what`` otherwise."""
    a = np.asarray(latlon, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or (n is not None and a.shape[0] != n):
        want = f"({n}, 2)" if n is not None else "(n, 2)"
        raise DataError(f"{what}: expected a {want} latitude/longitude array, got shape {a.shape}")
    if np.any(np.isfinite(a).all(axis=1) & ~on_globe(a)):
        raise DataError(f"{what}: latitude must lie in [-90, 90] and longitude in [-180, 180]")
    return a


@functools.lru_cache(maxsize=16)
def _transformer(crs: str, inverse: bool) -> Any:
    from pyproj import Transformer

    a, b = ("EPSG:4326", crs) if not inverse else (crs, "EPSG:4326")
    return Transformer.from_crs(a, b, always_xy=True)


@dataclass(frozen=True)
class LocalProjection:
    """Transverse Mercator centred at (``lat0``, ``lon0``): degrees ↔ metres (east, north)."""

    lat0: float
    lon0: float

    @property
    def crs(self) -> str:
        """The PROJ string of the metric frame."""
        return f"+proj=tmerc +lat_0={self.lat0:.7f} +lon_0={self.lon0:.7f} +k=1 +datum=WGS84 +units=m +no_defs"

    def _tf(self, inverse: bool) -> Any:
        return _transformer(self.crs, inverse)

    def to_xy(self, latlon: np.ndarray) -> np.ndarray:
        """(n, 2) latitude/longitude → (n, 2) metres."""
        latlon = np.asarray(latlon, dtype=np.float64).reshape(-1, 2)
        x, y = self._tf(False).transform(latlon[:, 1], latlon[:, 0])
        return np.column_stack([x, y])

    def to_latlon(self, xy: np.ndarray) -> np.ndarray:
        """(n, 2) metres → (n, 2) latitude/longitude."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        lon, lat = self._tf(True).transform(xy[:, 0], xy[:, 1])
        return np.column_stack([lat, lon])


def equidistant_xy(latlon: np.ndarray) -> np.ndarray:
    """(n, 2) metres of (n, 2) lat/lon in an azimuthal equidistant frame centred on their mean position."""
    ll = np.asarray(latlon, dtype=np.float64).reshape(-1, 2)
    lat0, lon0 = float(np.mean(ll[:, 0])), float(np.mean(ll[:, 1]))
    x, y = _transformer(f"+proj=aeqd +lat_0={lat0} +lon_0={lon0} +datum=WGS84 +units=m", False).transform(
        ll[:, 1], ll[:, 0])
    return np.column_stack([x, y])
