"""Property-based fuzzing of ``localise``'s line reader: arbitrary bytes and JSON values, one line at a time.

The property: a line is refused with a :class:`DataError` (one line, a
message), or it is a line the filter takes; nothing else is ever raised. And
a refused line changes nothing: fed between the same good lines, the next
good line gives exactly the estimate of a stream without it (a line that is
taken is fed to the reference stream as well, so both stay in step). Both
filters run, the histogram filter and the particle filter (whose generator a
refused line must not advance). Profiles as for the readers
(tests/test_fuzz_readers.py): ``fast`` in the default suite, ``long`` with ``-m slow``.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given
from hypothesis import strategies as st
from test_fuzz_readers import PROFILES, mutated_bytes, run_profile

from evaluation.dense.live import LiveLocaliser
from mapfilter import HistogramFilter, OdometryMotion, ParticleFilter
from maps.errors import DataError
from maps.location_graph import LocationGraph, csr_from_lists
from observation_models.bsd import BSDModel
from observation_models.example_compass import Compass
from observation_models.odometry import OdometryModel
from observation_models.turns import TurnModel

N = 16


def _graph() -> LocationGraph:
    succ = [[(i + 1) % N, (i + 2) % N] for i in range(N)]
    ip, ix = csr_from_lists(succ)
    rng = np.random.default_rng(1)
    return LocationGraph(xy=np.column_stack([np.arange(N) * 3.0, np.zeros(N)]), heading=rng.uniform(0, 360, N),
                         succ_indptr=ip, succ_indices=ix, bsd=rng.integers(0, 2, (N, 4)),
                         latlon=np.column_stack([np.full(N, 51.5), -0.1 + np.arange(N) * 4e-5]))


GRAPH = _graph()
GOOD = [json.dumps(row) for row in (
    {"time": 0, "observation": [[1, 0, 0, 1], 90.0]},
    {"time": 1.5, "observation": [[0, 0, 1, 1], 95.0], "between": [3.1, 0]},
    {"time": 3, "observation": [[0, 1, 0, 0], None], "between": [6.0, 2]},
    {"time": 4.5, "observation": [[1, 1, 0, 0], 180.5], "between": [None, 1]},
    {"time": 6, "observation": [None, 270.0], "between": [2.9, 0]},
    {"time": 7.5, "observation": [[0, 0, 0, 1], 10.0], "between": [3.0, None]},
)]


def localiser(method: str) -> LiveLocaliser:
    models, between = [BSDModel(0.8), Compass(20.0)], [OdometryModel(0.2, 1.0), TurnModel("lr", 0.1, 60.0)]
    motion = OdometryMotion(max_distance_m=12.0, jump_probability=1e-3)
    filt = (HistogramFilter(GRAPH, models, between, motion) if method == "bayes"
            else ParticleFilter(GRAPH, models, 64, between, motion, seed=3))
    return LiveLocaliser(filt, GRAPH, odometry_index=0)


def _record(out: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in out.items() if k != "latency_ms"}


def _feed(live: LiveLocaliser, line: bytes | str) -> dict[str, Any] | None:
    """The record of a taken line, None for a refused one; anything but a DataError fails the property."""
    try:
        return _record(live.feed_line(line))
    except DataError as exc:
        text = str(exc)
        assert text.strip() and "\n" not in text, repr(text)
        return None


JSON = st.recursive(st.none() | st.booleans() | st.floats(allow_nan=True, allow_infinity=True)
                    | st.integers(-10**20, 10**20) | st.just(10**400) | st.text(max_size=6),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=3),
                    max_leaves=12)
KEYS = st.sampled_from(["time", "observation", "between", "extra", "Time"])


@st.composite
def bad_lines(draw: Any) -> bytes:
    """A line as a hostile or broken sender writes it: bytes, JSON values, near-misses of good lines, deep nests."""
    kind = draw(st.sampled_from(["bytes", "json", "object", "near", "mutated", "deep"]))
    if kind == "bytes":
        return draw(st.binary(max_size=80))
    if kind == "json":
        return json.dumps(draw(JSON)).encode()
    if kind == "object":
        return json.dumps(draw(st.dictionaries(KEYS, JSON, max_size=3))).encode()
    if kind == "near":  # a good line with one field replaced by anything
        row = json.loads(draw(st.sampled_from(GOOD)))
        key = draw(st.sampled_from(["time", "observation", "between"]))
        value = draw(JSON)
        if key != "time" and isinstance(row.get(key), list) and draw(st.booleans()):
            part = list(row[key])
            part[draw(st.integers(0, len(part) - 1))] = value  # one model's value
            value = part
        row[key] = value
        return json.dumps(row).encode()
    if kind == "mutated":
        return draw(mutated_bytes(draw(st.sampled_from(GOOD)).encode()))
    depth = draw(st.sampled_from([50, 5_000, 100_000]))
    return ('{"observation": ' + "[" * depth).encode()


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("method", ["bayes", "particle"])
def test_a_refused_line_changes_nothing(profile: str, method: str) -> None:
    @given(st.integers(1, len(GOOD) - 1), st.lists(bad_lines(), min_size=1, max_size=3))
    def prop(k: int, inserted: list[bytes]) -> None:
        live, reference = localiser(method), localiser(method)
        for line in GOOD[:k]:
            assert _feed(live, line) == _feed(reference, line) is not None
        for line in inserted:
            taken = _feed(live, line)
            if taken is not None:  # a valid line after all: the reference stream takes it too
                assert _feed(reference, line) == taken
        for line in GOOD[k:]:
            a, b = _feed(live, line), _feed(reference, line)
            assert a == b, (a, b)

    run_profile(profile, prop)


def test_the_property_can_fail() -> None:
    """A refused line that moved the filter would be caught: a taken line does change what follows."""
    live, reference = localiser("bayes"), localiser("bayes")
    for line in GOOD[:3]:
        _feed(live, line), _feed(reference, line)
    assert _feed(live, GOOD[3]) is not None  # taken by one stream only
    a, b = _feed(live, GOOD[4]), _feed(reference, GOOD[4])
    assert a is not None and b is not None and (a["entropy"], a["state"]) != (b["entropy"], b["state"])
