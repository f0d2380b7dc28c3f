"""Turn codes observed between consecutive locations: a transition model.

A turn is observed between two observations: ``binary`` (0 none, 1 turn,
``|Δheading| > threshold``) or ``lr`` (0 none, 1 left, 2 right). The model
says how likely the observed code is given the code of the move made (from
the heading change along it): ``1 - eps`` when they agree, ``eps`` spread
over the other codes; ``eps = 0`` is the hard constraint of the published
route search.
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import Any

import numpy as np

from maps.errors import DataError
from maps.turns import PUBLISHED_THRESHOLD_DEG, TURN_CLASSES, classify_turns
from observation_models.base import Moves, TransitionModel
from observation_models.parameters import FreeParameter
from observation_models.values import is_real, real, shown


class TurnModel(TransitionModel):
    """``P(observed turn code | code of the move)`` with error rate ``eps``.

    Parameters
    ----------
    mode
        ``"binary"`` or ``"lr"``.
    eps
        Probability that the observed code is wrong, in [0, 1); 0 = hard constraint.
    threshold
        Degrees; a turn is ``|Δheading| > threshold`` (published: 30).

    Examples
    --------
    >>> import numpy as np
    >>> tm = TurnModel("binary", eps=0.1)
    >>> np.exp(tm.log_table()).round(2)
    array([[0.9, 0.1],
           [0.1, 0.9]])
    """

    consumes = "turn code (int): binary 0 none / 1 turn, or lr 0 none / 1 left / 2 right"

    def free_parameters(self) -> tuple[FreeParameter, ...]:
        """The error rate, searched up to where the code says nothing: ``(C - 1) / C`` for C codes (binary 1/2,
        lr 2/3; a larger rate makes the code point away from the move made)."""
        c = self.n_classes
        return (FreeParameter("eps", 0.0, 0.999, search=(1e-6, (c - 1) / c)),)

    def __init__(self, mode: str = "binary", eps: float = 0.0, threshold: float = PUBLISHED_THRESHOLD_DEG) -> None:
        if not isinstance(mode, str) or mode not in TURN_CLASSES:
            raise DataError(f"turn mode: expected one of {sorted(TURN_CLASSES)}, got {shown(mode)}")
        eps = real(eps, "turn eps", "an error rate in [0, 1)", lambda v: 0.0 <= v < 1.0)
        threshold = real(threshold, "turn threshold", "degrees in [0, 180)", lambda v: 0.0 <= v < 180.0)
        self.mode, self.eps, self.threshold = mode, eps, threshold
        self.n_classes = TURN_CLASSES[mode]
        c = self.n_classes
        p = np.full((c, c), self.eps / (c - 1))
        np.fill_diagonal(p, 1.0 - self.eps)
        with np.errstate(divide="ignore"):
            self._log_table = np.log(p)
        self._log_table.flags.writeable = False

    def log_table(self) -> np.ndarray:
        """(C, C) ``log P(observed = i | move code = j)``; -inf off the diagonal when eps = 0."""
        return self._log_table

    def codes_of(self, heading_change_deg: np.ndarray) -> np.ndarray:
        """Turn codes of signed heading changes (degrees)."""
        return classify_turns(np.asarray(heading_change_deg), self.mode, self.threshold).astype(np.int64)

    def check(self, measurement: Any) -> np.ndarray:
        """Validate one observed turn code (an integer, not ``true``/``false``); raise :class:`DataError` otherwise."""
        if not is_real(measurement):
            raise DataError(f"turn: expected an integer code 0..{self.n_classes - 1} for mode {self.mode!r}, "
                            f"got {shown(measurement)}")
        return self._codes(measurement)

    def _codes(self, measurement: Any) -> np.ndarray:
        arr = np.asarray(measurement)
        if arr.dtype.kind not in "biuf":
            raise DataError(f"turn: expected integer codes, got {arr.dtype}")
        if arr.dtype.kind == "f" and np.isnan(arr).any():
            raise DataError("turn: contains NaN")
        if not np.all((arr >= 0) & (arr < self.n_classes) & (arr == np.round(arr))):
            raise DataError(f"turn: expected codes in 0..{self.n_classes - 1} for mode {self.mode!r}, "
                            f"got {np.unique(arr)[:5].tolist()}")
        return arr.astype(np.int64)

    def check_many(self, measurements: Any) -> np.ndarray:
        return self._codes(measurements)

    def move_codes_key(self) -> Hashable | None:
        """The mode and threshold, all the codes depend on (None for a subclass, which may code otherwise)."""
        return None if type(self) is not TurnModel else (TurnModel, self.mode, self.threshold)

    def move_codes(self, moves: Moves) -> np.ndarray:
        return self.codes_of(moves.heading_change_deg)

    def code_log_likelihood(self, measurement: Any, n_codes: int) -> np.ndarray:
        return self.code_log_likelihood_many(np.atleast_1d(self.check(measurement)), n_codes)[0]

    def code_log_likelihood_many(self, measurements: np.ndarray, n_codes: int) -> np.ndarray:
        rows = self._log_table[np.asarray(measurements, dtype=np.int64)][:, :n_codes]  # codes beyond never occur
        return np.concatenate([rows, np.full((rows.shape[0], max(n_codes - rows.shape[1], 0)), -np.inf)], axis=1)

    def log_likelihood(self, measurement: Any, moves: Moves) -> np.ndarray:
        return self._log_table[int(self.check(measurement))][self.move_codes(moves)]

    def simulate(self, moves: Moves, rng: np.random.Generator) -> np.ndarray:
        """Observed codes along the true moves: the move's code, wrong with probability ``eps``."""
        true = self.move_codes(moves)
        if self.eps == 0.0:
            return true
        wrong = rng.random(true.shape) < self.eps
        other = (true + 1 + rng.integers(0, self.n_classes - 1, true.shape)) % self.n_classes
        return np.where(wrong, other, true)

    def __repr__(self) -> str:
        return f"TurnModel({self.mode!r}, eps={self.eps:g}, threshold={self.threshold:g})"
