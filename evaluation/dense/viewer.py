"""The trial viewer: one self-contained offline HTML page per localised route.

:func:`write_trial_html` writes a single file with its data, script and style
inline: no tile server, no CDN, nothing fetched. The map is drawn from our
own roads and buildings (:class:`maps.basemap.Basemap`) on a canvas with an
equirectangular lon/lat → screen projection; a slider (or the arrow keys, or
play) runs over the observations and shows, at each step, the posterior as a
heat layer, the estimate, the truth and the smoothed estimate with their
tracks so far, the error now and so far (median, share within 5 m, a small
chart), and the four observed bits beside the map's bits at the estimate.

The input is plain arrays in a :class:`TrialView`; the posterior's top states (:meth:`mapfilter.belief.Belief.top_k`)
turns a full posterior over the map's states into the capped point list.

Size: coordinates are stored as integer micro-degrees from an origin (about
0.1 m), at most ``max_posterior`` points per step (default 300, the heaviest),
the base map cropped to the route and its posterior plus ``crop_margin_m``
and simplified to ``simplify_m`` metres. The posterior dominates a long run
(about 4 kB per step: a 10,000-step run makes a 42 MB page, ``python -m
evaluation.benchmarks.viewer_thinning``), so
``max_steps`` thins the page to that many evenly spaced observations
(:func:`thinned`; the first and the last always kept, the slider names each
shown step by its observation number).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from evaluation.dense._viewer_page import PAGE
from maps.atomic import atomic_open
from maps.basemap import Basemap
from maps.errors import DataError
from maps.geodesy import METRES_PER_DEGREE, check_latlon, margin_degrees

_Q = 1e-6  # degrees per stored unit


@dataclass(frozen=True, eq=False)
class TrialView:
    """What the viewer shows for one route of L observations.

    Attributes
    ----------
    estimate_latlon
        (L, 2) estimated position after each observation (NaN rows: none yet).
    posterior_latlon, posterior_weight
        Optional, L entries each: (K_i, 2) positions and (K_i,) probabilities
        of the posterior's heaviest states after observation i (e.g. from
        the posterior's top states (:meth:`mapfilter.belief.Belief.top_k`)). Weights need not sum to 1 (the top K of a
        posterior hold less); the page shows the mass they hold.
    map_bits
        Optional (L, 4) map BSD bits at the estimate, order [front junction, right gap, back junction, left gap].
    observed_bits
        Optional (L, 4) observed bits, same order.
    truth_latlon, smoothed_latlon
        Optional (L, 2) true and smoothed positions (NaN rows: unknown).
    error_m, smoothed_error_m
        Optional (L,) distance of the estimate (the smoothed estimate) to the truth.
    heading_deg
        Optional (L,) heading of the estimated state (compass degrees), drawn as an arrow.
    time_s
        Optional (L,) time of each observation.
    title
        Page title (e.g. the route name).
    info
        Short key → value lines shown under the title (method, observations, calibration …).
    observation_index, n_observations
        For a thinned view (:func:`thinned`): the 0-based observation each step shows, and how many the run had.
    """

    estimate_latlon: np.ndarray
    posterior_latlon: Sequence[np.ndarray] | None = None
    posterior_weight: Sequence[np.ndarray] | None = None
    map_bits: np.ndarray | None = None
    observed_bits: np.ndarray | None = None
    truth_latlon: np.ndarray | None = None
    smoothed_latlon: np.ndarray | None = None
    error_m: np.ndarray | None = None
    smoothed_error_m: np.ndarray | None = None
    heading_deg: np.ndarray | None = None
    time_s: np.ndarray | None = None
    title: str = "trial"
    info: Mapping[str, Any] = field(default_factory=dict)
    observation_index: np.ndarray | None = None
    n_observations: int | None = None

    @property
    def n_steps(self) -> int:
        """Number of observations L."""
        return int(np.asarray(self.estimate_latlon).shape[0])

    def validate(self) -> None:
        """Check every array's shape and range.

        Raises
        ------
        DataError
            Naming the first misshaped field.
        """
        n = _latlon(self.estimate_latlon, "estimate_latlon").shape[0]
        if n == 0:
            raise DataError("TrialView.estimate_latlon: expected at least one step, got 0")
        for name in ("truth_latlon", "smoothed_latlon"):
            if getattr(self, name) is not None:
                _latlon(getattr(self, name), name, n)
        for name in ("map_bits", "observed_bits"):
            value = getattr(self, name)
            if value is not None:
                bits = np.asarray(value)
                if bits.shape != (n, 4) or not np.all((bits == 0) | (bits == 1)):
                    raise DataError(f"TrialView.{name}: expected ({n}, 4) bits 0/1, got shape {bits.shape}")
        for name in ("error_m", "smoothed_error_m", "heading_deg", "time_s"):
            value = getattr(self, name)
            if value is not None and np.asarray(value, dtype=np.float64).shape != (n,):
                raise DataError(f"TrialView.{name}: expected {n} values, got shape {np.asarray(value).shape}")
        if (self.posterior_latlon is None) != (self.posterior_weight is None):
            raise DataError("TrialView: give posterior_latlon and posterior_weight together")
        if self.posterior_latlon is not None:
            assert self.posterior_weight is not None
            if len(self.posterior_latlon) != n or len(self.posterior_weight) != n:
                raise DataError(f"TrialView.posterior_latlon/_weight: expected {n} steps, got "
                                f"{len(self.posterior_latlon)} and {len(self.posterior_weight)}")
            for i, (ll, w) in enumerate(zip(self.posterior_latlon, self.posterior_weight)):
                ll = _latlon(ll, f"posterior_latlon[{i}]")
                w = np.asarray(w, dtype=np.float64)
                if w.shape != (ll.shape[0],):
                    raise DataError(f"TrialView.posterior_weight[{i}]: expected {ll.shape[0]} weights, got {w.shape}")
                if np.any(w[np.isfinite(w)] < 0):
                    raise DataError(f"TrialView.posterior_weight[{i}]: expected non-negative probabilities")


def _latlon(value: Any, name: str, n: int | None = None) -> np.ndarray:
    return check_latlon(value, f"TrialView.{name}", n)


_PER_STEP = ("estimate_latlon", "map_bits", "observed_bits", "truth_latlon", "smoothed_latlon", "error_m",
             "smoothed_error_m", "heading_deg", "time_s")


def thinned(view: TrialView, max_steps: int) -> TrialView:
    """The view with at most ``max_steps`` evenly spaced observations (the first and the last kept).

    Every per-step field is taken at the kept steps, so the tracks, errors
    and posterior stay aligned; the view records which observations it shows.
    """
    if max_steps < 1:
        raise DataError(f"max_steps {max_steps}: expected at least 1 step")
    n = view.n_steps
    if n <= max_steps:
        return view
    keep = np.unique(np.round(np.linspace(0, n - 1, max_steps)).astype(np.int64))
    changes: dict[str, Any] = {name: None if getattr(view, name) is None else np.asarray(getattr(view, name))[keep]
                               for name in _PER_STEP}
    for name in ("posterior_latlon", "posterior_weight"):
        value = getattr(view, name)
        changes[name] = None if value is None else [value[int(i)] for i in keep]
    shown = keep if view.observation_index is None else np.asarray(view.observation_index)[keep]
    return dataclasses.replace(view, **changes, observation_index=shown,
                               n_observations=view.n_observations or n)

# ------------------------------------------------------------------------- encoding
def _quantise(latlon: np.ndarray, origin: np.ndarray) -> list[int | None]:
    """(P, 2) lat/lon → flat [x0, y0, x1, y1, …] integer micro-degrees (lon, lat) from ``origin``; None for NaN."""
    q = np.round((np.asarray(latlon, dtype=np.float64)[:, ::-1] - origin[::-1]) / _Q).ravel()
    ok = np.isfinite(q)
    out: list[int | None] = np.where(ok, q, 0).astype(np.int64).tolist()
    for i in np.flatnonzero(~ok).tolist():
        out[i] = None
    return out


def _numbers(values: Any, digits: int) -> list[float | None] | None:
    if values is None:
        return None
    a = np.asarray(values, dtype=np.float64)
    return [round(float(v), digits) if np.isfinite(v) else None for v in a]


def _bits(values: Any) -> list[str] | None:
    if values is None:
        return None
    return ["".join(str(int(b)) for b in row) for row in np.asarray(values).tolist()]


def _points_of(view: TrialView) -> np.ndarray:
    parts = [np.asarray(view.estimate_latlon, dtype=np.float64)]
    for extra in (view.truth_latlon, view.smoothed_latlon):
        if extra is not None:
            parts.append(np.asarray(extra, dtype=np.float64))
    if view.posterior_latlon is not None:
        parts += [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in view.posterior_latlon]
    pts = np.concatenate(parts)
    return pts[np.isfinite(pts).all(axis=1)]


def _box(points: np.ndarray, margin_m: float) -> tuple[float, float, float, float]:
    dlat, dlon = margin_degrees(margin_m, float(np.mean(points[:, 0])))
    return (float(points[:, 1].min() - dlon), float(points[:, 0].min() - dlat),
            float(points[:, 1].max() + dlon), float(points[:, 0].max() + dlat))


def page_data(view: TrialView, basemap: Basemap | None, max_posterior: int = 300, crop_margin_m: float = 150.0,
              simplify_m: float = 1.0) -> dict[str, Any]:
    """The JSON the page embeds (see the module docstring for what is capped and how)."""
    view.validate()
    if max_posterior < 1:
        raise DataError(f"max_posterior {max_posterior}: expected at least 1 point per step")
    pts = _points_of(view)
    if len(pts) == 0:
        raise DataError("TrialView: no finite position to show (estimate, truth and posterior are all NaN)")
    origin = np.array([float(np.mean(pts[:, 0])), float(np.mean(pts[:, 1]))])
    box = _box(pts, crop_margin_m)
    base = (basemap or Basemap()).cropped(box).simplified(simplify_m)
    posterior: list[list[int]] | None = None
    mass: list[float] | None = None
    if view.posterior_latlon is not None and view.posterior_weight is not None:
        posterior, mass = [], []
        for ll, w in zip(view.posterior_latlon, view.posterior_weight):
            ll = np.asarray(ll, dtype=np.float64).reshape(-1, 2)
            w = np.asarray(w, dtype=np.float64)
            ok = np.isfinite(w) & np.isfinite(ll).all(axis=1) & (w > 0)
            ll, w = ll[ok], w[ok]
            order = np.argsort(-w, kind="stable")[:max_posterior]
            ll, w = ll[order], w[order]
            mass.append(round(float(w.sum()), 6))
            rel = np.round(1000.0 * w / w.max()) if len(w) else np.zeros(0)
            xy = np.round((ll[:, ::-1] - origin[::-1]) / _Q)
            posterior.append(np.column_stack([xy, rel]).astype(np.int64).ravel().tolist())  # x, y, weight ‰ of max
    return {
        "title": view.title,
        "info": {str(k): str(v) for k, v in view.info.items()},
        "origin": [round(float(origin[0]), 7), round(float(origin[1]), 7)],
        "q": _Q,
        "m_per_deg": round(METRES_PER_DEGREE, 3),  # the page's scale bar and distances: maps.geodesy's
        "n": view.n_steps,
        "roads": [_quantise(r, origin) for r in base.roads],
        "roads_from": base.roads_from,
        "buildings": [_quantise(b, origin) for b in base.buildings],
        "estimate": _quantise(view.estimate_latlon, origin),
        "truth": None if view.truth_latlon is None else _quantise(view.truth_latlon, origin),
        "smoothed": None if view.smoothed_latlon is None else _quantise(view.smoothed_latlon, origin),
        "error": _numbers(view.error_m, 2),
        "smoothed_error": _numbers(view.smoothed_error_m, 2),
        "heading": _numbers(view.heading_deg, 1),
        "time": _numbers(view.time_s, 2),
        "observed_bits": _bits(view.observed_bits),
        "map_bits": _bits(view.map_bits),
        "posterior": posterior,
        "posterior_mass": mass,
        "observations": None if view.observation_index is None else
        [int(i) + 1 for i in np.asarray(view.observation_index)],
        "n_observations": view.n_observations or view.n_steps,
    }


def render_trial_html(view: TrialView, basemap: Basemap | None = None, **options: Any) -> str:
    """The page as text (see :func:`write_trial_html`)."""
    data = json.dumps(page_data(view, basemap, **options), separators=(",", ":"), allow_nan=False)
    data = data.replace("</", "<\\/")  # the data sits in a <script> element: it must not close it
    title = (view.title or "trial").replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    return PAGE.replace("__TITLE__", title).replace("__DATA__", data)


def write_trial_html(target: str | os.PathLike[str], view: TrialView, basemap: Basemap | None = None,
                     max_posterior: int = 300, crop_margin_m: float = 150.0, simplify_m: float = 1.0,
                     max_steps: int | None = None) -> int:
    """Write the viewer page of one route, atomically; returns its size in bytes.

    Parameters
    ----------
    target
        The ``.html`` file.
    view
        The route (see :class:`TrialView`).
    basemap
        Roads and buildings in lat/lon (:meth:`Basemap.from_osm`, or
        :meth:`Basemap.from_graph` for a bare map); None draws no map.
    max_posterior
        Posterior points kept per step (the heaviest).
    crop_margin_m
        Map features farther than this from every shown point are left out.
    simplify_m
        Road and building outlines are simplified to this tolerance (0: not at all).
    max_steps
        Show at most this many evenly spaced observations (:func:`thinned`); None: every one.

    Raises
    ------
    DataError
        On a misshaped view (naming the field) or bad options.
    """
    if max_steps is not None:
        view = thinned(view, max_steps)
    page = render_trial_html(view, basemap, max_posterior=max_posterior, crop_margin_m=crop_margin_m,
                             simplify_m=simplify_m)
    with atomic_open(target) as fh:
        fh.write(page)
    return len(page.encode("utf-8"))
