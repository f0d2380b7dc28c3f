"""Property-based fuzzing of the model entry points through the filters, and of the sequence-file reader.

The property, as for the readers (tests/test_fuzz_readers.py): a ``DataError``
with a message, or a valid result — a belief that is finite, non-negative
and sums to 1 — never another exception, never NaN out. Models return
arbitrary arrays (wrong shapes, NaN, ±inf, all -inf); transition models
arbitrary move log-likelihoods; sequence files arbitrary bytes and mutated
rows.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from test_fuzz_readers import PROFILES, expect_data_error_or, run_profile  # noqa: E402

from mapfilter import HistogramFilter, NoUTurn, OdometryMotion, ParticleFilter, ViterbiMatcher  # noqa: E402
from maps.errors import DataError  # noqa: E402
from maps.location_graph import LocationGraph, csr_from_lists  # noqa: E402
from observation_models.base import ObservationModel, TransitionModel  # noqa: E402

N = 12


def _graph() -> LocationGraph:
    succ = [[(i + 1) % N, (i + 3) % N] for i in range(N)]
    ip, ix = csr_from_lists(succ)
    rng = np.random.default_rng(0)
    return LocationGraph(xy=np.column_stack([np.arange(N) * 2.0, np.zeros(N)]), heading=rng.uniform(0, 360, N),
                         succ_indptr=ip, succ_indices=ix, bsd=rng.integers(0, 2, (N, 4)),
                         latlon=np.column_stack([np.zeros(N), np.arange(N) * 2e-5]))


GRAPH = _graph()
VALUES = st.sampled_from([0.0, -1.0, -50.0, 3.0, -np.inf, np.inf, np.nan, 1e308, -1e308])


class Scripted(ObservationModel):
    """Returns whatever the test scripted: any shape, any values."""

    def __init__(self, outputs: list[Any]) -> None:
        self.outputs = outputs

    def log_likelihood(self, observation: Any, graph: LocationGraph) -> np.ndarray:
        return self.outputs[int(observation) % len(self.outputs)]

    def simulate(self, state: int, graph: LocationGraph, rng: np.random.Generator) -> int:
        return 0


class ScriptedMoves(TransitionModel):
    """Transition log-likelihoods from a script (no fast path: the general one is exercised)."""

    def __init__(self, outputs: list[Any], conditional: bool) -> None:
        self.outputs, self.conditional = outputs, conditional

    def log_likelihood(self, measurement: Any, moves: Any) -> np.ndarray:
        out = self.outputs[int(measurement) % len(self.outputs)]
        return out[: len(moves)] if isinstance(out, np.ndarray) and out.ndim == 1 and len(out) >= len(moves) else out

    def simulate(self, moves: Any, rng: np.random.Generator) -> np.ndarray:
        return np.zeros(len(moves))


@st.composite
def arrays(draw: Any, length: int) -> Any:
    """A log-likelihood array: mostly of the right length, sometimes not, any values."""
    n = draw(st.sampled_from([length, length, length, length - 1, length + 2, 0]))
    kind = draw(st.sampled_from(["mixed", "all -inf", "finite"]))
    if kind == "all -inf":
        return np.full(n, -np.inf)
    elements = VALUES if kind == "mixed" else st.floats(-100, 10)
    values = draw(st.lists(elements, min_size=n, max_size=n))
    if draw(st.booleans()) and n > 1:
        return np.asarray(values).reshape(1, -1)  # a wrong number of dimensions
    return np.asarray(values, dtype=np.float64)


def _valid_belief(belief: Any) -> None:
    p = belief.probabilities
    assert p.shape == (N,) and np.all(np.isfinite(p)) and np.all(p >= 0)
    assert abs(p.sum() - 1.0) < 1e-9


@pytest.mark.parametrize("profile", PROFILES)
def test_observation_outputs_through_the_filters(profile: str) -> None:
    @given(st.lists(arrays(N), min_size=1, max_size=4), st.lists(st.integers(0, 3), min_size=1, max_size=6),
           st.sampled_from(["histogram", "particle", "viterbi"]))
    def prop(outputs: list[Any], script: list[int], kind: str) -> None:
        model = Scripted(outputs)
        if kind == "viterbi":
            expect_data_error_or(lambda: ViterbiMatcher(GRAPH, model).match(np.array(script)),
                                 lambda r: None if np.all(r.routes >= -1) else pytest.fail("bad route"))
            return
        filt = HistogramFilter(GRAPH, model, motion=NoUTurn()) if kind == "histogram" else \
            ParticleFilter(GRAPH, model, 64, seed=1)

        def run() -> list[Any]:
            return list(filt.run(script))

        expect_data_error_or(run, lambda beliefs: [_valid_belief(b) for b in beliefs])

    run_profile(profile, prop)


@pytest.mark.parametrize("profile", PROFILES)
def test_transition_outputs_through_the_filters(profile: str) -> None:
    from _filter_graphs import Flat

    @given(st.lists(arrays(2 * N), min_size=1, max_size=3), st.lists(st.integers(0, 2), min_size=1, max_size=5),
           st.booleans(), st.sampled_from(["histogram", "particle"]))
    def prop(outputs: list[Any], script: list[int], conditional: bool, kind: str) -> None:
        model = ScriptedMoves(outputs, conditional)
        filt = HistogramFilter(GRAPH, Flat(), model) if kind == "histogram" else \
            ParticleFilter(GRAPH, Flat(), 64, model, seed=2)
        expect_data_error_or(lambda: list(filt.run([0] * (len(script) + 1), script)),
                             lambda beliefs: [_valid_belief(b) for b in beliefs])

    run_profile(profile, prop)


@pytest.mark.parametrize("profile", PROFILES)
def test_odometry_measurements_through_a_dense_filter(profile: str) -> None:
    from _filter_graphs import Flat

    from observation_models.odometry import OdometryModel

    @given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=3), st.none()),
                    min_size=1, max_size=4))
    def prop(distances: list[Any]) -> None:
        filt = HistogramFilter(GRAPH, Flat(), OdometryModel(0.1, 1.0), OdometryMotion(max_distance_m=20.0))
        expect_data_error_or(lambda: list(filt.run([0] * (len(distances) + 1), distances)),
                             lambda beliefs: [_valid_belief(b) for b in beliefs])

    run_profile(profile, prop)


ROW = {"time": 0.0, "front": 1, "right": 0, "back": 1, "left": 0, "heading_deg": 90.0, "distance_m": 10.0,
       "lat": 40.7, "lon": -74.0}


@pytest.mark.parametrize("profile", PROFILES)
def test_sequence_files(profile: str, tmp_path_factory: Any) -> None:
    from evaluation.dense.sequence_files import read_sequence

    folder: Path = tmp_path_factory.mktemp("seqfuzz")

    @given(st.lists(st.dictionaries(st.sampled_from(sorted(ROW) + ["bits", "extra"]),
                                    st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5),
                                              st.text(max_size=4), st.none(), st.lists(st.integers(0, 2), max_size=5))),
                    min_size=1, max_size=5),
           st.binary(max_size=64), st.sampled_from(["jsonl", "csv", "bytes"]))
    def prop(rows: list[dict[str, Any]], noise: bytes, fmt: str) -> None:
        path = folder / ("route.csv" if fmt == "csv" else "route.jsonl")
        if fmt == "bytes":
            path.write_bytes(noise)
        elif fmt == "jsonl":
            path.write_text("\n".join(json.dumps({**ROW, **r}) for r in rows))
        else:
            keys = sorted({k for r in rows for k in r} | set(ROW))
            lines = [",".join(keys)] + [",".join(str({**ROW, **r}.get(k, "")) for k in keys) for r in rows]
            path.write_text("\n".join(lines))
        expect_data_error_or(lambda: read_sequence(path),
                             lambda seq: None if seq.n_steps >= 1 else pytest.fail("an empty sequence"))

    run_profile(profile, prop)


def test_the_properties_catch_a_filter_that_returns_nan(monkeypatch) -> None:
    """The property can fail: a filter leaking NaN is caught (so the fuzzing above is not vacuous)."""
    belief_like = type("B", (), {"probabilities": np.full(N, np.nan)})()
    with pytest.raises(AssertionError):
        _valid_belief(belief_like)
    with pytest.raises(DataError):
        HistogramFilter(GRAPH, Scripted([np.full(N, np.nan)])).step(0)
