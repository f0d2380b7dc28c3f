"""The odometry motion stepped along the roads is the pairwise step: same moves, same posterior.

The reference is the same filter on the pairwise chain (``OdometryMotion(along_road=False)``): every
check runs both on the same observations (bits, turns, odometry, heading change) and compares the
posteriors step by step, on the project's synthetic cities and (slow) on the lower-Manhattan 2 m map.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from evaluation.simulate import dense_walks
from mapfilter import HistogramFilter, OdometryMotion, ParticleFilter
from mapfilter import _road_kernel as RK
from mapfilter.histogram import ACTIVE_THRESHOLD
from maps.synthetic import CityParams, synthetic_city
from observation_models import BSDModel, TurnModel
from observation_models.base import Moves, TransitionModel
from observation_models.heading_change import HeadingChangeModel
from observation_models.odometry import OdometryModel

TOLERANCE = 1e-9  # L1 between the two posteriors, at every step


@pytest.fixture(scope="module")
def city():
    return synthetic_city(seed=1, params=CityParams(blocks_x=4, blocks_y=3), spacing=2.0)


def _models():
    return BSDModel(0.8), [OdometryModel(0.15, 2.0), TurnModel("lr", 0.1, 30.0), HeadingChangeModel(10.0, 0.05)]


def _walks(graph, n_routes, n_steps, reach, seed=0):
    """Routes of virtual users: bits at q = 0.8, odometry with 10 % noise, the turn code, the heading change."""
    rng = np.random.default_rng(seed)
    out = []
    for w in dense_walks(graph, n_routes, n_steps, rng):
        st = w["states"]
        moves = Moves(graph, st[:-1], st[1:], np.asarray(w["steps_m"]))
        between = list(zip(np.minimum(OdometryModel(0.1, 0.0).simulate(moves, rng), 0.7 * reach),
                           TurnModel("lr", 0.0, 30.0).simulate(moves, rng),
                           HeadingChangeModel(5.0).simulate(moves, rng)))
        out.append((BSDModel(0.8).simulate_many(st, graph, rng), between))
    return out


def _worst_l1(graph, walks, threshold=0.0, **motion):
    bits, trans = _models()
    along = HistogramFilter(graph, bits, trans, OdometryMotion(**motion), active_threshold=threshold)
    pairs = HistogramFilter(graph, bits, trans, OdometryMotion(**motion, along_road=False), active_threshold=threshold)
    assert along.setup.road is not None and pairs.setup.road is None
    worst = 0.0
    for obs, between in walks:
        along.reset(), pairs.reset()
        for a, p in zip(along.run(obs, between), pairs.run(obs, between)):
            worst = max(worst, float(np.abs(a.probabilities - p.probabilities).sum()))
    return worst, along, pairs


def test_along_road_moves_are_the_chains_moves(city):
    """Kernel moves and crossings together are the pairwise chain's moves, with its lengths (bit for bit)."""
    for area in (0.0, 3.0):
        motion = OdometryMotion(30.0, junction_area_m=area)
        road, chain = motion.road_moves(city), motion.chain(city)
        src, dst, run, off = RK.kernel_moves(road.run_start, road.kern_ptr, 0, road.n_runs)
        length = road.kern_len[road.kern_ptr[run] + off]
        cross_src = np.repeat(np.arange(city.n_states), np.diff(road.cross_ptr))
        a_src, a_dst = np.concatenate([src, cross_src]), np.concatenate([dst, road.cross_dst])
        a_len = np.concatenate([length, road.cross_len])
        mine, theirs = np.lexsort((a_dst, a_src)), np.lexsort((chain.moves.dst, chain.moves.src))
        np.testing.assert_array_equal(a_src[mine], chain.moves.src[theirs])
        np.testing.assert_array_equal(a_dst[mine], chain.moves.dst[theirs])
        np.testing.assert_array_equal(a_len[mine], chain.moves.length_m[theirs])
        np.testing.assert_array_equal(road.n_moves, np.diff(chain.indptr))
        assert road.n_crossing < 0.6 * chain.n_transitions  # most moves are along a run: no pair stored


@pytest.mark.parametrize(("area", "jump", "threshold"), [(0.0, 0.0, 0.0), (3.0, 1e-3, 0.0), (3.0, 1e-3, 1e-30)],
                         ids=["exact", "junction-areas-and-jump", "active-set"])
def test_posterior_equals_the_pairwise_step(city, area, jump, threshold):
    walks = _walks(city, 3, 40, 30.0)
    worst, _, _ = _worst_l1(city, walks, threshold, max_distance_m=30.0, junction_area_m=area, jump_probability=jump)
    assert worst <= TOLERANCE


def test_run_batch_equals_the_pairwise_batch(city):
    walks = _walks(city, 4, 30, 30.0, seed=2)
    obs = np.stack([w[0] for w in walks])
    between = [np.array([[b[k] for b in w[1]] for w in walks]) for k in range(3)]
    bits, trans = _models()
    for threshold in (0.0, 1e-30):
        a = HistogramFilter(city, bits, trans, OdometryMotion(30.0, junction_area_m=3.0), active_threshold=threshold)
        p = HistogramFilter(city, bits, trans, OdometryMotion(30.0, junction_area_m=3.0, along_road=False),
                            active_threshold=threshold)
        ra, rp = a.run_batch(obs, between), p.run_batch(obs, between)
        np.testing.assert_array_equal(ra.estimates, rp.estimates)
        np.testing.assert_allclose(ra.max_probability, rp.max_probability, rtol=1e-9)


def _row_codes(view, i):
    """Row ``i``'s codes, its tiers joined."""
    return np.concatenate([view.codes[view.row_ptr[t, i]:view.row_ptr[t, i + 1]] for t in range(view.row_ptr.shape[0])])


def _expand(view, run_start):
    """Every crossing of a view (:class:`~mapfilter._road_kernel.Crossings`) as (owner, other, ev, cond) rows."""
    out = []
    for r in range(run_start.shape[0] - 1):
        tb = view.tree_ptr[r]
        for s in range(view.own_lo[r], view.own_hi[r]):
            codes = _row_codes(view, view.row_base[r] + s - view.own_lo[r])
            out += [(s, int(view.other[tb + k]), int(view.ev[tb + k]), int(c)) for k, c in enumerate(codes)]
    for k, s in enumerate(view.exc_owner):
        for x in view.exc[view.exc_ptr[k]:view.exc_ptr[k + 1]]:
            out.append((int(s), int(RK._far(x)), int(RK._ev(x)), int(RK._cond(x))))
    return out


@pytest.mark.parametrize("reach", [30.0, 140.0])
def test_trees_and_rows_hold_every_crossing_once(city, reach):
    """The exits (by source) and the entries (by target) hold the same crossings, each once, with the same codes;
    the rows of a source ascend (a step may stop at its cut-off), and nearly every crossing sits in a row."""
    bits, trans = _models()
    hf = HistogramFilter(city, bits, trans, OdometryMotion(reach, junction_area_m=3.0), active_threshold=0.0)
    road = hf.setup.road
    t = road.tables
    exits = _expand(RK.exits(t), t.run_start)
    entries = [(o, s, e, c) for s, o, e, c in _expand(RK.entries(t), t.run_start)]
    assert len(exits) == len(set(exits)) == road.n_crossing
    assert set(exits) == set(entries)
    x = RK.exits(t)
    assert x.row_ptr.shape[0] == t.tier_lo.shape[0] == (1 if reach < 32 else 4)  # from 0, 32, 64, 128 m
    for i in range(x.row_ptr.shape[1] - 1):
        assert np.all(np.diff(_row_codes(x, i).astype(np.int64)) >= 0)
    assert road.n_exceptions < 0.05 * 2 * road.n_crossing
    assert road.nbytes < 16 * road.n_crossing  # what the crossings packed in an int64 by source and by target took


def test_the_exceptions_grow_as_they_come(city, monkeypatch):
    """The views' exceptions start small and grow (the build's memory): from a capacity of one crossing the views
    are the same arrays as from the default, and each run's tree holds exactly its reference owner's crossings."""
    built = RK.compact_crossings
    seen = []

    def grown_from_one(*args):
        parts = built(*args, exc_capacity=1)
        default = built(*args)
        assert all(a.dtype == b.dtype and np.array_equal(a, b) for a, b in zip(parts, default))
        view = RK.Crossings(*parts)
        assert view.tree_ptr[-1] == view.other.shape[0] == view.ev.shape[0]
        assert view.row_ptr.shape[0] == int((view.own_hi - view.own_lo).sum()) + 1
        seen.append(view.exc.shape[0])
        return parts

    monkeypatch.setattr(RK, "compact_crossings", grown_from_one)
    bits, trans = _models()
    # a reach no other test uses: a live filter of the same motion would lend its tables (nothing built)
    HistogramFilter(city, bits, trans, OdometryMotion(131.0, junction_area_m=3.0), active_threshold=0.0)
    assert len(seen) == 2 and min(seen) > 1  # the exits and the entries, each with exceptions to grow for


@pytest.mark.parametrize("reach", [30.0, 140.0])
def test_entry_rows_lie_within_their_runs_first_row(city, reach):
    """What the step's pull relies on (it reads a run's entry tree only as far as the first row reaches within the
    cut-off, and a run's rows up to the first that starts beyond it): every entry row of a run is a prefix of the
    run's first row with codes, code by code no smaller, and starts no lower than the row with codes before it."""
    bits, trans = _models()
    t = HistogramFilter(city, bits, trans, OdometryMotion(reach, junction_area_m=3.0), active_threshold=0.0
                        ).setup.road.tables
    e = RK.entries(t)
    checked = 0
    for r in range(t.run_start.shape[0] - 1):
        rows = [_row_codes(e, e.row_base[r] + s - e.own_lo[r]).astype(np.int64) for s in range(e.own_lo[r], e.own_hi[r])]
        rows = [row for row in rows if row.size]
        for before, row in itertools.pairwise(rows):
            assert row.size <= rows[0].size and np.all(row >= rows[0][:row.size])
            assert row[0] >= before[0]
            checked += 1
    assert checked > 100


def test_a_row_beyond_its_runs_first_row_is_an_exception():
    """Built by hand: run 0 (states 0-2) is entered from states 3 and 4; state 1's row has a smaller code than state
    0's at the tree's first state. As a row of the entries it would reach where the step does not read; it is listed
    explicitly instead (the exits, which the step reads in full, keep it as a row)."""
    run_start = np.array([0, 3, 5])
    own_ptr = np.array([0, 2, 4, 4, 4, 4])
    other = np.array([3, 4, 3, 4], dtype=np.int32)
    length = np.array([1.0, 2.0, 0.5, 2.5], dtype=np.float32)
    ev, cond = np.zeros(4, dtype=np.int64), np.array([10, 20, 5, 25], dtype=np.int64)
    for bounded, exceptions in ((False, []), (True, [1])):
        view = RK.Crossings(*RK.compact_crossings(run_start, own_ptr, other, length, ev, cond, bounded))
        assert view.exc_owner.tolist() == exceptions
        assert view.other[view.tree_ptr[0]:view.tree_ptr[1]].tolist() == [3, 4]
        crossings = sorted(_expand(view._replace(row_ptr=view.row_ptr[None, :]), run_start))
        assert crossings == [(0, 3, 0, 10), (0, 4, 0, 20), (1, 3, 0, 5), (1, 4, 0, 25)]


def test_an_entry_row_starting_below_the_row_before_is_an_exception():
    """Built by hand: run 0 (states 0-2) is entered from states 3 and 4. State 2's row lies within the first row
    (code 15 against 10) but starts below state 1's (30). The step stops a run's rows at the first that starts beyond
    the cut-off, so it would miss state 2's at a cut-off of 20; it is listed explicitly instead."""
    run_start = np.array([0, 3, 5])
    own_ptr = np.array([0, 2, 4, 5, 5, 5])
    other = np.array([3, 4, 3, 4, 3], dtype=np.int32)
    length = np.array([1.0, 2.0, 3.0, 4.0, 5.0], dtype=np.float32)
    ev, cond = np.zeros(5, dtype=np.int64), np.array([10, 20, 30, 40, 15], dtype=np.int64)
    for bounded, exceptions in ((False, []), (True, [2])):
        view = RK.Crossings(*RK.compact_crossings(run_start, own_ptr, other, length, ev, cond, bounded))
        assert view.exc_owner.tolist() == exceptions
        crossings = sorted(_expand(view._replace(row_ptr=view.row_ptr[None, :]), run_start))
        assert crossings == [(0, 3, 0, 10), (0, 4, 0, 20), (1, 3, 0, 30), (1, 4, 0, 40), (2, 3, 0, 15)]


def test_long_reach_is_the_pairwise_step(city):
    """A reach far beyond the odometry (the trial's): long rows, cut at the odometry's cut-off; the same posterior."""
    walks = _walks(city, 2, 30, 30.0, seed=3)
    worst, along, _ = _worst_l1(city, walks, 0.0, max_distance_m=140.0, junction_area_m=3.0)
    x = RK.exits(along.setup.road.tables)
    assert max(_row_codes(x, i).size for i in range(x.row_ptr.shape[1] - 1)) > 100
    assert worst <= TOLERANCE


class TargetBits(TransitionModel):
    """A coded evidence model that looks at the target's bits (not a function of the length and the turn alone)."""

    consumes = "a bit pattern code (int)"

    def move_codes(self, moves):
        bits = moves.graph.bsd[moves.dst]
        return (bits[:, 0] * 2 + bits[:, 1]).astype(np.int64)

    def code_log_likelihood(self, measurement, n_codes):
        return np.log(np.where(np.arange(n_codes) == int(measurement), 0.6, 0.4 / max(n_codes - 1, 1)))

    def log_likelihood(self, measurement, moves):
        return self.code_log_likelihood(measurement, 4)[self.move_codes(moves)]

    def simulate(self, moves, rng):
        return self.move_codes(moves)


def test_codes_that_vary_along_a_run_cut_its_kernel(city):
    """A model whose codes differ between the sources of a run: those moves become crossings, the step stays exact."""
    walks = _walks(city, 2, 25, 30.0, seed=4)
    bits = BSDModel(0.8)
    trans = [OdometryModel(0.15, 2.0), TargetBits()]
    along = HistogramFilter(city, bits, trans, OdometryMotion(30.0), active_threshold=0.0)
    pairs = HistogramFilter(city, bits, trans, OdometryMotion(30.0, along_road=False), active_threshold=0.0)
    assert along.setup.road is not None and along.setup.road.n_demoted > 0
    rng = np.random.default_rng(5)
    worst = 0.0
    for obs, between in walks:
        meas = [(b[0], int(rng.integers(4))) for b in between]
        along.reset(), pairs.reset()
        for a, p in zip(along.run(obs, meas), pairs.run(obs, meas)):
            worst = max(worst, float(np.abs(a.probabilities - p.probabilities).sum()))
    assert worst <= TOLERANCE


class ParityOdometry(OdometryModel):
    """Odometry that takes every move into an odd state as 200 codes (3.1 m) longer: along a run, an entry row into
    an odd state then starts above the next row's, which the step's stop at a row beyond the cut-off must not
    assume away."""

    def move_codes(self, moves):
        return super().move_codes(moves) + 200 * (np.asarray(moves.dst) % 2)

    def log_likelihood(self, measurement, moves):
        codes = self.move_codes(moves)
        return self.code_log_likelihood(measurement, int(codes.max()) + 1)[codes]


def test_entry_rows_that_start_below_the_row_before_stay_exact(city):
    """Such rows are listed as exceptions (compact_crossings, bounded), and the step is the pairwise step's."""
    walks = _walks(city, 2, 25, 30.0, seed=9)
    bits = BSDModel(0.8)
    along = HistogramFilter(city, bits, ParityOdometry(0.15, 2.0), OdometryMotion(30.0), active_threshold=0.0)
    pairs = HistogramFilter(city, bits, ParityOdometry(0.15, 2.0), OdometryMotion(30.0, along_road=False),
                            active_threshold=0.0)
    assert along.setup.road is not None and along.setup.road_tables.e_exc_owner.size > 100
    worst = 0.0
    for obs, between in walks:
        along.reset(), pairs.reset()
        meas = [b[0] for b in between]
        for a, p in zip(along.run(obs, meas), pairs.run(obs, meas)):
            worst = max(worst, float(np.abs(a.probabilities - p.probabilities).sum()))
    assert worst <= TOLERANCE


class Uncoded(TransitionModel):
    """An evidence model without move codes: it scores the moves themselves (the general path)."""

    consumes = "anything"

    def log_likelihood(self, measurement, moves):
        return -0.01 * np.asarray(moves.length_m, dtype=np.float64)

    def simulate(self, moves, rng):
        return np.zeros(len(moves))


def test_a_model_without_codes_gets_the_pairwise_chain(city):
    bits = BSDModel(0.8)
    hf = HistogramFilter(city, bits, [OdometryModel(0.15, 2.0), Uncoded()], OdometryMotion(30.0))
    assert hf.setup.road is None and hf.setup.chain.n_transitions > 0
    assert hf.setup.representation == "pairs (a transition model has no move codes)"
    assert HistogramFilter(city, bits, OdometryModel(0.15, 2.0), OdometryMotion(30.0)).setup.representation \
        == "along the roads"
    pf = ParticleFilter(city, bits, 500, [OdometryModel(0.15, 2.0)], OdometryMotion(30.0), seed=0)
    assert pf.setup.road is None  # the particle filter draws moves one by one: pairs


def test_repr_and_representation_choice():
    assert repr(OdometryMotion(30.0)) == "OdometryMotion(max_distance_m=30)"
    assert repr(OdometryMotion(30.0, along_road=False)) == "OdometryMotion(max_distance_m=30, along_road=False)"
    assert OdometryMotion(30.0, along_road=False).road_moves(synthetic_city(seed=0, spacing=2.0)) is None


@pytest.mark.slow
def test_synthetic_city_of_1e5_states():
    """Large enough for the entry sweep's prefetching (PREFETCH_MIN_STATES), which the small cities skip."""
    from mapfilter._road_kernel import PREFETCH_MIN_STATES
    from maps.synthetic import params_for_states

    graph = synthetic_city(seed=0, params=params_for_states(150_000, 2.0), spacing=2.0)
    assert graph.n_states >= PREFETCH_MIN_STATES
    worst, _, _ = _worst_l1(graph, _walks(graph, 2, 40, 30.0), 0.0, max_distance_m=30.0, junction_area_m=3.0)
    assert worst <= TOLERANCE


@pytest.mark.slow
def test_lower_manhattan_2m_map(streetlearn_dir, osm_dir, tmp_path_factory):
    """The 36,594-state map of the live-localisation benchmark (built from the shipped extract)."""
    from evaluation.dense.inputs import dense_map
    from maps.definition import MapDefinition
    from maps.streetlearn import StreetLearnArea

    area = StreetLearnArea(streetlearn_dir / "wallstreet5k")
    dense = dense_map(area.latlon, osm_dir / "manhattan_lower_financial_district.osm.pbf", MapDefinition(spacing_m=2.0),
                      tmp_path_factory.mktemp("dense"), progress=False)
    graph = dense.graph
    assert graph.n_states == 36_594
    for kwargs in ({"max_distance_m": 60.0, "jump_probability": 1e-3},
                   {"max_distance_m": 60.0, "junction_area_m": 3.0}):
        worst, _, _ = _worst_l1(graph, _walks(graph, 2, 40, 30.0, seed=6), 0.0, **kwargs)
        assert worst <= TOLERANCE


def test_runs_without_mass_are_skipped_exactly(city):
    """From a prior on one corner of the city most runs hold no mass for many steps (their sources below the
    floor: not moved); the step skips their kernels, rows and updates, and its posterior is still the pairwise
    step's at every step."""
    bits, trans = _models()
    walks = _walks(city, 2, 30, 30.0, seed=8)
    along = HistogramFilter(city, bits, trans, OdometryMotion(30.0), active_threshold=0.0)
    pairs = HistogramFilter(city, bits, trans, OdometryMotion(30.0, along_road=False), active_threshold=0.0)
    run_start = along.setup.road_tables.run_start
    prior = np.zeros(city.n_states)
    prior[: run_start[3]] = 1.0  # the first three runs
    worst, dead = 0.0, []
    for obs, between in walks:
        along.reset(prior), pairs.reset(prior)
        for a, p in zip(along.run(obs, between), pairs.run(obs, between)):
            worst = max(worst, float(np.abs(a.probabilities - p.probabilities).sum()))
            b = a.probabilities
            live = np.add.reduceat(b > along.setup.prune * b.max(), run_start[:-1]) > 0
            dead.append(1.0 - live.mean())
    assert worst <= TOLERANCE
    assert np.median(dead) > 0.5  # the skip was taken, on most runs at most steps


@pytest.mark.parametrize("active_threshold", [0.0, ACTIVE_THRESHOLD])
def test_the_threaded_step_gives_the_serial_numbers(city, active_threshold, monkeypatch):
    """A large map's step runs its chunks of runs on every thread, and so do the jump's update and, on the
    active set, the listing of the states kept (with the jump's marked states folded back): the same posterior,
    bit for bit (each chunk sums apart, in chunk order, whatever the number of threads)."""
    from mapfilter import histogram

    walks = _walks(city, 2, 60 if active_threshold else 25, 30.0, seed=7)
    bits, trans = _models()
    runs = {}
    for name, threshold in (("threaded", 0), ("serial", 1 << 62)):
        monkeypatch.setattr(histogram, "THREADED_STATES", threshold)
        hf = HistogramFilter(city, bits, trans, OdometryMotion(30.0, junction_area_m=3.0, jump_probability=1e-3),
                             active_threshold=active_threshold)
        runs[name] = [(b.probabilities.copy(), b.is_sparse)
                      for obs, between in walks for b in (hf.reset() or hf.run(obs, between))]
    for (a, a_sparse), (b, b_sparse) in zip(runs["threaded"], runs["serial"]):
        np.testing.assert_array_equal(a, b)
        assert a_sparse == b_sparse
    if active_threshold:  # the walks reach the active set, and fold the jump's floor back into the background
        assert any(sparse for _, sparse in runs["serial"])


def test_the_build_frees_the_moves_before_the_entries(city, monkeypatch):
    """The along-road moves (their lengths: 4 B a crossing) are freed before the entries' codes are asked for, the
    build's second peak: nothing the build keeps (such as an iterator left unread) may hold them; and the codes
    asked target by target are those the exits got source by source."""
    import weakref

    from mapfilter import along_road

    bits, trans = _models()
    motion = OdometryMotion(30.0)
    made, freed, codes = [], [], {}
    real_moves, real_codes = motion.road_moves, along_road._crossing_codes

    def road_moves(graph):
        moves = real_moves(graph)
        made.append(weakref.ref(moves))
        return moves

    def crossing_codes(graph, own_ptr, other, length, joint, n_ev, by_target=False):
        if by_target:
            freed.append(all(ref() is None for ref in made))
        out = real_codes(graph, own_ptr, other, length, joint, n_ev, by_target)
        owner = np.repeat(np.arange(own_ptr.shape[0] - 1), np.diff(own_ptr))
        src, dst = (other, owner) if by_target else (owner, other)
        codes[by_target] = {(int(a), int(b)): (int(e), int(c)) for a, b, e, c in zip(src, dst, *out)}
        return out

    monkeypatch.setattr(motion, "road_moves", road_moves)
    monkeypatch.setattr(along_road, "_crossing_codes", crossing_codes)
    HistogramFilter(city, bits, trans, motion)
    assert made and freed == [True]
    assert codes[True] == codes[False] and len(codes[True]) > 1000
