"""The bits' error-run transition model: its table, its fit and its simulation agree."""

from __future__ import annotations

import numpy as np
import pytest

from maps.descriptors import PATTERN_BITS, bsd_codes
from maps.errors import DataError
from maps.synthetic import synthetic_city
from observation_models.base import Moves
from observation_models.bit_errors import BitErrorRunModel, pair_codes


def _moves(g, n):
    src = np.repeat(np.arange(g.n_states), np.diff(g.succ_indptr))[:n]
    dst = g.succ_indices[:n].astype(np.int64)
    return Moves(g, src, dst, np.full(src.size, 10.0))


def test_fit_recovers_the_chain_from_its_own_simulation():
    g = synthetic_city(seed=1)
    truth = BitErrorRunModel([0.4, 0.3, 0.35, 0.25], [0.1, 0.05, 0.12, 0.08], [0.14, 0.07, 0.16, 0.1])
    moves = _moves(g, 4000)
    rng = np.random.default_rng(0)
    codes = np.concatenate([truth.simulate(moves, rng) for _ in range(15)])
    observed = np.stack([PATTERN_BITS[codes // 16], PATTERN_BITS[codes % 16]], axis=1)
    maps = np.tile(np.stack([g.bsd[moves.src], g.bsd[moves.dst]], axis=1), (15, 1, 1))
    fitted = BitErrorRunModel.fit(maps, observed)
    assert np.allclose(fitted.p_after_error, truth.p_after_error, atol=0.03)
    assert np.allclose(fitted.p_after_correct, truth.p_after_correct, atol=0.01)


def test_move_codes_and_likelihood_agree_and_repeated_errors_are_expected():
    g = synthetic_city(seed=1)
    m = BitErrorRunModel([0.3] * 4, [0.1] * 4, [0.12] * 4)
    moves = _moves(g, 500)
    meas = int(m.simulate(moves, np.random.default_rng(1))[0])
    direct = m.log_likelihood(meas, moves)
    via_codes = m.code_log_likelihood(meas, 256)[m.move_codes(moves)]
    assert np.array_equal(direct, via_codes)
    # the same wrong bit twice running is more likely than the independent model says; a lone error less so
    both_wrong = m._log_table[16 * 1 + 1, 0]  # observed bit 0 set twice where the map has none
    lone = m._log_table[16 * 0 + 1, 0]
    assert both_wrong == pytest.approx(np.log(0.3 / 0.12) + 3 * np.log(0.9 / 0.88))
    assert lone < 0 < both_wrong


def test_pair_codes_and_bad_input():
    bits = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 1, 0, 0]])
    c = bsd_codes(bits)
    assert pair_codes(bits).tolist() == [16 * c[0] + c[1], 16 * c[1] + c[2]]
    m = BitErrorRunModel([0.3] * 4, [0.1] * 4, [0.12] * 4)
    with pytest.raises(DataError, match="0..255"):
        m.check(256)
    with pytest.raises(DataError, match="p_after_error"):
        BitErrorRunModel([1.0] * 4, [0.1] * 4, [0.12] * 4)


def test_the_exponent_tempers_the_correction_and_is_a_free_parameter():
    m = BitErrorRunModel([0.3] * 4, [0.1] * 4, [0.12] * 4)
    half = m.with_parameters(exponent=0.5)
    assert np.allclose(half._log_table, 0.5 * m._log_table) and half.exponent == 0.5
    assert np.array_equal(half.p_after_error, m.p_after_error)  # the chain as counted
    assert [p.name for p in m.free_parameters()] == ["exponent"]
    assert "exponent=0.5" in repr(half) and "exponent" not in repr(m)
    g = synthetic_city(seed=1)
    moves = _moves(g, 200)
    pairs = np.stack([g.bsd[moves.src], g.bsd[moves.dst]], axis=1)
    assert BitErrorRunModel.fit(pairs, pairs, exponent=0.25).exponent == 0.25
    for bad in (0.0, 1.5, float("nan"), True, "half"):
        with pytest.raises(DataError, match=r"exponent.*a power in \(0, 1\]"):
            BitErrorRunModel([0.3] * 4, [0.1] * 4, [0.12] * 4, exponent=bad)
