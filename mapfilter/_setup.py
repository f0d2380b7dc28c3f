"""What every filter and matcher shares: validated models, the chain in both orders, evidence per step.

A filter is a graph, a motion model, any number of observation models and any
number of transition models. This module turns them into the arrays the
kernels take, and checks everything a user's model returns: a wrong shape,
NaN or +inf is a :class:`~maps.errors.DataError` naming the model and the
offending value. Composition goes through the model protocols only.

What a model is given one step at a time is checked by the model itself
(:meth:`ObservationModel.check_observation`, :meth:`TransitionModel.check`)
before the belief changes, and anything a model raises on a value (a user's
``ValueError``, ``TypeError`` ...) is a :class:`~maps.errors.DataError` naming
the model and the value: a refused step leaves the filter as it was.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mapfilter._histogram_kernel import check_log_likelihood
from mapfilter._road_kernel import empty_tables, move_mass_per_code
from mapfilter.along_road import (
    ROAD_BYTES_PER_CROSSING,
    ROAD_BYTES_PER_STATE,
    SHARED_SETUPS,
    RoadSetup,
    codes_available,
    road_setup,
)
from mapfilter.joint_codes import JointCodes
from mapfilter.motion import Chain, MotionModel, UniformSuccessors
from maps.errors import DataError
from maps.location_graph import LocationGraph
from maps.memory import release_free_memory
from observation_models.base import Moves, ObservationModel, TransitionModel

#: a start prior on at most this share of the filter states starts on the active set (else the first step is dense)
SMALL_START_SHARE = 0.25
_MAX_JOINT_CODES = 1 << 20  # joint code tables up to this size; beyond, weights are materialised per move
#: with a control input (odometry), states below this share of the largest probability are not moved (speed)
PRUNE = 1e-12
_MODEL_METHODS = {ObservationModel: ("log_likelihood", "simulate"), TransitionModel: ("log_likelihood", "simulate")}


def check_prior(prior: np.ndarray | None, n: int) -> np.ndarray:
    """(N,) normalised prior over graph states (uniform if None)."""
    if prior is None:
        return np.full(n, 1.0 / n)
    p = np.asarray(prior, dtype=np.float64)
    if p.shape != (n,):
        raise DataError(f"prior: expected shape ({n},), got {p.shape}")
    if not np.all(np.isfinite(p)) or np.any(p < 0):
        raise DataError("prior: expected finite non-negative weights")
    total = p.sum()
    if not total > 0:
        raise DataError("prior: sums to zero (no state is possible)")
    return p / total


def _as_list(models: Any) -> list[Any]:
    if models is None:
        return []
    if isinstance(models, (list, tuple)):
        return list(models)
    return [models]


def check_models(models: Any, protocol: type, what: str) -> list[Any]:
    """Models of ``protocol`` (one, a sequence, or None), each checked to implement it."""
    out = _as_list(models)
    for m in out:
        if not isinstance(m, protocol):
            missing = [name for name in _MODEL_METHODS[protocol] if not callable(getattr(m, name, None))]
            hint = f"; missing {', '.join(missing)}" if missing else ""
            raise DataError(f"{what}: {type(m).__name__} is not a {protocol.__module__}.{protocol.__name__} "
                            f"(subclass it and implement {' and '.join(_MODEL_METHODS[protocol])}){hint}")
    return out


def model_name(model: Any) -> str:
    return type(model).__name__


def _shown(value: Any, limit: int = 60) -> str:
    """A value as a short text for a message (JSON-like, cut at ``limit`` characters)."""
    try:
        text = repr(np.asarray(value).tolist()) if isinstance(value, np.ndarray) else repr(value)
    except Exception:  # noqa: BLE001 - a value whose repr fails is still named by its type
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def refusal(what: str, k: int, n: int, model: Any, method: str, value: Any, exc: Exception) -> DataError:
    """The one-line error for a value that model ``k`` of ``n`` refused (or raised on) in ``method``.

    ``what`` is ``observation`` or ``between``; a :class:`DataError` keeps its
    message, any other exception is named with its type (a user's model may
    raise anything).
    """
    where = f"{what} {k + 1} of {n}" if n > 1 else what
    if isinstance(exc, DataError):
        return DataError(f"{where} ({model_name(model)}): {exc}")
    detail = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    if method in ("table", "move_codes"):  # built once from the map, not from a value the user gave
        return DataError(f"{where} ({model_name(model)}): {model_name(model)}.{method} raised {detail}")
    return DataError(f"{where} ({model_name(model)}): {model_name(model)}.{method} refused {_shown(value)} ({detail})")


def call_model(what: str, k: int, n: int, model: Any, method: str, value: Any, *args: Any) -> Any:
    """``model.<method>(value, *args)``, with any exception turned into :func:`refusal`'s one line."""
    try:
        return getattr(model, method)(value, *args)
    except RecursionError as exc:  # a deeply nested value: refused like any other
        raise refusal(what, k, n, model, method, value, exc) from None
    except Exception as exc:  # noqa: BLE001 - a user's model may raise anything on a value it cannot take
        raise refusal(what, k, n, model, method, value, exc) from exc


def checked(values: Any, shape: tuple[int, ...], model: Any, method: str) -> np.ndarray:
    """``values`` as float64 of ``shape``; a DataError naming the model for a wrong shape, NaN or +inf."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{model_name(model)}.{method}: expected numbers, got {type(values).__name__}") from exc
    if arr.shape != shape:
        raise DataError(f"{model_name(model)}.{method}: expected shape {shape}, got {arr.shape}")
    flat = arr.reshape(-1)
    if flat.size == 0 or flat.max() < np.inf:  # a vectorised max is NaN when any entry is: the fast common case
        return arr
    _, i_nan, i_inf = check_log_likelihood(flat)
    if i_nan >= 0:
        raise DataError(f"{model_name(model)}.{method}: returned NaN at index {_index(i_nan, shape)}")
    if i_inf >= 0:
        raise DataError(f"{model_name(model)}.{method}: returned +inf at index {_index(i_inf, shape)} "
                        "(a log-likelihood is at most finite; -inf marks an impossible state)")
    return arr


def _index(flat: int, shape: tuple[int, ...]) -> str:
    """A flat index as the array index it is, in plain integers: ``3`` or ``(2, 5)``."""
    idx = tuple(int(i) for i in np.unravel_index(flat, shape))
    return str(idx[0]) if len(idx) == 1 else str(idx)


def scaled_exp(log_values: np.ndarray) -> tuple[np.ndarray, float]:
    """``exp(log_values - max)`` and that max: likelihoods relative to the best (max 1), no under- or overflow.

    Where every entry is -inf (nothing possible) the result is all 0 and the max 0.
    """
    hi = float(np.max(log_values)) if log_values.size else 0.0
    if not np.isfinite(hi):
        return np.zeros_like(log_values, dtype=np.float64), 0.0
    with np.errstate(over="ignore", under="ignore"):  # -1e308 - 1e308 is -inf: weight 0, as it should be
        return np.exp(log_values - hi), hi


def scaled_exp_rows(log_values: np.ndarray) -> np.ndarray:
    """:func:`scaled_exp` of every row (last axis)."""
    if not log_values.shape[-1]:
        return np.zeros_like(log_values, dtype=np.float64)
    hi = np.max(log_values, axis=-1, keepdims=True)
    ok = np.isfinite(hi)
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        return np.where(ok, np.exp(log_values - np.where(ok, hi, 0.0)), 0.0)


def per_model(values: Any, n_models: int, what: str) -> list[Any]:
    """One value per model: the value itself for one model, else a sequence of ``n_models`` (None = not measured)."""
    if n_models == 1:
        return [values]
    if values is None:
        return [None] * n_models
    if not isinstance(values, (list, tuple)) or len(values) != n_models:
        raise DataError(f"{what}: expected a sequence of {n_models} values (one per model, None where "
                        f"not measured), got {type(values).__name__}")
    return list(values)


def index_dtype(n_values: int) -> np.dtype:
    """The narrowest of uint8, uint16 and int64 that holds the indices ``0 .. n_values - 1``."""
    for dtype in (np.uint8, np.uint16):
        if n_values <= np.iinfo(dtype).max + 1:
            return np.dtype(dtype)
    return np.dtype(np.int64)


def check_class_table(value: Any, n: int, model: Any) -> tuple[np.ndarray, np.ndarray]:
    """A model's :meth:`~observation_models.base.ObservationModel.class_table` as (classes (N,) in the narrowest
    index type of the rows (:func:`index_dtype`), rows (C, K) float64); a DataError naming the model for anything
    else.

    Each dense step reads the class of every state (``lik_at`` of the kernels): a 16-pattern BSD model's classes
    as uint8 instead of int64 took the threaded along-road step at 10⁶ states to 0.95-0.97 of its time and the
    no-U-turn pull to 0.975-0.98 (:mod:`evaluation.benchmarks.bench_class_index`, three runs), and hold one byte
    per state (per lifted state where the chain lifts the map's), not eight."""
    where = f"{model_name(model)}.class_table"
    if not (isinstance(value, tuple) and len(value) == 2):
        raise DataError(f"{where}: expected (classes, rows), got {type(value).__name__}")
    classes = np.asarray(value[0])
    if classes.shape != (n,) or classes.dtype.kind not in "iu":
        raise DataError(f"{where}: expected ({n},) integer classes, got {classes.dtype} of shape {classes.shape}")
    rows = np.asarray(value[1])
    if rows.ndim != 2 or rows.shape[0] < 1 or rows.shape[1] < 1:
        raise DataError(f"{where}: expected (classes, outcomes) rows, got shape {rows.shape}")
    rows = checked(rows, rows.shape, model, "class_table")
    if n and not (0 <= classes.min() and classes.max() < rows.shape[0]):
        raise DataError(f"{where}: classes must lie in 0 .. {rows.shape[0] - 1} (the rows), got "
                        f"{int(classes.min())} .. {int(classes.max())}")
    return classes.astype(index_dtype(rows.shape[0])), rows


class ObservationSetup:
    """The observation models of a filter on one graph: per-step log-likelihoods over graph states.

    A discrete model is held as its table, or, when it gives one, by classes of
    states (:meth:`~observation_models.base.ObservationModel.class_table`): a
    row per class and the class of each state; its (N, K) table is then only
    built when asked for (:meth:`table`).
    """

    def __init__(self, graph: LocationGraph, models: Any) -> None:
        self.graph = graph
        self.models = check_models(models, ObservationModel, "observations")
        n, n_models = graph.n_states, len(self.models)
        self._tables: list[np.ndarray | None] = []
        #: per model: (classes (N,) uint8/uint16/int64, rows (C, K) log-likelihoods) when it is held by classes,
        #: else None
        self.classed: list[tuple[np.ndarray, np.ndarray] | None] = []
        #: per model: how many outcomes it tabulates (None: not discrete)
        self.n_outcomes: list[int | None] = []
        for k, m in enumerate(self.models):
            c = call_model("observation", k, n_models, m, "class_table", graph)
            t = None
            if c is not None:
                c = check_class_table(c, n, m)
            else:
                t = call_model("observation", k, n_models, m, "table", graph)
                if t is not None:
                    t = checked(t, (n, np.shape(t)[1] if np.ndim(t) == 2 else -1), m, "table")
            self.classed.append(c)
            self._tables.append(t)
            self.n_outcomes.append(c[1].shape[1] if c is not None else (None if t is None else t.shape[1]))
        self._tables_t: list[np.ndarray | None] = [None] * n_models
        self._rows_t: list[np.ndarray | None] = [None] * n_models

    def reads_classes(self, k: int) -> bool:
        """Whether a filter reads model ``k``'s likelihood through its classes of states: held by classes, and its
        (K, N) linear table would exceed :data:`SPREAD_CLASSES_BYTES`. Smaller, the filter spreads the table out
        over the states (the numbers of the full table exactly): on unionsquare5k's 5,000 states a row is read 8 %
        faster than a gather through the classes (``bench_filters``, uniform motion, measured)."""
        c = self.classed[k]
        return c is not None and c[1].shape[1] * c[0].shape[0] * 8 > SPREAD_CLASSES_BYTES

    def tabulated(self, k: int) -> bool:
        """Whether model ``k`` is discrete (a table, or classes of states)."""
        return self.n_outcomes[k] is not None

    def table(self, k: int) -> np.ndarray:
        """(N, K) log table of tabulated model ``k`` (built from its classes the first time, when it has them)."""
        if self._tables[k] is None:
            classes, rows = self.classed[k]  # type: ignore[misc]
            self._tables[k] = rows[classes]
        return self._tables[k]  # type: ignore[return-value]

    def table_t(self, k: int) -> np.ndarray:
        """(K, N) contiguous log table of model ``k`` (one row per outcome)."""
        if self._tables_t[k] is None:
            self._tables_t[k] = np.ascontiguousarray(np.asarray(self.table(k)).T)
        return self._tables_t[k]  # type: ignore[return-value]

    def log_rows(self, k: int, codes: Any) -> np.ndarray:
        """(..., N) log-likelihood of the outcomes ``codes`` of tabulated model ``k`` at every state (gathered from
        its classes' rows when it has them, without building the table)."""
        if self.classed[k] is None:
            return self.table_t(k)[codes]
        if self._rows_t[k] is None:
            self._rows_t[k] = np.ascontiguousarray(self.classed[k][1].T)  # type: ignore[index]
        return self._rows_t[k][codes][..., self.classed[k][0]]  # type: ignore[index]

    @property
    def all_tabulated(self) -> bool:
        return bool(self.models) and all(c is not None for c in self.n_outcomes)

    def table_bytes(self, n_states: int) -> int:
        """What a filter with ``n_states`` states holds of these likelihoods: per model held by classes, the class of
        each graph state and of each filter state (int64); per table, the table and the filter's linear copy."""
        n, total = self.graph.n_states, 0
        for k, (c, k_out) in enumerate(zip(self.classed, self.n_outcomes)):
            if c is not None:  # the classes, and the class of each filter state or the rows spread out
                filter_side = (8 * n_states if n_states != n else 0) if self.reads_classes(k) else 8 * k_out * n
                total += 8 * n + filter_side  # type: ignore[operator]
            elif k_out is not None:
                total += TABLE_BYTES_PER_OUTCOME * k_out * n
        return total

    def check(self, observation: Any) -> list[Any]:
        """One checked observation per model (None where nothing was observed), by each model's
        :meth:`~observation_models.base.ObservationModel.check_observation`; a refusal names the model."""
        n = len(self.models)
        return [None if v is None else call_model("observation", k, n, m, "check_observation", v)
                for k, (m, v) in enumerate(zip(self.models, per_model(observation, n, "observation")))]

    def code(self, k: int, observation: Any) -> int:
        """The outcome code of a checked observation of tabulated model ``k`` (a refusal names the model)."""
        m, n_codes = self.models[k], self.n_outcomes[k]
        code = call_model("observation", k, len(self.models), m, "encode", observation)
        try:
            c = int(np.asarray(code).reshape(-1)[0])
        except (TypeError, ValueError, IndexError) as exc:
            raise refusal("observation", k, len(self.models), m, "encode", observation, exc) from exc
        if not 0 <= c < n_codes:
            raise refusal("observation", k, len(self.models), m, "encode", observation,
                          DataError(f"outcome code {c} outside the table's 0 .. {n_codes - 1}"))
        return c

    def log_likelihood(self, observation: Any) -> np.ndarray:
        """(N,) summed log-likelihood of one step's observation(s) (zeros when nothing is observed).

        Each observation is first checked by its model; anything a model
        raises is a :class:`DataError` naming it.
        """
        n = self.graph.n_states
        total = None
        for k, (m, obs) in enumerate(zip(self.models, self.check(observation))):
            if obs is None:
                continue
            if self.tabulated(k):
                ll = self.log_rows(k, self.code(k, obs))
            else:
                ll = checked(call_model("observation", k, len(self.models), m, "log_likelihood", obs, self.graph),
                             (n,), m, "log_likelihood")
            total = ll if total is None else total + ll
        return np.zeros(n) if total is None else total

    def log_likelihood_many(self, batch: list[Any], routes: Any, step: int, n_routes: int) -> np.ndarray:
        """(R, N) summed log-likelihoods of the observations of ``routes`` at ``step``."""
        n = self.graph.n_states
        total = np.zeros((n_routes, n))
        for k, (m, b) in enumerate(zip(self.models, batch)):
            part = m.select(b, routes, step)
            if self.tabulated(k):
                total += self.log_rows(k, np.asarray(m.encode(part), dtype=np.int64).reshape(n_routes))
            else:
                total += checked(m.log_likelihood_many(part, self.graph), (n_routes, n), m, "log_likelihood_many")
        return total

    def check_batch(self, batch: Any) -> tuple[list[Any], int, int]:
        """Observations of R routes × L steps: one batch per model (a list when several); returns them, R, L."""
        parts = per_model(batch, len(self.models), "observations")
        shapes = {m.batch_shape(b) for m, b in zip(self.models, parts)}
        if len(shapes) != 1:
            raise DataError(f"observations: the models' batches disagree in (routes, steps): {sorted(shapes)}")
        n_routes, n_steps = shapes.pop()
        if n_routes < 1 or n_steps < 1:
            raise DataError("observations: expected at least one route and one step")
        return parts, n_routes, n_steps


def _rows_ascending(values: np.ndarray, indptr: np.ndarray) -> bool:
    """True when ``values`` never decrease within any CSR row."""
    if values.size < 2:
        return True
    step_down = np.diff(values.astype(np.int64)) < 0
    row_start = np.zeros(values.size, dtype=bool)
    row_start[indptr[1:-1][indptr[1:-1] < values.size]] = True
    return not np.any(step_down & ~row_start[1:])


def model_groups(models: Sequence[Any]) -> dict[str, list[int]]:
    """Indices of the evidence models and of the conditional ones (control inputs, normalised per state)."""
    return {"evidence": [k for k, m in enumerate(models) if not m.conditional],
            "conditional": [k for k, m in enumerate(models) if m.conditional]}


class TransitionSetup:
    """The transition models of a filter on one chain: per-step weights of every transition.

    Models with move codes are joined into one code per transition and group
    (evidence / conditional), so a step needs one small table per group; a
    model without codes makes its group a table of one weight per transition.
    """

    def __init__(self, chain: Chain, models: Any) -> None:
        self.chain = chain
        self.models = check_models(models, TransitionModel, "transitions")
        n_t = chain.n_transitions
        self.n_codes: list[int] = []
        codes: list[np.ndarray | None] = []
        for k, m in enumerate(self.models):
            c = call_model("between", k, len(self.models), m, "move_codes", chain.moves)
            if c is not None:
                c = np.asarray(c)
                if c.shape != (n_t,) or c.dtype.kind not in "iu" or (n_t and c.min() < 0):
                    raise DataError(f"{model_name(m)}.move_codes: expected {n_t} non-negative integers, "
                                    f"got {c.dtype} {c.shape}")
            codes.append(c)
            self.n_codes.append(int(c.max()) + 1 if c is not None and n_t else 1)
        self.groups = model_groups(self.models)
        self.fwd: dict[str, np.ndarray] = {}
        self.pull: dict[str, np.ndarray] = {}
        self.coded: dict[str, bool] = {}
        #: each coded group's joint codes (:class:`~mapfilter.joint_codes.JointCodes`)
        self.layout: dict[str, JointCodes] = {}
        for g, ks in self.groups.items():
            layout = None
            if all(codes[k] is not None for k in ks):
                group_codes = [codes[k] for k in ks]
                layout = JointCodes.of_moves([self.n_codes[k] for k in ks], [group_codes], _MAX_JOINT_CODES)
            self.coded[g] = layout is not None
            if layout is not None:
                self.layout[g] = layout
                self.fwd[g] = layout.encode(group_codes, n_t).astype(np.int32)
            else:
                self.fwd[g] = np.arange(n_t, dtype=np.int32)
        self.has_conditional = bool(self.groups["conditional"])
        # codes ascending within each source's row (odometry: moves sorted by length) let kernels stop at the
        # last code of non-zero weight
        self.cond_sorted = bool(self.coded["conditional"] and self.has_conditional
                                and _rows_ascending(self.fwd["conditional"], chain.indptr))

    @classmethod
    def for_codes(cls, chain: Chain, models: list[Any], n_codes: Sequence[int], layout: dict[str, JointCodes],
                  cond_sorted: bool) -> TransitionSetup:
        """The setup of moves held elsewhere (the along-road motion's, whose tables hold the joint codes): every
        group coded with ``n_codes`` codes per model, joined as ``layout`` says; no per-transition arrays."""
        self = cls.__new__(cls)
        self.chain, self.models, self.n_codes = chain, models, [int(c) for c in n_codes]
        self.groups = model_groups(models)
        empty = np.zeros(0, dtype=np.int32)
        self.fwd = {g: empty for g in self.groups}
        self.pull = {g: empty for g in self.groups}
        self.coded = {g: True for g in self.groups}
        self.layout = dict(layout)
        self.has_conditional = bool(self.groups["conditional"])
        self.cond_sorted = bool(cond_sorted and self.has_conditional)
        return self

    def table_size(self, group: str) -> int:
        """Entries of a step's table of ``group`` (a table of ones when nothing is measured has this many)."""
        if self.coded[group]:
            return self.layout[group].size
        return int(self.fwd[group].max(initial=0)) + 1

    def pull_order(self) -> np.ndarray:
        """Permutation of the transitions into pull order: by destination, then by conditional code."""
        c = self.chain
        if self.cond_sorted:
            return np.lexsort((self.fwd["conditional"], c.indices))
        return np.argsort(c.indices, kind="stable")

    def set_pull_order(self, order: np.ndarray) -> None:
        """The codes of every group in pull order (for the materialised groups: the permutation itself)."""
        for g in self.groups:
            self.pull[g] = self.fwd[g][order] if self.coded[g] else order.astype(np.int32)

    def measurements(self, between: Any) -> list[Any]:
        """One checked measurement per model (None where not measured); a refusal names the model."""
        n = len(self.models)
        vals = per_model(between, n, "between")
        return [None if v is None else call_model("between", k, n, m, "check", v)
                for k, (m, v) in enumerate(zip(self.models, vals))]

    def log_tables(self, measured: Sequence[Any]) -> dict[str, np.ndarray]:
        """Per group, the log weight of each code (coded groups) or of each transition (others)."""
        out: dict[str, np.ndarray] = {}
        moves = self.chain.moves
        for g, ks in self.groups.items():
            if self.coded[g]:
                parts = [np.zeros(self.n_codes[k]) if measured[k] is None else
                         checked(call_model("between", k, len(self.models), self.models[k], "code_log_likelihood",
                                            measured[k], self.n_codes[k]), (self.n_codes[k],), self.models[k],
                                 "code_log_likelihood") for k in ks]
                out[g] = self.layout[g].table(parts)
            else:
                tab = np.zeros(self.chain.n_transitions)
                for k in ks:
                    if measured[k] is None:
                        continue
                    m = self.models[k]
                    tab = tab + checked(call_model("between", k, len(self.models), m, "log_likelihood", measured[k],
                                                   moves), (len(moves),), m, "log_likelihood")
                out[g] = tab
        return out

    def log_tables_many(self, batches: Sequence[Any] | None, model_rows: Any, n_rows: int, n_meas: int
                        ) -> dict[str, np.ndarray]:
        """Per group, (n_rows, n_meas, C) log tables of a chunk of routes' measurements (batch per model)."""
        moves = self.chain.moves
        out: dict[str, np.ndarray] = {}
        flat: list[np.ndarray | None] = []
        for k, m in enumerate(self.models):
            b = None if batches is None else batches[k]
            if b is None:
                flat.append(None)
                continue
            part = np.asarray(m.select(b, model_rows))
            flat.append(m.check_many(part.reshape((n_rows * n_meas,) + part.shape[2:])))
        n_flat = n_rows * n_meas
        for g, ks in self.groups.items():
            if self.coded[g]:
                parts = [np.zeros((n_flat, self.n_codes[k])) if flat[k] is None else
                         checked(self.models[k].code_log_likelihood_many(flat[k], self.n_codes[k]),
                                 (n_flat, self.n_codes[k]), self.models[k], "code_log_likelihood_many") for k in ks]
                tab = self.layout[g].table_many(parts, n_flat)
            else:
                tab = np.zeros((n_flat, self.chain.n_transitions))
                for k in ks:
                    if flat[k] is None:
                        continue
                    m = self.models[k]
                    for i, v in enumerate(flat[k]):  # type: ignore[arg-type]
                        tab[i] += checked(m.log_likelihood(v, moves), (len(moves),), m, "log_likelihood")
            out[g] = tab.reshape(n_rows, n_meas, -1)
        return out


#: bytes of a filter's chain and setup per filter state (loc, start flags and weights, both row pointers) and
#: per transition at the build's peak (targets, weights, moves, pull order and codes, the sort's temporaries);
#: measured with tracemalloc on synthetic cities of 10⁵ states (est / peak 1.1-1.3;
#: tests/test_filters_active.py checks the estimate stays above)
SETUP_BYTES_PER_STATE = 48
SETUP_BYTES_PER_TRANSITION = 110
SETUP_FIXED_BYTES = 1 << 20  # Python objects and small arrays, whatever the map
#: a model held by classes of states is read through them when its (K, N) linear table would take more than this;
#: below, a filter spreads the table out over the states (:meth:`ObservationSetup.reads_classes`)
SPREAD_CLASSES_BYTES = 32 << 20
#: per graph state and outcome of a tabulated observation model: its log table and the filter's linear copy (an
#: upper bound, counted before the models are asked: a model held by classes of states takes 8 B per state)
TABLE_BYTES_PER_OUTCOME = 16


def _table_bytes(graph: LocationGraph, obs: ObservationSetup | None, n_states: int) -> int:
    """What the filter holds of its observation models' likelihoods (without ``obs``: one 16-outcome table)."""
    if obs is None:
        return TABLE_BYTES_PER_OUTCOME * 16 * graph.n_states
    return obs.table_bytes(n_states)


def check_setup_memory(graph: LocationGraph, motion: Any, extra_per_state: float, what: str,
                       obs: ObservationSetup | None = None) -> int:
    """Refuse (a :class:`DataError` with the estimate) a filter whose chain and arrays exceed the memory available.

    Called before the chain is built: the motion model's
    :meth:`~mapfilter.motion.MotionModel.size_estimate` gives its size, and
    ``obs`` what the likelihoods take (:meth:`ObservationSetup.table_bytes`;
    without it, 256 B per graph state: a 16-outcome table and its linear copy).
    """
    from maps.memory import check_filter_memory

    estimate = getattr(motion, "size_estimate", None)
    n_states, n_transitions = estimate(graph) if callable(estimate) else (graph.n_states, graph.n_edges)
    return check_filter_memory(int(n_states), int(n_transitions), SETUP_BYTES_PER_STATE + extra_per_state,
                               SETUP_BYTES_PER_TRANSITION, f"{what} with {motion!r}",
                               fixed=_table_bytes(graph, obs, int(n_states)) + SETUP_FIXED_BYTES)


def check_road_memory(graph: LocationGraph, motion: Any, size: tuple[int, int], extra_per_state: float,
                      what: str, obs: ObservationSetup | None = None) -> int:
    """:func:`check_setup_memory` for the along-road moves of ``motion``: ``size`` (states, crossing moves)."""
    from maps.memory import check_filter_memory

    n_states, n_crossing = size
    return check_filter_memory(int(n_states), int(n_crossing), ROAD_BYTES_PER_STATE + extra_per_state,
                               ROAD_BYTES_PER_CROSSING, f"{what} with {motion!r} along the roads",
                               fixed=_table_bytes(graph, obs, int(n_states)) + SETUP_FIXED_BYTES)


class FilterSetup:
    """Graph, motion chain (forward and pull order) or along-road moves, start prior, observation and transition
    setups.

    With ``along_road`` (the histogram filter) a motion that groups its moves
    along the roads (:meth:`~mapfilter.motion.MotionModel.road_moves`) is
    stepped that way when every transition model has move codes; the chain is
    then the identity over graph states with no transitions of its own, and
    :attr:`road` holds the moves (:class:`~mapfilter.along_road.RoadSetup`).
    """

    def __init__(self, graph: LocationGraph, motion: MotionModel | None, observations: Any, transitions: Any,
                 prior: np.ndarray | None, extra_per_state: float = 0.0, what: str = "filter",
                 along_road: bool = False) -> None:
        if not isinstance(graph, LocationGraph):
            raise DataError(f"graph: expected a LocationGraph, got {type(graph).__name__}")
        self.graph = graph
        self.motion = motion if motion is not None else UniformSuccessors()
        if not callable(getattr(self.motion, "chain", None)):
            raise DataError(f"motion: {type(self.motion).__name__} is not a mapfilter.motion.MotionModel")
        self.jump = float(getattr(self.motion, "jump_probability", 0.0))
        models = check_models(transitions, TransitionModel, "transitions")
        self.road: RoadSetup | None = None
        self.road_shared = False
        #: how the motion is stepped: "along the roads" or "pairs" (with why, where along the roads was possible)
        self.representation = "pairs"
        road_size = self._road_size(graph, models) if along_road else None
        # the observation models first: held by classes of states, a BSD model takes 8 B per state, not 256
        self.obs = ObservationSetup(graph, observations)
        if road_size is not None:
            groups = model_groups(models)
            key = SHARED_SETUPS.key(self.motion, models, groups, _MAX_JOINT_CODES)
            self.road = SHARED_SETUPS.get(graph, key)
            #: whether the along-road tables are another filter's (the same graph, motion and models' codes)
            self.road_shared = self.road is not None
            # tables another filter holds are not allocated again: only the per-state part is checked then
            size = (road_size[0], 0) if self.road_shared else road_size
            self.memory_estimate = check_road_memory(graph, self.motion, size, extra_per_state, what, self.obs)
            if self.road is None:
                self.road = road_setup(graph, self.motion.road_moves(graph), models, groups, _MAX_JOINT_CODES)
                if self.road is not None:
                    SHARED_SETUPS.put(graph, key, self.road)
                    release_free_memory(graph.n_states)  # the build's scratch (crossings in both orders), freed in pieces
            self.representation = ("along the roads" if self.road is not None else
                                   "pairs (the transition models' joint codes exceed the along-road tables)")
        elif along_road and callable(getattr(self.motion, "road_size_estimate", None)) \
                and self.motion.road_size_estimate(graph) is not None:
            self.representation = "pairs (a transition model has no move codes)"
        if self.road is not None:
            self._along_road(graph, models)
        else:
            self.memory_estimate = check_setup_memory(graph, self.motion, extra_per_state, what, self.obs)
            self._pairwise(graph, models)
        # filter states in order of their graph state (MotionModel.chain numbers them so): a large lifted chain
        # then sums its marginal in chunks of graph states on every thread
        self.loc_ascending = self.chain.in_location_order
        self.road_tables = self.road.tables if self.road is not None else empty_tables()
        self.prune = PRUNE if self.trans.has_conditional else 0.0
        self.reset_prior(prior)

    def _road_size(self, graph: LocationGraph, models: list[Any]) -> tuple[int, int] | None:
        """(states, crossing moves) of the motion's along-road moves when the filter can step them, else None."""
        estimate = getattr(self.motion, "road_size_estimate", None)
        size = estimate(graph) if callable(estimate) else None
        if size is None or not codes_available(models, graph):
            return None
        return size

    def _pairwise(self, graph: LocationGraph, models: list[Any]) -> None:
        c = self.chain = self.motion.chain(graph)
        self.trans = TransitionSetup(c, models)
        # the reversed chain (transitions into each filter state), for pull-style prediction
        src = np.repeat(np.arange(c.n_states, dtype=np.int32), np.diff(c.indptr))
        order = self.trans.pull_order()
        counts = np.bincount(c.indices, minlength=c.n_states)
        # int32 row pointers where they fit: 4 bytes less to stream per state in every dense step
        ptr_type = np.int32 if c.n_transitions < 2**31 - 1 else np.int64
        self.pred_indptr = np.concatenate([[0], np.cumsum(counts)]).astype(ptr_type)
        self.pred_src = src[order]
        self.w_fwd = np.ascontiguousarray(c.weight, dtype=np.float64)
        self.w_pull = self.w_fwd[order]
        self.trans.set_pull_order(order)

    def _along_road(self, graph: LocationGraph, models: list[Any]) -> None:
        """The identity chain (no transitions of its own: the road tables hold them) and its empty arrays."""
        assert self.road is not None
        n = graph.n_states
        empty_moves = Moves(graph, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0, np.float32))
        self.chain = Chain(loc=np.arange(n, dtype=np.int64), start=np.ones(n, dtype=bool),
                           indptr=np.zeros(n + 1, dtype=np.int64), indices=np.zeros(0, dtype=np.int64),
                           weight=np.zeros(0), moves=empty_moves)
        self.trans = TransitionSetup.for_codes(self.chain, models, self.road.n_codes, self.road.layout,
                                               self.road.cond_sorted)
        self.pred_indptr = np.zeros(n + 1, dtype=np.int32)
        self.pred_src = np.zeros(0, dtype=np.int32)
        self.w_fwd = np.zeros(0)
        self.w_pull = np.zeros(0)

    def reset_prior(self, prior: np.ndarray | None) -> None:
        self.prior = check_prior(prior, self.graph.n_states)
        start = self.chain.lift_prior(self.prior)
        if not start.sum() > 0:
            raise DataError("prior: no start state of the motion model has prior weight")
        self.start = start / start.sum()
        # the start prior over graph states (for the prior-mean likelihood of the background) and its support
        # when small (a first step on the active set)
        self.start_graph = self.start if self.identity else np.bincount(self.chain.loc, weights=self.start,
                                                                        minlength=self.graph.n_states)
        support = np.flatnonzero(self.start)
        small = support.size <= SMALL_START_SHARE * self.chain.n_states
        self.start_idx = support.astype(np.int32) if small else np.zeros(0, dtype=np.int32)
        # the prior-spread walker's move mass per evidence code (coded evidence): Σ start[src] · w over each code's
        # moves, so the background's share surviving a step's evidence table ``ev`` is ``ev @ ev_mass``
        if self.road is not None and self.trans.groups["evidence"]:
            self.ev_mass = move_mass_per_code(self.road.tables, self.start, self.trans.table_size("evidence"))
        elif self.trans.coded["evidence"] and self.trans.groups["evidence"]:
            src_w = np.repeat(self.start, np.diff(self.chain.indptr)) * self.w_fwd
            self.ev_mass = np.bincount(self.trans.fwd["evidence"], weights=src_w,
                                       minlength=int(self.trans.fwd["evidence"].max(initial=0)) + 1)
        else:
            self.ev_mass = np.zeros(0)  # uncoded evidence: bounded by 1 (the tables' maximum)
        self.prior_version = getattr(self, "prior_version", -1) + 1

    @property
    def loc_members(self) -> tuple[np.ndarray, np.ndarray]:
        """The filter states of each graph state, CSR (``ptr`` (N+1,), ``members`` (S,)): a graph state's
        probability sums theirs (built on first use; empty for a first-order chain)."""
        if getattr(self, "_loc_members", None) is None:
            if self.identity:
                self._loc_members = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
            else:
                loc = self.chain.loc
                counts = np.bincount(loc, minlength=self.graph.n_states)
                self._loc_members = (np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
                                     np.argsort(loc, kind="stable").astype(np.int64))
        return self._loc_members

    @property
    def identity(self) -> bool:
        """Filter states are the graph states (a first-order chain)."""
        return self.chain.n_states == self.graph.n_states
