"""Runs of classifier errors: a transition model over consecutive observed bits.

A CNN that misreads a street at one panorama tends to misread it at the next:
on StreetLearn the error rate of a bit after an error is about twice its rate
after a correct reading. A per-state observation model treats the readings as
independent given the states, and so over-counts a run of identical wrong
bits. Under a first-order Markov chain of errors per bit, the likelihood of a
path factorises exactly into the per-state term ``P(o_t | m_t)`` and, per
move ``s_{t-1} → s_t``, the correction

    r = Π_k P(e_{t,k} | e_{t-1,k}) / P(e_{t,k}),   e = observed bit XOR map bit,

which depends on the two states' map bits and the two observed patterns: the
measurement between observations is the pair of observed patterns, the move's
code the pair of map patterns (16 × 16 each).

The chain is counted on a calibration area; beside a tempered bits' model its
log-likelihood takes an ``exponent`` of its own, fitted through the filter
like any tempering (a counted chain carried to another area over-states or
under-states the runs there, and the independent model it corrects is itself
tempered).
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import Any

import numpy as np

from maps.descriptors import PATTERN_BITS, bsd_codes
from maps.errors import DataError
from observation_models.base import Moves, TransitionModel
from observation_models.parameters import FreeParameter
from observation_models.values import real

_BITS = PATTERN_BITS.astype(np.int64)  # (16, 4) bits of each code


def pair_codes(observed_bits: np.ndarray) -> np.ndarray:
    """(L-1,) measurement codes ``16 · code(o_{t-1}) + code(o_t)`` of an (L, 4) sequence of observed bits."""
    codes = np.asarray(bsd_codes(observed_bits), dtype=np.int64)
    return 16 * codes[:-1] + codes[1:]


class BitErrorRunModel(TransitionModel):
    """Per-bit Markov chain of classifier errors, as a per-move correction to an independent bit model.

    Parameters
    ----------
    p_after_error, p_after_correct
        (4,) probability that bit k is wrong given that it was wrong / right at the previous observation.
    p_error
        (4,) marginal error rate of bit k (the independent model's), the denominator of the correction.
    exponent
        Power of the correction's likelihood, in (0, 1] (1: the chain as counted).

    Examples
    --------
    >>> m = BitErrorRunModel([0.2] * 4, [0.1] * 4, [0.12] * 4)
    >>> round(float(m.ratio[0, 1, 1]), 3)  # bit 0 wrong twice running: 0.2 / 0.12
    1.667
    """

    consumes = "pair code 16·code(previous observed bits) + code(observed bits), 0..255"
    FREE_PARAMETERS = (FreeParameter("exponent", 1e-3, 1.0, search=(0.01, 1.0), rescale_power=1.0),)

    def __init__(self, p_after_error: Any, p_after_correct: Any, p_error: Any, exponent: float = 1.0) -> None:
        arrs = [np.asarray(v, dtype=np.float64).reshape(-1) for v in (p_after_error, p_after_correct, p_error)]
        for name, a in zip(("p_after_error", "p_after_correct", "p_error"), arrs):
            if a.shape != (4,) or not np.all((a > 0) & (a < 1)):
                raise DataError(f"BitErrorRunModel: {name} must be 4 probabilities in (0, 1), got {a.tolist()}")
        self.p_after_error, self.p_after_correct, self.p_error = arrs
        self.exponent = real(exponent, "BitErrorRunModel exponent", "a power in (0, 1]", lambda v: 0.0 < v <= 1.0)
        # ratio[k, e_prev, e_now] = P(e_now | e_prev) / P(e_now)
        cond = np.stack([np.stack([1 - self.p_after_correct, self.p_after_correct], axis=1),
                         np.stack([1 - self.p_after_error, self.p_after_error], axis=1)], axis=1)  # (4, 2, 2)
        marg = np.stack([1 - self.p_error, self.p_error], axis=1)[:, None, :]
        self.ratio = cond / marg
        # log table[measurement pair, move pair]
        obs_prev, obs_now = _BITS[np.arange(256) // 16], _BITS[np.arange(256) % 16]  # (256, 4)
        e_prev = obs_prev[:, None, :] ^ obs_prev[None, :, :]  # observed pair × map pair, per bit (same split)
        e_now = obs_now[:, None, :] ^ obs_now[None, :, :]
        k = np.arange(4)
        self._log_table = self.exponent * np.log(self.ratio[k, e_prev, e_now]).sum(axis=2)
        self._log_table.flags.writeable = False

    @classmethod
    def fit(cls, map_pairs: np.ndarray, observed_pairs: np.ndarray, smoothing: float = 1.0,
            exponent: float = 1.0) -> BitErrorRunModel:
        """Count the chain on (P, 2, 4) map bits and observed bits of consecutive observations (a calibration
        area); ``exponent`` as the constructor's."""
        m, o = np.asarray(map_pairs, dtype=np.int64), np.asarray(observed_pairs, dtype=np.int64)
        if m.shape != o.shape or m.ndim != 3 or m.shape[1:] != (2, 4):
            raise DataError(f"BitErrorRunModel.fit: expected two (P, 2, 4) arrays, got {m.shape} and {o.shape}")
        e = m ^ o
        prev, now = e[:, 0], e[:, 1]
        after_err = (np.sum(now * prev, axis=0) + smoothing) / (np.sum(prev, axis=0) + 2 * smoothing)
        after_ok = (np.sum(now * (1 - prev), axis=0) + smoothing) / (np.sum(1 - prev, axis=0) + 2 * smoothing)
        marginal = (np.sum(now, axis=0) + smoothing) / (now.shape[0] + 2 * smoothing)
        return cls(after_err, after_ok, marginal, exponent)

    def check(self, measurement: Any) -> np.ndarray:
        arr = np.asarray(measurement)
        if arr.dtype.kind not in "biuf" or (arr.dtype.kind == "f" and not np.all(np.isfinite(arr))):
            raise DataError(f"bit pair: expected integer codes 0..255, got {arr.dtype}")
        if not np.all((arr >= 0) & (arr < 256) & (arr == np.round(arr))):
            raise DataError(f"bit pair: expected codes in 0..255, got {np.unique(arr)[:5].tolist()}")
        return arr.astype(np.int64)

    def check_many(self, measurements: Any) -> np.ndarray:
        return self.check(measurements)

    def move_codes_key(self) -> Hashable | None:
        """One for all: codes are the map's bits at both ends (None for a subclass, which may code otherwise)."""
        return None if type(self) is not BitErrorRunModel else (BitErrorRunModel,)

    def move_codes(self, moves: Moves) -> np.ndarray:
        bsd = moves.graph.bsd
        return 16 * np.asarray(bsd_codes(bsd[moves.src]), dtype=np.int64) + np.asarray(bsd_codes(bsd[moves.dst]),
                                                                                       dtype=np.int64)

    def code_log_likelihood(self, measurement: Any, n_codes: int) -> np.ndarray:
        return self.code_log_likelihood_many(np.atleast_1d(self.check(measurement)), n_codes)[0]

    def code_log_likelihood_many(self, measurements: np.ndarray, n_codes: int) -> np.ndarray:
        return self._log_table[np.asarray(measurements, dtype=np.int64)][:, :n_codes]

    def log_likelihood(self, measurement: Any, moves: Moves) -> np.ndarray:
        return self._log_table[int(self.check(measurement))][self.move_codes(moves)]

    def simulate(self, moves: Moves, rng: np.random.Generator) -> np.ndarray:
        """Pair codes along the true moves: the first reading wrong at the marginal rate, the second by the chain
        (the chain as counted: the exponent tempers the filter's likelihood, not the sensor)."""
        bsd = moves.graph.bsd.astype(np.int64)
        src, dst = bsd[moves.src], bsd[moves.dst]
        e_prev = (rng.random(src.shape) < self.p_error).astype(np.int64)
        p_now = np.where(e_prev == 1, self.p_after_error, self.p_after_correct)
        e_now = (rng.random(dst.shape) < p_now).astype(np.int64)
        codes_prev = np.asarray(bsd_codes(src ^ e_prev), dtype=np.int64)
        codes_now = np.asarray(bsd_codes(dst ^ e_now), dtype=np.int64)
        return 16 * codes_prev + codes_now

    def __repr__(self) -> str:
        r = np.round
        return (f"BitErrorRunModel(p_after_error={r(self.p_after_error, 3).tolist()}, "
                f"p_after_correct={r(self.p_after_correct, 3).tolist()}, p_error={r(self.p_error, 3).tolist()}"
                + (f", exponent={self.exponent:.6g})" if self.exponent != 1.0 else ")"))
