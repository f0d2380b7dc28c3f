"""A user's model specs fitted through the filter on virtual users of a map, and applied by ``evaluate --map``.

``python -m evaluation.calibration fit --map MAP.npz --observations SPEC ...``
simulates virtual users on the map through the specs as given (the users'
sensors; ``--alpha`` for models taking ``q``, as ``evaluate --map``), starts
the filter's models from the same specs (or ``--q``), and fits every free
parameter they declare or have discovered (:mod:`observation_models.parameters`),
the turn error rate, and with ``--joint`` one exponent per observation model,
by the log score of the truth through the filter ``evaluate --method`` runs.
The file (format :data:`FORMAT`) names each spec with its fitted values;
``mapfilter evaluate --map OTHER.npz --observations SPEC ... --calibration-file FILE``
filters with the specs rebuilt at those values. A file whose specs or
parameters do not match the command's models, or whose values are NaN or out
of range, is refused naming the file and the parameter; a file fitted on the
very users being evaluated (the same map, seed and routes) is refused too.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from evaluation.calibration.through_filter import SCORE, Episodes, Problem, fit_problems
from evaluation.routes import filter_methods
from evaluation.routes.evaluate import simulated_task
from evaluation.routes.methods import EvaluationTask
from maps.errors import DataError
from observation_models.base import Tempered
from observation_models.parameters import free_parameters, rebuilt

FORMAT = "mapfilter-model-calibration/1"


def file_digest(path: str | Path) -> str:
    """sha256 of a file's bytes (which map the users walked)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def fit_specs(map_path: str | Path, observations: Sequence[str], transitions: Sequence[str], turns: str,
              alpha: float, n_routes: int, length: int, seed: int, method: str = "bayes",
              turn_threshold: float | None = None, q: float | None = None, only: Sequence[str] | None = None,
              joint: bool = False, progress: bool = True) -> dict[str, Any]:
    """The content of a model calibration file: the specs' free parameters fitted on virtual users of a map."""
    options: dict[str, Any] = {"seed": seed} | ({"q": q} if q is not None else {})
    task = simulated_task(map_path, alpha, turns, n_routes, length, seed, turn_threshold, options, observations,
                          transitions)
    trans, between = filter_methods.task_transitions(task)
    obs_models = list(task.observation_models or [])
    episodes = Episodes([task.observations(k) for k in range(len(obs_models))], list(between or []), task.routes)
    labels = {"observations": list(observations),
              "transitions": (["turns"] if turns != "none" else []) + list(transitions)}
    problem = Problem(filter_methods.filter_factory(task, method), task.graph, obs_models, trans, episodes)
    result = fit_problems([problem], only=only, joint_exponents=joint, labels=labels, progress=progress,
                          desc="fit " + ", ".join(observations))[0]
    if not result.converged:
        print(f"calibration: the fit did NOT converge ({result.message}); recorded as such, with the best values "
              "it reached")

    def values(role: str, k: int) -> dict[str, float]:
        label = labels[role][k]
        return {t.parameter.name: result.values[t.key] for t in result.targets
                if t.role == role[:-1] and t.index == k and t.key.startswith(label + ".")}

    turn_offset = 1 if turns != "none" else 0
    return {"format": FORMAT, "score": SCORE,
            "map": {"path": str(map_path), "sha256": file_digest(map_path), "n_states": task.graph.n_states},
            "users": {"routes": n_routes, "length": length, "seed": seed, "alpha": alpha, "turns": turns,
                      "turn_threshold_deg": task.turn_threshold, "simulated": task.description},
            "method": method,
            "observations": [{"spec": s, "parameters": values("observations", k)} for k, s in enumerate(observations)],
            "transitions": [{"spec": s, "parameters": values("transitions", k + turn_offset)}
                            for k, s in enumerate(transitions)],
            "turns": {"parameters": values("transitions", 0)} if turn_offset else None,
            "exponents": result.exponents, "fit": result.record(),
            "how": "python -m evaluation.calibration fit --map " + str(map_path) + "".join(
                f" --observations '{s}'" for s in observations) + "".join(f" --transitions '{s}'" for s in transitions)
                   + f" --turns {turns} --routes {n_routes} --length {length} --seed {seed}"}


def read_model_calibration(path: str | Path) -> dict[str, Any]:
    """A model calibration file's content, checked for its shape (values are checked against the models)."""
    path = Path(path)
    try:
        content = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: not a readable calibration file ({exc})") from exc
    if not isinstance(content, dict) or content.get("format") != FORMAT:
        got = content.get("format") if isinstance(content, dict) else type(content).__name__
        raise DataError(f"{path}: not a model calibration file (format {got!r}, expected {FORMAT!r}; a StreetLearn "
                        "calibration goes with --dataset)")
    for role in ("observations", "transitions"):
        entries = content.get(role)
        if not isinstance(entries, list) or not all(isinstance(e, dict) and isinstance(e.get("spec"), str)
                                                    and isinstance(e.get("parameters"), dict) for e in entries):
            raise DataError(f"{path}: {role}: expected a list of {{spec, parameters}}")
    return content


def _apply(models: Sequence[Any], entries: list[dict[str, Any]], specs: Sequence[str], role: str,
           path: Path) -> list[Any]:
    given = [e["spec"].strip() for e in entries]
    if given != [s.strip() for s in specs]:
        raise DataError(f"{path}: {role} {given} do not match the command's --{role} {list(specs)}")
    out = []
    for k, (m, e) in enumerate(zip(models, entries)):
        try:
            out.append(rebuilt(m, e["parameters"]) if e["parameters"] else m)
        except DataError as exc:
            raise DataError(f"{path}: {role}[{k}] ({e['spec']}): {exc}") from exc
    return out


def calibrated_task(task: EvaluationTask, path: str | Path, map_path: str | Path, observations: Sequence[str],
                    transitions: Sequence[str], seed: int) -> EvaluationTask:
    """``task`` (virtual users) with its filter's models rebuilt at the values of a model calibration file."""
    path = Path(path)
    content = read_model_calibration(path)
    users = content.get("users", {})
    same_map = content.get("map", {}).get("sha256") == file_digest(map_path)
    if same_map and users.get("seed") == seed and users.get("routes", 0) >= len(task.routes) \
            and users.get("length") == task.routes.shape[1]:
        raise DataError(f"{path}: fitted on these very virtual users ({map_path}, --seed {seed}): evaluating there "
                        "scores the fit on its own data; give another --seed or fit on another map")
    obs = _apply(task.observation_models or [], content["observations"], observations, "observations", path)
    trans = _apply(task.transition_models, content["transitions"], transitions, "transitions", path)
    exponents = content.get("exponents")
    if exponents is not None:
        if not isinstance(exponents, list) or len(exponents) != len(obs):
            raise DataError(f"{path}: exponents: expected one per observation model ({len(obs)})")
        try:
            obs = [m if float(w) == 1.0 else rebuilt(Tempered(m, 1.0), {"temperature": w})
                   for m, w in zip(obs, exponents)]
        except (DataError, TypeError, ValueError) as exc:
            raise DataError(f"{path}: exponents: {exc}") from exc
    options = dict(task.options)
    turn_fit = content.get("turns")
    if task.turn_mode != "none" and isinstance(turn_fit, dict) and options.get("turn_eps") is None:
        eps = turn_fit.get("parameters", {}).get("eps")
        try:
            options["turn_eps"] = [p for p in free_parameters(filter_methods.TurnModel(task.turn_mode))
                                   if p.name == "eps"][0].check(eps, f"{path}: turns.parameters")
        except DataError as exc:
            raise DataError(str(exc)) from exc
    description = dict(task.description, calibration_file=str(path),
                       filter_models=[repr(m) for m in obs] + [repr(m) for m in trans])
    return dataclasses.replace(task, observation_models=obs, transition_models=trans, options=options,
                               description=description)
