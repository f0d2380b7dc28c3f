"""A consistency test that can fail: where the models are exact, the reported posterior is calibrated.

Users are drawn from each filter's own generative model
(:func:`evaluation.simulate.chain_users`: its prior, the motion's chain, the
same sensor models), so the probability a filter reports for its estimate
must be the share of such estimates that are right: ECE <= 0.02 over enough
steps, for the histogram filter (exact and on the active set), the particle
filter and a dense map moved by odometry; and an exact filter's whole
posterior obeys the log-score identity (mean log probability of the truth =
minus the mean entropy, within 4 standard errors)
(:mod:`evaluation.studies.posterior_consistency` holds the cases). A
normalisation or double-counting bug in any of them makes its ECE grow well
past that: the bits counted twice do here, and docs/calibration.md records a
break of the kernel made on purpose and the ECE it gave.
"""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.simulate import chain_users
from evaluation.studies.posterior_consistency import CASES, ECE_LIMIT, IDENTITY_SE, city
from mapfilter import NoUTurn, UniformSuccessors
from maps.errors import DataError
from maps.location_graph import LocationGraph, csr_from_lists
from observation_models import BSDModel, TurnModel


@pytest.mark.parametrize("case", ["histogram-exact", "histogram-active", "particle", "dense-odometry"])
def test_posterior_is_calibrated_where_the_models_are_exact(case):
    cal = CASES[case]()
    assert cal["ece"] <= ECE_LIMIT, {k: v for k, v in cal.items() if k != "bins"}
    assert 0.05 < cal["accuracy"] < 0.95  # neither trivial nor hopeless: the check has something to check
    assert cal["n"] >= 8000
    ident = cal.get("log_score_identity")
    if case != "particle":  # exact posteriors: the whole posterior, not only the mode
        assert ident is not None and ident["se"] < 0.1
        assert abs(ident["gap"]) <= IDENTITY_SE * ident["se"], ident


def test_a_double_counted_likelihood_fails_the_check():
    cal = CASES["double-counted"]()
    assert cal["ece"] > 3 * ECE_LIMIT, {k: v for k, v in cal.items() if k != "bins"}
    ident = cal["log_score_identity"]
    assert abs(ident["gap"]) > 3 * IDENTITY_SE * ident["se"], ident


def test_chain_users_walk_the_chain_and_refuse_what_they_cannot():
    g = city()
    users = chain_users(g, UniformSuccessors(), [BSDModel(0.9)], [TurnModel("binary", 0.0, 30.0)], 20, 12,
                        np.random.default_rng(0))
    for route in users.routes:  # every step a successor on the graph
        assert all(b in g.successors(a) for a, b in zip(route[:-1], route[1:]))
    assert users.between[0].dtype.kind == "i" and users.between[0].shape == (20, 11)
    with pytest.raises(DataError, match="jump"):
        chain_users(g, UniformSuccessors(jump_probability=0.1), [BSDModel(0.9)], [], 2, 3, np.random.default_rng(0))
    ip, ix = csr_from_lists([[1], [0]])  # a road of two states: the only way on is back
    line = LocationGraph(np.zeros((2, 2)), np.zeros(2), ip, ix, np.zeros((2, 4), dtype=np.uint8))
    with pytest.raises(DataError, match="no way on"):  # no U-turn at a dead end: the walk cannot go on
        chain_users(line, NoUTurn(), [BSDModel(0.9)], [], 1, 3, np.random.default_rng(0))
