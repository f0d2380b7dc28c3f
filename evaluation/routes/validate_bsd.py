"""Our BSD from an OSM extract versus the published StreetLearn map BSDs at the same places and headings."""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from maps.bsd import compute_bsd
from maps.errors import DataError
from maps.location_graph import BSD_BIT_NAMES
from maps.osm import OsmMap, read_osm
from maps.streetlearn import StreetLearnArea

_DIST_KEYS = (("dist_front_junction_m", 0), ("dist_back_junction_m", 2))


def bit_confusion(ours: np.ndarray, published: np.ndarray) -> list[dict[str, int]]:
    """Per bit the counts ``{"tp", "fp", "fn", "tn"}`` with the published bits as the truth."""
    out = []
    for b in range(ours.shape[1]):
        o, p = ours[:, b].astype(bool), published[:, b].astype(bool)
        out.append({"tp": int(np.sum(o & p)), "fp": int(np.sum(o & ~p)), "fn": int(np.sum(~o & p)),
                    "tn": int(np.sum(~o & ~p))})
    return out


def junction_distance_errors(ours: dict[str, np.ndarray], published: dict[str, np.ndarray], radius: float
                             ) -> dict[str, Any]:
    """Absolute error of our junction distances against the published ``dist_f`` / ``dist_b``.

    Compared where both report a junction within ``radius`` in that quadrant
    (the published distances exist only up to their 35 m search circle).
    """
    errs, per = [], {}
    for key, _ in _DIST_KEYS:
        o, p = np.asarray(ours[key]), np.asarray(published.get(key, np.full_like(ours[key], np.nan)))
        both = np.isfinite(o) & np.isfinite(p) & (o <= radius) & (p <= radius)
        e = np.abs(o[both] - p[both])
        errs.append(e)
        per[key] = {"n": int(both.sum()), "mae_m": float(e.mean()) if e.size else float("nan"),
                    "median_m": float(np.median(e)) if e.size else float("nan")}
    allerr = np.concatenate(errs)
    return {"mae_m": float(allerr.mean()) if allerr.size else float("nan"), "n": int(allerr.size), **per}


def validate_bsd(dataset: str | os.PathLike[str], osm: str | os.PathLike[str] | OsmMap, radius: float = 30.0,
                 margin_m: float | None = None, n_examples: int = 5, junctions: str = "degree",
                 junction_turn_deg: float = 10.0, **bsd_options: Any) -> dict[str, Any]:
    """Compute our BSD at every StreetLearn location inside the extract and compare with the published bits.

    Parameters
    ----------
    dataset
        StreetLearn area folder (``graph.mat``, ``coords.csv``, ``bsd_<net>.mat``).
    osm
        The OSM extract (path, read with the default driving network, or an
        already read :class:`maps.osm.OsmMap`, e.g. with another network).
    radius
        BSD radius (metres).
    margin_m
        Locations must lie this far inside the extract's box (default ``radius``:
        the whole search disc is covered by data).
    n_examples
        Disagreements listed per bit.
    junctions, junction_turn_deg
        Which road nodes are junctions (:meth:`maps.roads.RoadNetwork.junction_mask`).
    **bsd_options
        Passed to :func:`maps.bsd.compute_bsd`.

    Returns
    -------
    dict
        ``n_locations``, ``agreement`` (4 floats, LocationGraph bit order),
        ``confusion``, ``junction_distance_mae_m`` and details.
    """
    t0 = time.perf_counter()
    area = StreetLearnArea(dataset)
    g = area.graph
    if g.latlon is None:
        raise DataError(f"{dataset}: no coords.csv: the locations' lat/lon are needed to validate against OSM")
    m = osm if isinstance(osm, OsmMap) else read_osm(osm)
    margin = radius if margin_m is None else float(margin_m)
    inside = m.contains(g.latlon, margin)
    idx = np.flatnonzero(inside)
    if idx.size == 0:
        raise DataError(f"{dataset}: no location lies inside the extract {m.extent} (margin {margin:g} m)")
    xy = m.projection.to_xy(g.latlon[idx])
    junction_xy = m.roads.junction_xy(definition=junctions, turn_deg=junction_turn_deg)
    ours, raw = compute_bsd(xy, g.heading[idx], junction_xy, m.buildings, radius=radius, **bsd_options)
    pub = g.bsd[idx]
    pub_raw = {k: v[idx] for k, v in g.raw.items()}
    agree = (ours == pub).mean(axis=0)
    examples: dict[str, list[dict[str, Any]]] = {}
    for b, name in enumerate(BSD_BIT_NAMES):
        bad = np.flatnonzero(ours[:, b] != pub[:, b])[:n_examples]
        examples[name] = [_example(int(idx[i]), g, ours[i], raw, i, pub_raw) for i in bad]
    return {
        "dataset": str(dataset),
        "osm": m.source,
        "roads": m.selection,
        "n_locations": int(idx.size),
        "n_total": int(g.n_states),
        "n_outside": int(g.n_states - idx.size),
        "margin_m": margin,
        "radius_m": radius,
        "bsd_options": {k: v for k, v in bsd_options.items()},
        "junctions": junctions,
        "junction_turn_deg": junction_turn_deg,
        "bit_names": list(BSD_BIT_NAMES),
        "agreement": [float(a) for a in agree],
        "all_bits_agreement": float(np.all(ours == pub, axis=1).mean()),
        "confusion": bit_confusion(ours, pub),
        "bit_rate_ours": [float(v) for v in ours.mean(axis=0)],
        "bit_rate_published": [float(v) for v in pub.mean(axis=0)],
        "junction_distance_mae_m": junction_distance_errors(raw, pub_raw, radius)["mae_m"],
        "junction_distance": junction_distance_errors(raw, pub_raw, radius),
        "osm_stats": m.stats,
        "examples": examples,
        "seconds": time.perf_counter() - t0,
    }


def _example(i: int, g: Any, ours: np.ndarray, raw: dict[str, np.ndarray], j: int,
             pub_raw: dict[str, np.ndarray]) -> dict[str, Any]:
    def f(v: float) -> float | None:
        return None if not np.isfinite(v) else round(float(v), 2)

    return {"index": i, "lat": float(g.latlon[i, 0]), "lon": float(g.latlon[i, 1]), "heading": float(g.heading[i]),
            "ours": ours.tolist(), "published": g.bsd[i].tolist(),
            "ours_raw": {k: f(v[j]) for k, v in raw.items()},
            "published_raw": {k: f(v[j]) for k, v in pub_raw.items()}}
