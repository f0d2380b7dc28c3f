"""The StreetLearn fits: each source's counted model, then its free parameters through the filter.

On a calibration area (or several, pooled by their steps):

1. **counted** — per BSD network the per-bit confusion, plain and conditioned
   on the raw map measurement (a 50/50 mixture is the model); per embedding
   the mean distance between a panorama and its own tile (for the relative
   kernel, :data:`EMBEDDING_DISTANCE`, divided by its distance to its nearest
   tile), a starting scale;
2. **the turn sensor** — its error rate, fitted with ``bsd:resnet18`` (the
   published source) and shared by every source (a rate the hard constraint
   0 fits best is 0);
3. **each source alone** — its model's free parameters (the BSD mixture's
   temperature, the embedding's distance scale);
4. **each shipped combination** (:data:`JOINT_SPECS`: ES / MES with
   ``bsd:resnet18``, ``bsd:all``) — one tempering exponent per source (for
   ``bsd:all``, six CNNs reading the same images, one shared by all), the
   sources at their own fits: a product of likelihoods counts the
   information the sensors share twice.

Steps 2–4 maximise the log score of the true state at every step
(:mod:`evaluation.calibration.through_filter`) on the area's published test
routes, run through the filter ``mapfilter evaluate --method bayes`` runs
(no-U-turn motion, the walkable prior, binary turns at 30°): the filter is
built by :func:`evaluation.routes.filter_methods.filter_factory`, the models
by :func:`~evaluation.routes.filter_methods.component_model`, so a fit is of
exactly what the evaluation uses.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.calibration.leakage import refuse_leakage
from evaluation.calibration.shipped import DISTANCES, EMBEDDING_DISTANCE, FORMAT, Calibration, joint_key
from evaluation.calibration.through_filter import SCORE, Episodes, Problem, fit_problems
from evaluation.routes import filter_methods
from evaluation.routes.evaluate import dataset_task
from evaluation.routes.sources import resolve_sources
from maps.errors import DataError
from maps.streetlearn import StreetLearnArea
from observation_models.bsd import ConfusionBSDModel, RawConfusionBSDModel
from observation_models.embedding import EmbeddingModel
from observation_models.parameters import free_parameters

FIT_TURNS, FIT_THRESHOLD_DEG = "binary", 30.0
#: the source the turn sensor's error rate is fitted with
TURN_SOURCE = "bsd:resnet18"
#: the combinations whose joint exponents ship
JOINT_SPECS = ("fused:es:s1+bsd:resnet18", "fused:es:s2+bsd:resnet18", "fused:mes:2d+bsd:resnet18",
               "fused:mes:2dsafapolar+bsd:resnet18", "fused:mes:dgcnn2to3+bsd:resnet18", "bsd:all")
#: combinations of exchangeable sources fitted with one exponent shared by all (six CNNs on the same images)
SHARED_EXPONENT = ("bsd:all",)
SETUP = {"method": "bayes (HistogramFilter, active set as evaluate)", "motion": "no-uturn",
         "prior": "walkable (highway locations excluded where the area flags them)",
         "turns": FIT_TURNS, "turn_threshold_deg": FIT_THRESHOLD_DEG, "routes": "the area's published test routes",
         "score": SCORE}


def _shared_sources(areas: Sequence[StreetLearnArea]) -> list[str]:
    """The sources every area has, in the first area's order."""
    return [s for s in areas[0].sources() if all(s in a.sources() for a in areas[1:])]


def counted_fit(areas: Sequence[StreetLearnArea], name: str, distance: str = EMBEDDING_DISTANCE) -> dict[str, Any]:
    """The counted models (as stored) on the given areas pooled: every BSD network and embedding they all have.

    ``distance``: the embeddings' kernel, ``"relative"`` (to each panorama's nearest tile) or ``"absolute"``.
    """
    if distance not in DISTANCES:
        raise DataError(f"--embedding-distance {distance!r}: expected one of {', '.join(DISTANCES)}")
    nets = sorted(set.intersection(*(set(a.bsd_networks()) for a in areas)))
    bsd = {}
    for net in nets:
        pairs = [(a.graph, a.observations(f"bsd:{net}").query) for a in areas]
        raw = RawConfusionBSDModel.fit_pooled(pairs)
        plain = ConfusionBSDModel.fit(np.concatenate([g.bsd for g, _ in pairs]),
                                      np.concatenate([q for _, q in pairs]))
        bsd[net] = {"raw_p1": np.round(raw.p1, 6).tolist(), "tpr": np.round(plain.tpr, 6).tolist(),
                    "tnr": np.round(plain.tnr, 6).tolist()}
    scales = {}
    emb = sorted(s for s in _shared_sources(areas) if not s.startswith("bsd:"))
    for source in emb:
        # each area's panoramas against its own map (a relative distance needs the nearest tile of that map)
        tables = [a.observations(source) for a in areas]
        per_area = [EmbeddingModel.fit_scale(t.query, t.map_values, relative=distance == "relative")
                    for t in tables]
        weights = [len(t.query) for t in tables]
        scales[source] = round(float(np.average(per_area, weights=weights)), 8)
    return {"name": name, "areas": [a.name for a in areas], "bsd": bsd, "embedding_scale": scales,
            "embedding_distance": {source: distance for source in emb}}


def _problem(area: StreetLearnArea, spec: str, calib: Calibration) -> tuple[Problem, dict[str, list[str]]]:
    """The filter, models at ``calib``'s fits, and episodes of ``spec`` on one calibration area."""
    options = {"calibration_fit": calib}
    task, _ = dataset_task(area.folder, spec, FIT_TURNS, None, FIT_THRESHOLD_DEG, options)
    models, _, _ = filter_methods.task_model(task, quiet=True)
    trans, between = filter_methods.task_transitions(task, calib)
    episodes = Episodes([task.observations(k) for k in range(task.n_sources)], list(between or []), task.routes)
    labels = {"observations": [t.source for t in task.tables], "transitions": ["turns"]}
    return Problem(filter_methods.filter_factory(task, "bayes"), task.graph, models, trans, episodes), labels


def _fit(areas: Sequence[StreetLearnArea], spec: str, calib: Calibration, only: list[str] | None,
         joint: bool | str, progress: bool) -> dict[str, Any]:
    built = [_problem(a, spec, calib) for a in areas]
    problems, labels = [p for p, _ in built], built[0][1]
    if only is None:  # every free parameter of the observation models
        only = [f"{labels['observations'][k]}.{p.name}" for k, m in enumerate(problems[0].observation_models)
                for p in free_parameters(m)]
    result = fit_problems(problems, only=only, joint_exponents=joint, labels=labels, progress=progress,
                          desc=f"fit {spec}", max_evaluations=300 if joint else 120)[0]
    record = result.record()
    if not result.converged:
        print(f"calibration: the fit of {spec} on {', '.join(a.name for a in areas)} did NOT converge "
              f"({result.message}); recorded as such, with the best values it reached")
    return {"values": result.values, "record": record}


def fit_area(areas: Sequence[StreetLearnArea], name: str, sources: Sequence[str] | None = None,
             joints: Sequence[str] | None = None, progress: bool = True,
             distance: str = EMBEDDING_DISTANCE) -> dict[str, Any]:
    """One fit (as stored): the counted models and the fits through the filter on ``areas`` pooled.

    ``sources``: the single sources to fit (default: every source the areas
    share); ``joints``: the combinations (default :data:`JOINT_SPECS`, those
    the areas have); ``distance``: the embeddings' kernel (:func:`counted_fit`).
    """
    entry = counted_fit(areas, name, distance)
    prints = tuple(a.fingerprint() for a in areas)
    calib = Calibration(name=name, areas=tuple(entry["areas"]), fingerprints=prints, bsd=entry["bsd"],
                        embedding_scale=entry["embedding_scale"], origin=f"being fitted on {', '.join(entry['areas'])}",
                        embedding_distance=entry["embedding_distance"])
    shared = _shared_sources(areas)
    sources = shared if sources is None else list(sources)
    tf: dict[str, Any] = {"setup": dict(SETUP, routes=f"the published test routes of {', '.join(entry['areas'])} "
                                        f"({sum(len(a.test_routes) for a in areas)})"), "sources": {}, "joint": {}}
    turn_source = TURN_SOURCE if TURN_SOURCE in shared else shared[0]
    fit = _fit(areas, turn_source, calib, ["turns.eps"], False, progress)
    tf["turns"] = {"parameters": {"eps": fit["values"]["turns.eps"]}, "fitted_with": turn_source, "fit": fit["record"]}
    calib = dataclasses.replace(calib, through_filter=tf)
    for source in sources:
        fit = _fit(areas, source, calib, None, False, progress)
        tf["sources"][source] = {"parameters": {k.rpartition(".")[2]: v for k, v in fit["values"].items()},
                                 "fit": fit["record"]}
        calib = dataclasses.replace(calib, through_filter=tf)
    for spec in (JOINT_SPECS if joints is None else joints):
        try:
            parts = [[t.source for t in resolve_sources(a, spec)] for a in areas]
        except DataError:
            continue  # a combination these areas lack
        if any(p != parts[0] for p in parts) or len(parts[0]) < 2:
            continue
        missing = [s for s in parts[0] if s not in tf["sources"]]
        if missing:
            raise DataError(f"calibration: {spec} needs the single fits of {missing} first")
        shared = spec in SHARED_EXPONENT
        only = ["exponent"] if shared else [f"{s}.exponent" for s in parts[0]]
        fit = _fit(areas, spec, calib, only, "shared" if shared else True, progress)
        exponents = ({s: fit["values"]["exponent"] for s in parts[0]} if shared else
                     {k.rpartition(".")[0]: v for k, v in fit["values"].items()})
        tf["joint"][joint_key(parts[0])] = {"spec": spec, "exponents": exponents, "shared": shared,
                                            "fit": fit["record"]}
        calib = dataclasses.replace(calib, through_filter=tf)
    entry["through_filter"] = tf
    return entry


def _distance_flag(distance: str) -> str:
    return "" if distance == EMBEDDING_DISTANCE else f" --embedding-distance {distance}"


def fit_calibrations(folders: Sequence[str | Path], progress: bool = True, distance: str = EMBEDDING_DISTANCE,
                     sources: Sequence[str] | None = None, pooled: bool = True) -> dict[str, Any]:
    """The shipped file's content: one fit per area and one pooled over all, with every area's fingerprint.

    ``sources``: fit only these single sources and the shipped combinations
    made of them (default: all); ``pooled=False`` leaves out the pooled fit
    (a file for comparing fits on the benchmark areas, not for other areas).
    """
    areas = [StreetLearnArea(f) for f in folders]
    if len({a.name for a in areas}) != len(areas):
        raise DataError("calibration: give each area once")
    joints = None
    if sources is not None:
        shared = _shared_sources(areas)
        unknown = [s for s in sources if s not in shared]
        if unknown:
            raise DataError(f"--sources {unknown[0]!r}: not a source of every area (they share {', '.join(shared)})")
        joints = [spec for spec in JOINT_SPECS
                  if {t.source for t in resolve_sources(areas[0], spec)} <= set(sources)]
    fits = [fit_area([a], a.name, sources=sources, joints=joints, progress=progress, distance=distance)
            for a in areas]
    if len(areas) > 1 and pooled:
        fits.append(fit_area(areas, "all", sources=sources, joints=joints, progress=progress, distance=distance))
    how = ("python -m evaluation.calibration streetlearn " + " ".join(a.name for a in areas) + _distance_flag(distance)
           + ("" if sources is None else " --sources " + ",".join(sources)) + ("" if pooled else " --no-pooled"))
    return {"format": FORMAT, "fingerprints": {a.name: a.fingerprint() for a in areas}, "fits": fits, "how": how}


def fit_file_content(folder: str | Path, spec: str, progress: bool = True,
                     distance: str = EMBEDDING_DISTANCE) -> dict[str, Any]:
    """A calibration file's content with one fit of ``spec`` (its sources, and their joint fit) on one area."""
    area = StreetLearnArea(folder)
    sources = [t.source for t in resolve_sources(area, spec)]
    joints = [spec] if len(sources) > 1 else []
    fit = fit_area([area], area.name, sources=sources, joints=joints, progress=progress, distance=distance)
    return {"format": FORMAT, "fingerprints": {area.name: area.fingerprint()}, "fits": [fit],
            "how": f"python -m evaluation.calibration fit --dataset {area.folder} --observations {spec}"
            + _distance_flag(distance)}


def calibration_on(folder: str | Path, evaluated: StreetLearnArea, spec: str, progress: bool = True) -> Calibration:
    """A fit of ``spec`` on an explicitly given area (``--calibrate-on``), refused when it shares panoramas
    with the evaluated area."""
    other = StreetLearnArea(folder)
    refuse_leakage(evaluated, other, "--calibrate-on")
    print(f"calibration: fitting {spec} on {other.folder} (counted, then through the filter)")
    content = fit_file_content(folder, spec, progress)
    fit = content["fits"][0]
    return Calibration(name=fit["name"], areas=tuple(fit["areas"]), fingerprints=(other.fingerprint(),),
                       bsd=fit["bsd"], embedding_scale=fit["embedding_scale"], origin=f"fitted on {other.folder}",
                       through_filter=fit["through_filter"], embedding_distance=fit["embedding_distance"])
