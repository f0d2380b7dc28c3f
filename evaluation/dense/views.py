"""What a localised route looks like outside the numbers: a GeoJSON collection and the offline HTML viewer.

Both come from the same :class:`~evaluation.dense.run.TrialRun` (with the
posterior kept: ``localise_sequence(..., keep_top=K)``) and its
:class:`~evaluation.dense.sequence.TrialSequence`, so ``trial`` and ``localise``
write them the same way.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from evaluation.dense.run import TrialRun
from evaluation.dense.sequence import TrialSequence
from evaluation.dense.viewer import TrialView
from maps.basemap import Basemap
from maps.geodesy import haversine_m
from maps.geojson import feature_collection, track_collection
from maps.location_graph import LocationGraph


def _errors(latlon: np.ndarray | None, truth: np.ndarray | None) -> np.ndarray | None:
    if latlon is None or truth is None:
        return None
    return haversine_m(latlon, truth)


def trial_view(run: TrialRun, sequence: TrialSequence | None, graph: LocationGraph, title: str,
               info: Mapping[str, Any] | None = None, observed_bits: np.ndarray | None = None,
               time_s: np.ndarray | None = None) -> TrialView:
    """The viewer's input for one run: tracks, errors, the kept posterior, observed and map bits."""
    assert graph.latlon is not None
    truth = None if sequence is None else sequence.truth_latlon
    post_ll = post_w = None
    if run.posterior_top is not None:
        post_ll = [graph.latlon[s] for s, _ in run.posterior_top]
        post_w = [np.asarray(w, dtype=np.float64) for _, w in run.posterior_top]
    return TrialView(estimate_latlon=run.estimate_latlon, posterior_latlon=post_ll, posterior_weight=post_w,
                     map_bits=graph.bsd[run.estimate_state], observed_bits=observed_bits, truth_latlon=truth,
                     smoothed_latlon=run.smoothed_latlon, error_m=_errors(run.estimate_latlon, truth),
                     smoothed_error_m=_errors(run.smoothed_latlon, truth),
                     heading_deg=graph.heading[run.estimate_state], time_s=time_s, title=title,
                     info=dict(info or {}))


def track_features(runs: Sequence[TrialRun], sequences: Sequence[TrialSequence | None],
                   posterior_steps: Mapping[int, Sequence[int]] | None = None,
                   graph: LocationGraph | None = None) -> dict[str, Any]:
    """One FeatureCollection of every route's tracks; ``posterior_steps`` {route: steps} adds weighted points."""
    features: list[dict[str, Any]] = []
    for r, (run, seq) in enumerate(zip(runs, sequences)):
        truth = None if seq is None else seq.truth_latlon
        posterior = None
        if posterior_steps and r in posterior_steps and run.posterior_top is not None and graph is not None:
            assert graph.latlon is not None
            posterior = {int(m): (graph.latlon[run.posterior_top[m][0]], np.asarray(run.posterior_top[m][1]))
                         for m in posterior_steps[r] if 0 <= m < len(run.posterior_top)}
        name = seq.name if seq is not None and seq.name else str(r)
        one = track_collection(run.estimate_latlon, truth, run.smoothed_latlon,
                               _errors(run.estimate_latlon, truth), posterior, name=name)
        for f in one["features"]:
            f["properties"]["route"] = name
        features += one["features"]
    return feature_collection(features)


def write_route_outputs(html: str | os.PathLike[str] | None, run: TrialRun, sequence: TrialSequence | None,
                        graph: LocationGraph, basemap: Basemap | None, title: str,
                        info: Mapping[str, Any] | None = None, observed_bits: np.ndarray | None = None,
                        time_s: np.ndarray | None = None, max_steps: int | None = None) -> int | None:
    """Write the viewer page of one route (when ``html`` is given), at most ``max_steps`` observations shown;
    returns the page's size in bytes."""
    from evaluation.dense.viewer import write_trial_html

    if html is None:
        return None
    view = trial_view(run, sequence, graph, title, info, observed_bits, time_s)
    return write_trial_html(html, view, basemap if basemap is not None else Basemap.from_graph(graph),
                            max_steps=max_steps)


def write_trial_views(graph: LocationGraph, runs: Sequence[TrialRun], sequences: Sequence[TrialSequence],
                      payload: Mapping[str, Any], route: int, geojson: str | os.PathLike[str] | None = None,
                      html: str | os.PathLike[str] | None = None, html_max_steps: int | None = None) -> int | None:
    """A trial's GeoJSON (every route's tracks, the posterior of ``route`` at 8 steps) and viewer page of ``route``
    (at most ``html_max_steps`` observations shown); returns the page's size in bytes (None: no page)."""
    from maps.geojson import write_geojson

    if geojson:
        steps = list(range(0, sequences[route].length, max(1, sequences[route].length // 8)))
        write_geojson(geojson, track_features(runs, sequences, {route: steps}, graph))
    if html:
        info = {"method": payload["method"], "observations": payload["observations"],
                "calibration": payload["calibration"], "map": f"{graph.n_states} states"}
        return write_route_outputs(html, runs[route], sequences[route], graph, Basemap.from_graph(graph),
                                   f"{payload['dataset']} · route {sequences[route].name or route}", info,
                                   observed_bits=np.asarray(sequences[route].observations[0]),
                                   max_steps=html_max_steps)
    return None
