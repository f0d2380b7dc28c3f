"""A dense trial run: every route through the design's filter (here or on a cluster), smoothed, scored, recorded.

* :func:`localise_sequence` — one sequence through a filter (``reset``, then
  ``step`` per observation), the estimate after each observation the mean of
  the best mode; :func:`localise_all` — every sequence, here or in chunks on a
  :class:`evaluation.parallel.Runner`'s cluster (the same runs);
* :func:`smooth_run` — the fixed-lag metric smoother of :mod:`mapfilter.smoothing`
  fed with a run;
* :func:`run_trial` — one design on prepared inputs
  (:func:`evaluation.dense.inputs.prepare`): filter, localise, smooth, score,
  and the JSON payload with the record of what ran (:func:`filter_record`).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from evaluation.dense.design import CHOSEN, TrialDesign, TrialSetup, design_origin, map_record
from evaluation.dense.filters import make_filter, with_error_runs
from evaluation.dense.inputs import DenseMap, TrialInputs
from evaluation.dense.posterior import posterior_record
from evaluation.dense.scores import score_runs
from evaluation.dense.sequence import TrialSequence
from evaluation.parallel import CHUNKS_PER_WORKER, chunk_slices
from maps.errors import DataError
from maps.location_graph import LocationGraph


@dataclass
class TrialRun:
    """Estimates along one observation sequence.

    Attributes
    ----------
    estimate_latlon
        (L, 2) estimated position after each observation.
    estimate_state
        (L,) the most probable state after each observation.
    seconds
        Wall time of the filtering.
    reinitialised
        How often the belief collapsed and was re-initialised.
    mode_mass
        (L,) posterior mass of the best mode after each observation.
    smoothed_latlon
        (L, 2) the metric smoother's estimate after each observation, when run.
    posterior_top
        Per step, the (states, probabilities) of the posterior's heaviest states, when kept.
    """

    estimate_latlon: np.ndarray
    estimate_state: np.ndarray
    seconds: float
    reinitialised: int = 0
    mode_mass: np.ndarray | None = None
    smoothed_latlon: np.ndarray | None = None
    posterior_top: list[tuple[np.ndarray, np.ndarray]] | None = None


def localise_sequence(filt: Any, sequence: TrialSequence, mode_radius_m: float = 10.0,
                      keep_top: int = 0) -> TrialRun:
    """Run one sequence through a filter (``reset``, then ``step`` per observation) and collect its estimates.

    The estimate after each observation is the posterior mean of the best
    mode (:meth:`mapfilter.belief.Belief.mode_position`); the run also keeps
    the mode's mass, which the metric smoother needs (:func:`smooth_run`),
    and with ``keep_top`` the posterior's ``keep_top`` heaviest states per
    step (for the viewer and GeoJSON outputs).
    """
    import time

    filt.reset()
    n = sequence.length
    est = np.empty((n, 2))
    states = np.empty(n, dtype=np.int64)
    mass = np.empty(n)
    top: list[tuple[np.ndarray, np.ndarray]] = []
    resets = 0
    single_obs = len(sequence.observations) == 1
    single_between = len(sequence.between) == 1
    t0 = time.perf_counter()
    for m in range(n):
        obs = [o[m] for o in sequence.observations]
        between = None if m == 0 or not sequence.between else [b[m - 1] for b in sequence.between]
        belief = filt.step(obs[0] if single_obs else obs,
                           between[0] if between is not None and single_between else between)
        est[m], states[m] = belief.mode_position(mode_radius_m), belief.argmax
        mass[m] = belief.mode(mode_radius_m)[1]
        resets += int(belief.reinitialised)
        if keep_top:
            top.append(belief.top_k(keep_top))
    return TrialRun(estimate_latlon=est, estimate_state=states, seconds=time.perf_counter() - t0,
                    reinitialised=resets, mode_mass=mass, posterior_top=top or None)


def _localise_chunk(filt: Any, sequences: Sequence[TrialSequence], keep: Sequence[int],
                    mode_radius_m: float) -> list[TrialRun]:
    own = filt.copy()  # the worker's threads share the filter sent to it: each job steps a belief of its own
    return [localise_sequence(own, s, mode_radius_m, keep_top=k) for s, k in zip(sequences, keep)]


def localise_all(filt: Any, sequences: Sequence[TrialSequence], runner: Any = None, keep_top: int = 0,
                 keep_index: int = 0, mode_radius_m: float = 10.0, progress: bool = True,
                 desc: str = "trial") -> list[TrialRun]:
    """:func:`~evaluation.dense.run.localise_sequence` over every sequence, here or on ``runner``'s cluster.

    ``keep_top`` states of the posterior are kept per step for the sequence
    ``keep_index`` only (the viewer's route). With a ``runner`` that has a
    scheduler, the filter is sent to every worker once and the sequences go
    in chunks; the runs come back in order, equal to the local ones.
    """
    keep = [keep_top if k == keep_index else 0 for k in range(len(sequences))]
    if runner is None or not runner.distributed:
        from tqdm import tqdm

        return [localise_sequence(filt, s, mode_radius_m, keep_top=k)
                for s, k in zip(tqdm(sequences, desc=desc, unit="route", disable=not progress), keep)]
    shared = runner.share(filt)
    slices = chunk_slices(len(sequences), CHUNKS_PER_WORKER * runner.n_workers)
    jobs = [(shared, list(sequences[s]), keep[s], mode_radius_m) for s in slices]
    return [run for chunk in runner.map(_localise_chunk, jobs, desc=f"{desc} (chunks)") for run in chunk]


def smooth_run(run: TrialRun, sequence: TrialSequence, graph: LocationGraph, odometry: int = 0,
               compass: tuple[int, float] | None = None, heading_change: tuple[int, float] | None = None,
               dominant_mass: float = 0.5, **smoother_options: Any) -> np.ndarray:
    """(L, 2) lat/lon of the fixed-lag metric smoother fed with a run (causal: what a live user sees).

    Each step gives the smoother the run's best-mode position, the heading of
    its most probable state (the road's direction), the measured odometry
    (``sequence.between[odometry]``) and, where given as (index, σ), the
    compass reading (``sequence.observations[index]``) and the measured
    heading change (``sequence.between[index]``). Smoothing runs while the
    mode holds at least ``dominant_mass`` of the posterior.
    """
    from mapfilter.smoothing import LocalFrame, StepInput, smooth_track

    if graph.latlon is None:
        raise DataError(f"{graph.name}: smoothing needs a map with lat/lon")
    frame = LocalFrame(tuple(np.mean(graph.latlon, axis=0)))
    xy = frame.to_xy(run.estimate_latlon)
    mass = run.mode_mass if run.mode_mass is not None else np.ones(len(xy))
    inputs = []
    for k in range(len(xy)):
        extra: dict[str, Any] = {}
        if compass is not None:
            extra.update(compass_deg=float(sequence.observations[compass[0]][k]), compass_sigma_deg=compass[1])
        if heading_change is not None and k > 0:
            extra.update(heading_change_deg=float(sequence.between[heading_change[0]][k - 1]),
                         heading_change_sigma_deg=heading_change[1])
        inputs.append(StepInput(xy=xy[k], road_heading_deg=float(graph.heading[run.estimate_state[k]]),
                                odometry_m=None if k == 0 else float(sequence.between[odometry][k - 1]),
                                dominant=bool(mass[k] >= dominant_mass), **extra))
    return frame.to_latlon(smooth_track(inputs, causal=True, **smoother_options))


def localise_routes(filt: Any, sequences: Sequence[TrialSequence], graph: LocationGraph, setup: TrialSetup,
                    design: TrialDesign, n_transitions: int, smooth: bool = True, runner: Any = None,
                    keep_top: int = 0, keep_index: int = 0, progress: bool = True,
                    desc: str = "trial") -> tuple[list[TrialRun], float, float]:
    """Every sequence through ``filt`` (here or on ``runner``'s cluster), then the metric smoother.

    ``n_transitions`` is how many transition measurements a sequence carries
    before the user's own (the heading change, when measured, is the last of
    them). Returns (runs, seconds filtering, seconds smoothing).
    """
    from tqdm import tqdm


    t0 = time.perf_counter()
    runs = localise_all(filt, sequences, runner, keep_top, keep_index, design.mode_radius_m, progress=progress,
                        desc=desc)
    filtering = time.perf_counter() - t0
    smoothing = 0.0
    if smooth:
        t1 = time.perf_counter()
        compass = (1, setup.compass_deg) if setup.compass_deg else None  # the compass follows the bits
        hc = (n_transitions - 1, setup.heading_change_deg) if setup.heading_change_deg else None
        for r, s in tqdm(list(zip(runs, sequences)), desc="smoothing", unit="route", disable=not progress):
            r.smoothed_latlon = smooth_run(r, s, graph, 0, compass, hc)
        smoothing = time.perf_counter() - t1
    return runs, filtering, smoothing


@dataclass
class TrialResult:
    """One design's run: the JSON payload and the arrays behind the plot."""

    payload: dict[str, Any]
    runs: list[TrialRun]
    errors_m: np.ndarray
    travelled_m: np.ndarray
    smoothed_errors_m: np.ndarray | None
    filter_models: dict[str, Any] = field(default_factory=dict)


def filter_record(setup: TrialSetup, design: TrialDesign, models: Mapping[str, Any], dense: DenseMap,
                  runs: Sequence[TrialRun], filtering_s: float, smoothing_s: float, smoothed: bool,
                  area: str | None = None) -> dict[str, Any]:
    """The payload's record of what ran: turns, the bits' calibration, the design, the map, the filter, times.

    ``area``: the StreetLearn area evaluated (None: recorded routes), for where the design was chosen."""
    bits = models["bits"]
    return {
        "turns": setup.turns, "turn_threshold_deg": setup.threshold,
        "calibration": bits["fallback"] or (f"{design.bits} fitted on {bits['fitted_on']['area']}"
                                            if bits["fitted_on"] else f"q={design.q:g} for every bit"),
        "design": design.as_dict(),
        "design_chosen_on": design_origin(design, area=area),
        "bits_model": bits, "map_definition": map_record(design),
        "filter": {k: models[k] for k in ("observation_models", "transition_models", "motion")},
        "map": {"n_states": dense.graph.n_states, "n_edges": dense.graph.n_edges,
                "cache": None if dense.cache_file is None else str(dense.cache_file),
                "seconds_to_build": round(dense.seconds_to_build, 2)},
        "reinitialised": int(sum(r.reinitialised for r in runs)),
        "seconds_filtering": round(filtering_s, 2), "seconds_per_route": round(filtering_s / max(len(runs), 1), 4),
        "seconds_smoothing": round(smoothing_s, 2),
        "smoother": ("fixed-lag metric smoother (gtsam), causal estimate; on while the best mode holds >= 50 %"
                     if smoothed else None),
    }


def run_trial(inputs: TrialInputs, design: TrialDesign = CHOSEN, method: str = "bayes", particles: int = 20_000,
              seed: int = 0, smooth: bool = True, progress: bool = True, runner: Any = None, keep_top: int = 0,
              keep_index: int = 0) -> TrialResult:
    """Localise every route of ``inputs`` with ``design``, score it, and return the trial's JSON payload.

    ``runner`` (an :class:`evaluation.experiments.runner.Runner` with a
    scheduler) runs the routes on a cluster; ``keep_top`` posterior states are
    kept per step for route ``keep_index`` (the viewer's).
    """
    t_start = time.perf_counter()
    setup = inputs.setup
    if design.map != inputs.map_definition:
        raise DataError(f"the design's map {design.map.as_dict()} is not the map the inputs were prepared on "
                        f"{inputs.map_definition.as_dict()}: prepare them with the design's map")
    filt, models = make_filter(inputs, design, method, particles, seed)
    seqs = with_error_runs(inputs.routes.sequences, models)
    n_trans = len(inputs.simulated_transitions) - len(setup.user_transition_models)
    runs, filtering, smoothing = localise_routes(filt, seqs, inputs.dense.graph, setup, design, n_trans, smooth,
                                                 runner, keep_top, keep_index, progress, f"trial ({method})")
    scores, errors, travelled, smoothed_errors = score_runs(runs, seqs, smooth)
    scores.update(posterior_record(runs, seqs, inputs.dense.graph, design.mode_radius_m))
    routes = inputs.routes
    bits = models["bits"]
    payload: dict[str, Any] = {
        "dataset": inputs.area.name, "osm": str(inputs.osm), "method": method, "spacing_m": design.map.spacing_m,
        "n_routes": len(seqs), **scores, "observations": setup.observations,
        "odometry_noise": setup.odometry_noise, "tpr": bits.get("tpr"), "tnr": bits.get("tnr"),
        **filter_record(setup, design, models, inputs.dense, runs, filtering, smoothing, smooth, inputs.area.name),
        "oracle_bits": ({"on": True, "note": "ORACLE: the CNN bits are replaced by our map's bits at each panorama's "
                                             "matched dense state; an upper bound, not a result",
                         "panoramas_without_match_kept_cnn_bits": inputs.oracle_unmatched}
                        if setup.oracle_bits else {"on": False}),
        "simulated_sensors": {"compass_sigma_deg": setup.compass_deg, "heading_change_sigma_deg":
                              setup.heading_change_deg, "note": "simulated from the panoramas' headings, not measured",
                              "observation_models": [repr(m) for m in inputs.simulated_observations],
                              "transition_models": [repr(m) for m in inputs.simulated_transitions]},
        "routes_skipped_outside_extract": routes.skipped_outside,
        "panoramas_far_from_road": {"threshold_m": 15.0, "count": routes.off_road_panoramas,
                                    "of": routes.n_panoramas, "max_m": round(routes.max_off_road_m, 1)},
        "seconds_run": round(time.perf_counter() - t_start, 2),
    }
    return TrialResult(payload=payload, runs=runs, errors_m=errors, travelled_m=travelled,
                       smoothed_errors_m=smoothed_errors, filter_models=models)
