"""Joint codes of several coded transition models: the combinations that occur when all of them would not fit.

Several coded models in one group (a turn code, a heading change, the bits'
error runs) have more combinations of codes than a step tabulates. The
filters then number only the combinations the map's moves hold
(:class:`~mapfilter.joint_codes.JointCodes`), so the along-road motion and
the coded pairwise chain stay in use; before, the filter fell back to scoring
every move in Python at every step.
"""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.simulate import dense_walks
from mapfilter import HistogramFilter, OdometryMotion, ParticleFilter
from mapfilter import _road_kernel as RK
from mapfilter.joint_codes import JointCodes
from maps.synthetic import CityParams, synthetic_city
from observation_models import BSDModel, TurnModel
from observation_models.base import Moves
from observation_models.heading_change import HeadingChangeModel
from observation_models.odometry import OdometryModel

TOLERANCE = 1e-9  # L1 between two posteriors, at every step
#: below the turn code × heading change's combinations (3 × 1,164 codes on the test's city), above the odometry's
#: 1,921 codes and the combinations its moves hold
SMALL_LIMIT = 2000


# ----------------------------------------------------------------------------- the layout
def test_a_compact_layout_numbers_the_occurring_combinations_in_mixed_radix_order() -> None:
    radix = (3, 5, 4)
    codes = [np.array([2, 0, 1, 2, 0]), np.array([4, 1, 0, 4, 1]), np.array([3, 2, 2, 3, 0])]
    full = JointCodes.of_moves(radix, [codes], limit=100)
    compact = JointCodes.of_moves(radix, [[c[:3] for c in codes], [c[3:] for c in codes]], limit=10)
    assert full is not None and not full.compact and full.size == 60
    assert compact is not None and compact.compact and compact.size == 4  # four distinct combinations
    joint_full, joint_compact = full.encode(codes, 5), compact.encode(codes, 5)
    # the compact codes are the ranks of the full ones: the same order, so codes ascending along a row still do
    np.testing.assert_array_equal(joint_compact, np.unique(joint_full, return_inverse=True)[1])
    parts = [np.log([0.2, 0.3, 0.5]), np.log([0.1, 0.2, 0.3, 0.15, 0.25]), np.log([0.4, 0.3, 0.2, 0.1])]
    np.testing.assert_array_equal(compact.table(parts)[joint_compact], full.table(parts)[joint_full])
    many = [np.stack([p, p[::-1]]) for p in parts]
    np.testing.assert_array_equal(compact.table_many(many, 2)[:, joint_compact], full.table_many(many, 2)[:, joint_full])
    with pytest.raises(ValueError, match="did not see"):
        compact.encode([np.array([1]), np.array([1]), np.array([1])], 1)


def test_too_many_occurring_combinations_give_no_layout() -> None:
    codes = [np.arange(50) % 7, np.arange(50) % 11]
    assert JointCodes.of_moves((7, 11), [codes], limit=40) is None
    assert JointCodes.of_moves((7, 11), [codes], limit=77) is not None  # all of them fit: the full table


def test_an_exception_packs_the_larger_evidence_codes() -> None:
    for far, ev, cond in ((0, 0, 0), (RK.STATE_LIMIT - 1, RK.EV_LIMIT - 1, RK.CODE_LIMIT - 1), (12345, 70_000, 9)):
        x = RK._pack(far, ev, cond)
        assert (RK._far(x), RK._ev(x), RK._cond(x)) == (far, ev, cond)


# ----------------------------------------------------------------------------- through the filters
@pytest.fixture(scope="module")
def city():
    return synthetic_city(seed=1, params=CityParams(blocks_x=4, blocks_y=3), spacing=2.0)


def _models():
    return BSDModel(0.8), [OdometryModel(0.15, 2.0), TurnModel("lr", 0.1, 30.0), HeadingChangeModel(10.0, 0.05)]


def _walks(graph, n_routes: int, n_steps: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    out = []
    for w in dense_walks(graph, n_routes, n_steps, rng):
        st = w["states"]
        moves = Moves(graph, st[:-1], st[1:], np.asarray(w["steps_m"]))
        between = list(zip(np.minimum(OdometryModel(0.1, 0.0).simulate(moves, rng), 20.0),
                           TurnModel("lr", 0.0, 30.0).simulate(moves, rng),
                           HeadingChangeModel(5.0).simulate(moves, rng)))
        out.append((BSDModel(0.8).simulate_many(st, graph, rng), between))
    return out


def _worst_l1(a: HistogramFilter, b: HistogramFilter, walks) -> float:
    worst = 0.0
    for obs, between in walks:
        a.reset(), b.reset()
        for pa, pb in zip(a.run(obs, between), b.run(obs, between)):
            worst = max(worst, float(np.abs(pa.probabilities - pb.probabilities).sum()))
    return worst


def test_more_combinations_than_tabulated_stay_along_the_roads(city, monkeypatch) -> None:
    """With the limit below the turn code × heading change's combinations, the filter still steps along the roads
    (it fell back to scoring every move in Python before), and its posterior is the full table's on pairs."""
    bits, trans = _models()
    reference = HistogramFilter(city, bits, trans, OdometryMotion(30.0, along_road=False), active_threshold=0.0)
    assert not reference.setup.trans.layout["evidence"].compact
    monkeypatch.setattr("mapfilter._setup._MAX_JOINT_CODES", SMALL_LIMIT)
    along = HistogramFilter(city, bits, trans, OdometryMotion(30.0), active_threshold=0.0)
    pairs = HistogramFilter(city, bits, trans, OdometryMotion(30.0, along_road=False), active_threshold=0.0)
    assert along.setup.representation == "along the roads"
    for filt in (along, pairs):
        layout = filt.setup.trans.layout["evidence"]
        assert layout.compact and layout.size <= SMALL_LIMIT < int(np.prod(layout.radix))
        assert not filt.setup.trans.layout["conditional"].compact  # the odometry alone fits
    walks = _walks(city, 3, 30)
    assert _worst_l1(along, reference, walks) <= TOLERANCE
    assert _worst_l1(pairs, reference, walks) <= TOLERANCE
    obs = np.stack([w[0] for w in walks])
    between = [np.array([[b[k] for b in w[1]] for w in walks]) for k in range(3)]
    ra, rr = along.run_batch(obs, between), reference.run_batch(obs, between)
    np.testing.assert_array_equal(ra.estimates, rr.estimates)
    np.testing.assert_allclose(ra.max_probability, rr.max_probability, rtol=1e-9)


def test_more_occurring_combinations_than_tabulated_score_each_move(city, monkeypatch) -> None:
    """Where even the occurring combinations exceed the limit, the pairwise chain scores each move (as before): the
    models' exact densities, not their codes' bins (a quarter degree, 1/64 m), so the posterior is near the coded
    one, not equal (L1 0.0067 at worst here)."""
    bits, trans = _models()
    reference = HistogramFilter(city, bits, trans, OdometryMotion(30.0, along_road=False), active_threshold=0.0)
    monkeypatch.setattr("mapfilter._setup._MAX_JOINT_CODES", 20)
    filt = HistogramFilter(city, bits, trans, OdometryMotion(30.0), active_threshold=0.0)
    assert filt.setup.representation == "pairs (the transition models' joint codes exceed the along-road tables)"
    assert not filt.setup.trans.coded["evidence"]
    assert _worst_l1(filt, reference, _walks(city, 2, 20, seed=3)) <= 0.02


def test_the_particle_filter_draws_the_same_particles_with_the_occurring_combinations(city, monkeypatch) -> None:
    """The compact layout gives every move the full table's weight, so a seeded particle filter draws the same."""
    bits, trans = _models()
    walks = _walks(city, 2, 15, seed=4)

    def estimates() -> tuple[list[int], bool]:
        pf = ParticleFilter(city, bits, 2000, trans, OdometryMotion(30.0), seed=7)
        assert pf.setup.trans.coded["evidence"]
        out = []
        for obs, between in walks:
            pf.reset()
            out += [b.best for b in pf.run(obs, between)]
        return out, pf.setup.trans.layout["evidence"].compact

    full, was_compact = estimates()
    monkeypatch.setattr("mapfilter._setup._MAX_JOINT_CODES", SMALL_LIMIT)
    compact, is_compact = estimates()
    assert not was_compact and is_compact
    assert compact == full
