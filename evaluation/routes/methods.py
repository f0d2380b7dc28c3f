"""Localisation methods runnable by ``mapfilter evaluate``, by name.

A method is a function ``(task: EvaluationTask) -> MethodOutput`` registered
with :func:`register_method`. Every method sees the same routes, observations
and turns, so their curves are comparable.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from evaluation.arguments import not_a_path
from mapfilter.route_search import EmbeddingRouteMatcher, HammingRouteMatcher
from maps.errors import DataError
from maps.location_graph import LocationGraph
from maps.streetlearn import ObservationTable


@dataclass
class EvaluationTask:
    """Everything a method needs to localise a set of routes.

    Attributes
    ----------
    graph
        The location graph (map BSDs in ``graph.bsd``).
    tables
        Observation tables of a dataset (one per fused component); ``tables[k].query[s]``
        is what is observed at state ``s``. Empty for virtual users.
    routes
        (R, L) true routes (0-based states).
    turn_mode
        ``"none"``, ``"binary"`` or ``"lr"``.
    turns
        (R, L-1) observed turn codes (zeros when ``turn_mode == "none"``).
    turn_threshold
        Degrees; a turn is ``|Δheading| > turn_threshold``.
    observed
        Optional explicit observations, one batch (R, L, ...) per source; when absent
        they are ``tables[k].query[routes]`` (real per-location observations).
    observation_models
        For virtual users: the models the filters score the observations with
        (the users' own models, or the same specs rebuilt with ``--q``).
    transition_models
        Transition models besides the turns (a user's heading-change or odometry
        model), with their measurements in ``between``.
    between
        One batch (R, L-1, ...) per entry of ``transition_models``.
    options
        Method options (``particles``, ``seed``, ...).
    """

    graph: LocationGraph
    tables: list[ObservationTable]
    routes: np.ndarray
    turn_mode: str
    turns: np.ndarray
    turn_threshold: float
    observed: list[Any] | None = None
    options: dict[str, Any] = field(default_factory=dict)
    observation_models: list[Any] | None = None
    transition_models: list[Any] = field(default_factory=list)
    between: list[Any] = field(default_factory=list)
    description: dict[str, Any] = field(default_factory=dict)

    @property
    def n_sources(self) -> int:
        return len(self.observed) if self.observed is not None else len(self.tables)

    def observations(self, k: int = 0) -> Any:
        """(R, L, ...) observations of source ``k`` along the routes."""
        if self.observed is not None:
            return self.observed[k]
        return self.tables[k].query[self.routes]

    def bsd_bits(self, method: str) -> np.ndarray:
        """The (R, L, 4) BSD bits of the single observation source (DataError for anything else)."""
        from maps.descriptors import check_bsd

        if self.n_sources != 1:
            raise DataError(f"--method {method}: takes a single BSD observation source, got {self.n_sources}")
        obs = np.asarray(self.observations(0))
        if obs.ndim != 3 or obs.shape[-1] != 4:
            raise DataError(f"--method {method}: needs BSD bits (routes, steps, 4) as observations, "
                            f"got shape {obs.shape}")
        return check_bsd(obs, f"--method {method} observations")


@dataclass
class MethodOutput:
    """What a method returns.

    Attributes
    ----------
    estimates
        (R, L) estimated current state after each observation (-1 = none).
    best_routes
        (R, L, L) best route after each observation (-1 padded), for methods
        that produce routes; None otherwise.
    seconds
        Wall time of the localisation itself (excluding data loading).
    extra
        Method-specific numbers worth reporting.
    probability
        (R, L) posterior probability the method gives its estimate (filters), or None.
    """

    estimates: np.ndarray
    best_routes: np.ndarray | None
    seconds: float
    extra: dict[str, Any] = field(default_factory=dict)
    probability: np.ndarray | None = None


MethodFn = Callable[[EvaluationTask], MethodOutput]
OptionParser = Callable[[str], Any]
METHODS: dict[str, MethodFn] = {}
#: name → {option → parser} for the methods that declare their ``--option KEY=VALUE`` keys; None: not declared
METHOD_OPTIONS: dict[str, dict[str, OptionParser] | None] = {}


def register_method(name: str, options: Mapping[str, OptionParser] | None = None
                    ) -> Callable[[MethodFn], MethodFn]:
    """Decorator registering a method under ``name``.

    Parameters
    ----------
    name
        The method's name on the command line (``--method``, ``--methods``).
    options
        The keys a user may set with ``--option KEY=VALUE``, each with the
        parser of its value: a callable ``text -> value`` that raises
        ``ValueError`` or :class:`argparse.ArgumentTypeError` on bad text, e.g.
        ``{"particles": arguments.positive_int, "index": arguments.one_of("bktree", "scan")}``
        (see :mod:`evaluation.arguments`). ``{}``: the method takes none. None
        (not declared yet): any key is passed through, numbers parsed.
    """

    def deco(fn: MethodFn) -> MethodFn:
        METHODS[name] = fn
        METHOD_OPTIONS[name] = None if options is None else dict(options)
        return fn

    return deco


def get_method(name: str) -> MethodFn:
    """The method registered as ``name`` (importing the optional method modules first)."""
    _load_plugins()
    if name not in METHODS:
        raise DataError(f"--method {name!r}: expected one of {sorted(METHODS)}")
    return METHODS[name]


def available_methods() -> list[str]:
    """Names of all registered methods."""
    _load_plugins()
    return sorted(METHODS)


@not_a_path
def method_name(text: str) -> str:
    """Argparse type of ``--method``: a registered method."""
    import argparse

    if text not in available_methods():
        raise argparse.ArgumentTypeError(f"expected one of {', '.join(available_methods())}, got {text!r}")
    return text


@not_a_path
def method_names(text: str) -> str:
    """Argparse type of ``--methods``: comma-separated registered methods (the text is returned as given)."""
    import argparse

    names = [m.strip() for m in text.split(",") if m.strip()]
    unknown = [m for m in names if m not in available_methods()]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated methods among {', '.join(available_methods())}, "
                                         f"got {text!r}")
    return ",".join(names)


def _legacy_value(text: str) -> Any:
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            continue
    return text


def parse_method_options(items: Sequence[str], methods: Sequence[str]) -> dict[str, Any]:
    """Parse ``--option KEY=VALUE`` items into typed values, checked against the options ``methods`` declare.

    A key must be declared by at least one of the methods, and its value must
    parse with the parser of every method declaring it. Methods that have not
    declared their options (``register_method(name)`` without ``options``)
    accept any key, its value parsed as an int, a float or left as text.

    Raises
    ------
    DataError
        Naming the item and what was expected (the known keys for an unknown one).
    """
    import argparse

    _load_plugins()
    for m in methods:
        if m not in METHODS:
            raise DataError(f"--method {m!r}: expected one of {sorted(METHODS)}")
    declared = {m: METHOD_OPTIONS.get(m) for m in methods}
    open_ended = any(spec is None for spec in declared.values())
    known = sorted({k for spec in declared.values() if spec for k in spec})
    who = ", ".join(methods)
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = str(item).partition("=")
        key = key.strip()
        if not sep or not key:
            raise DataError(f"--option {item!r}: expected KEY=VALUE")
        if key in out:
            raise DataError(f"--option {key}: given twice")
        parsers = [spec[key] for spec in declared.values() if spec and key in spec]
        if not parsers:
            if open_ended:
                out[key] = _legacy_value(text)
                continue
            hint = f"expected one of {', '.join(known)}" if known else "they take no --option"
            raise DataError(f"--option {item}: unknown option {key!r} for {who}; {hint}")
        value: Any = None
        for parse in parsers:
            try:
                value = parse(text)
            except (ValueError, TypeError, argparse.ArgumentTypeError) as exc:
                what = getattr(parse, "expected", None)
                msg = f"expected {what}, got {text!r}" if what else str(exc)
                raise DataError(f"--option {item}: {msg}") from exc
        out[key] = value
    return out


_PLUGIN_MODULES: tuple[str, ...] = ("evaluation.routes.filter_methods", "evaluation.routes.thesis_method")


def _load_plugins() -> None:
    import importlib

    for name in _PLUGIN_MODULES:
        importlib.import_module(name)


def _estimates_from_routes(best: np.ndarray) -> np.ndarray:
    steps = np.arange(best.shape[1])
    return best[:, steps, steps]


@register_method("hamming", options={})
def hamming_method(task: EvaluationTask) -> MethodOutput:
    """The published exhaustive route search (Hamming on BSD bits, or Euclidean on embeddings)."""
    embedding = task.tables and len(task.tables) == 1 and task.tables[0].kind == "embedding" and task.observed is None
    t0 = time.perf_counter()
    if not embedding:
        obs = task.bsd_bits("hamming")
        matcher = HammingRouteMatcher(task.graph, turn_threshold=task.turn_threshold)
        best, n_cand = matcher.search_many(obs, task.turns, task.turn_mode)
    else:
        table = task.tables[0]
        obs = task.observations(0)
        assert table.map_values is not None
        ematcher = EmbeddingRouteMatcher(task.graph, table.map_values, turn_threshold=task.turn_threshold)
        n_routes, n_steps = task.routes.shape
        best = np.full((n_routes, n_steps, n_steps), -1, dtype=np.int32)
        n_cand = np.zeros((n_routes, n_steps), dtype=np.int64)
        from tqdm import tqdm

        for r in tqdm(range(n_routes), desc="route search", unit="route", leave=False):
            res = ematcher.search(obs[r], task.turns[r], task.turn_mode)
            best[r] = res.top_routes[:, 0, :]
            n_cand[r] = res.n_candidates
    seconds = time.perf_counter() - t0
    return MethodOutput(estimates=_estimates_from_routes(best), best_routes=best, seconds=seconds,
                        extra={"max_candidates": int(n_cand.max(initial=0))})
