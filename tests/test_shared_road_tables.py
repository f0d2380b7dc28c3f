"""Filters on one graph share their along-road tables where the motion and the models' codes are the same.

:data:`mapfilter.along_road.SHARED_SETUPS` hands a filter the tables another one built when the graph is the
same object and the keys (``MotionModel.road_key``, ``TransitionModel.move_codes_key``) are equal; anything
else — another reach, another turn threshold, a user's model or subclass without a key, another graph — builds
its own. A shared table must give the numbers a filter built alone gives.
"""

from __future__ import annotations

import gc

import numpy as np
import pytest

from mapfilter import HistogramFilter, OdometryMotion
from mapfilter import _road_kernel as RK
from mapfilter.along_road import SHARED_SETUPS
from maps.memory import release_free_memory
from maps.synthetic import CityParams, synthetic_city
from observation_models import BSDModel, TurnModel
from observation_models.heading_change import HeadingChangeModel
from observation_models.odometry import OdometryModel


@pytest.fixture(scope="module")
def city():
    return synthetic_city(seed=2, params=CityParams(blocks_x=3, blocks_y=3), spacing=2.0)


def _filter(graph, reach=30.0, threshold=30.0, turns=None, **kw):
    trans = [OdometryModel(0.15, 2.0), turns or TurnModel("lr", 0.1, threshold), HeadingChangeModel(10.0, 0.05)]
    return HistogramFilter(graph, BSDModel(0.8), trans, OdometryMotion(reach), **kw)


def _posteriors(hf, graph, n_steps=25, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_steps):
        s = int(rng.integers(graph.n_states))
        out.append(hf.step(graph.bsd[s], (float(rng.uniform(0.0, 20.0)), int(rng.integers(3)),
                                          float(rng.uniform(-90.0, 90.0)))).probabilities.copy())
    return out


class ShiftedTurns(TurnModel):
    """A user's subclass: it inherits the key method, which must not vouch for its codes."""

    def move_codes(self, moves):
        return (super().move_codes(moves) + 1) % self.n_classes


def test_equal_motion_and_models_share_the_tables_and_the_numbers(city):
    alone = _posteriors(_filter(city, active_threshold=0.0), city)
    gc.collect()
    first = _filter(city, active_threshold=0.0)
    second = _filter(city)  # fresh instances, equal keys; the active set on top of the same tables
    assert not first.setup.road_shared and second.setup.road_shared
    assert second.setup.road is first.setup.road
    third = _filter(city, active_threshold=0.0)
    for a, b in zip(alone, _posteriors(third, city)):
        np.testing.assert_array_equal(a, b)  # shared tables: bit for bit what a filter built alone gives


@pytest.mark.parametrize("other", ["reach", "threshold", "subclass", "graph"])
def test_anything_that_changes_the_moves_or_codes_builds_its_own(city, other):
    first = _filter(city)
    if other == "reach":
        second = _filter(city, reach=20.0)
    elif other == "threshold":
        second = _filter(city, threshold=45.0)
    elif other == "subclass":
        second = _filter(city, turns=ShiftedTurns("lr", 0.1, 30.0))
    else:  # an equal map, but another object
        second = _filter(synthetic_city(seed=2, params=CityParams(blocks_x=3, blocks_y=3), spacing=2.0))
    assert not second.setup.road_shared and second.setup.road is not first.setup.road


def test_a_subclass_without_a_key_still_steps_its_own_codes(city):
    """The subclass's codes differ from its parent's: were the tables shared, its posterior would be the parent's."""
    parent = _posteriors(_filter(city, active_threshold=0.0), city)
    child = _posteriors(_filter(city, turns=ShiftedTurns("lr", 0.1, 30.0), active_threshold=0.0), city)
    assert max(float(np.abs(a - b).sum()) for a, b in zip(parent, child)) > 1e-3


def test_the_tables_go_with_the_last_filter(city):
    gc.collect()
    before = len(SHARED_SETUPS)
    a, b = _filter(city), _filter(city)
    assert b.setup.road_shared and len(SHARED_SETUPS) == before + 1
    del a
    gc.collect()
    assert len(SHARED_SETUPS) == before + 1  # b still holds them
    del b
    gc.collect()
    assert len(SHARED_SETUPS) == before
    assert not _filter(city).setup.road_shared  # built again


def test_by_target_is_a_stable_sort_by_target():
    """The entries' counting sort lists each target's crossings by source, as a stable argsort would."""
    rng = np.random.default_rng(3)
    n = 300
    counts = rng.integers(0, 6, n)
    ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    dst = rng.integers(0, n, ptr[-1]).astype(np.int32)
    length = rng.uniform(0, 30, ptr[-1]).astype(np.float32)
    entry_ptr, e_src, e_len = RK.by_target(ptr, dst, length)
    order = np.argsort(dst, kind="stable")
    src = np.repeat(np.arange(n), counts)
    np.testing.assert_array_equal(entry_ptr, np.concatenate([[0], np.cumsum(np.bincount(dst, minlength=n))]))
    np.testing.assert_array_equal(e_src, src[order])
    np.testing.assert_array_equal(e_len, length[order])
    assert e_len.dtype == np.float32


def test_release_free_memory_frees_nothing_in_use():
    keep = np.arange(1_000_000, dtype=np.int64)
    freed = [np.ones(200_000) for _ in range(20)]
    del freed
    assert isinstance(release_free_memory(), bool)
    assert release_free_memory(1_000) is False  # a small build releases nothing
    assert int(keep.sum()) == 999_999 * 1_000_000 // 2


class ListKeyed(TurnModel):
    def move_codes_key(self):
        return ["not", "hashable"]


def test_an_unhashable_key_is_one_line_naming_the_model(city):
    from maps.errors import DataError

    with pytest.raises(DataError, match=r"^ListKeyed\.move_codes_key: expected a hashable key or None, got list$"):
        _filter(city, turns=ListKeyed("lr", 0.1, 30.0))


def test_a_filter_sharing_the_tables_is_not_refused_for_them(city, monkeypatch):
    """The memory check before a build counts the crossings' tables only when they will be built."""
    from maps import memory
    from maps.errors import DataError

    first = _filter(city)
    fresh = _filter(synthetic_city(seed=2, params=CityParams(blocks_x=3, blocks_y=3), spacing=2.0))
    shared = _filter(city)
    assert shared.setup.road_shared and shared.setup.memory_estimate < fresh.setup.memory_estimate
    # between the two estimates: a filter that would build its tables is refused, one that shares them is not
    room = (shared.setup.memory_estimate + fresh.setup.memory_estimate) // 2
    monkeypatch.setattr(memory, "available_bytes", lambda: (room, "a test's limit"))
    assert _filter(city).setup.road_shared
    with pytest.raises(DataError, match="along the roads"):
        _filter(synthetic_city(seed=2, params=CityParams(blocks_x=3, blocks_y=3), spacing=2.0))
    del first
