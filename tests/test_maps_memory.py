"""Memory estimates of maps and filters, and the refusal of a map that cannot fit before it is allocated."""

from __future__ import annotations

import numpy as np
import pytest

import maps.memory as mem
from maps.build import build_location_graph
from maps.errors import DataError
from maps.synthetic import CityParams, params_for_states, synthetic_buildings, synthetic_city, synthetic_roads


def _array_bytes(g) -> int:
    arrays = [g.xy, g.heading, g.succ_indptr, g.succ_indices, g.bsd, g.latlon, *g.raw.values()]
    return sum(a.nbytes for a in arrays if a is not None)


def test_graph_estimate_is_the_bytes_of_its_arrays():
    g = synthetic_city(seed=2)
    assert mem.graph_nbytes(g.n_states, g.n_edges, latlon=True, n_raw=len(g.raw)) == _array_bytes(g)
    assert len(g.raw) == mem.N_RAW_DEFAULT
    assert mem.graph_nbytes(g.n_states, g.n_edges, latlon=False) == _array_bytes(g) - g.latlon.nbytes
    assert mem.build_nbytes(1000) == mem.graph_nbytes(1000) + 1000 * mem.BUILD_BYTES_PER_STATE


def test_filter_estimate_and_check(monkeypatch):
    assert mem.filter_nbytes(1000, 2000, per_state=24, per_transition=16, fixed=100) == 24_000 + 32_000 + 100
    with pytest.raises(DataError, match="non-negative"):
        mem.filter_nbytes(10, 10, -1, 0)
    monkeypatch.setattr(mem, "available_bytes", lambda: (1 << 30, "test"))
    assert mem.check_filter_memory(10, 20, 8, 8, "histogram filter") == 240
    with pytest.raises(DataError, match=r"histogram filter on 1,000,000 states and 2,000,000 transitions: "
                                        r"needs about 3\.73 GiB, only 1\.00 GiB available \(test\)"):
        mem.check_filter_memory(1_000_000, 2_000_000, 2000, 1000, "histogram filter")


def test_check_fits_message_gives_estimate_and_available():
    assert mem.check_fits(100, "x", available=100) == 100
    with pytest.raises(DataError, match=r"^map of 5 states: needs about 2\.00 GiB, only 1\.50 GiB available \(given\)"):
        mem.check_fits(2 << 30, "map of 5 states", available=3 << 29)


def test_available_memory_sources(tmp_path, monkeypatch):
    avail, source = mem.available_bytes()
    assert avail is None or avail > 0 and source
    info = tmp_path / "meminfo"
    info.write_text("MemTotal:       24683588 kB\nMemFree:  1 kB\nMemAvailable:   2048 kB\n")
    assert mem._meminfo_available(info) == 2048 * 1024
    assert mem._meminfo_available(tmp_path / "missing") is None
    # a container's cgroup caps what the host reports
    (tmp_path / "memory.max").write_text("1000000\n")
    (tmp_path / "memory.current").write_text("400000\n")
    assert mem._cgroup_headroom(tmp_path) == 600000
    (tmp_path / "memory.max").write_text("max\n")
    assert mem._cgroup_headroom(tmp_path) is None
    assert mem._cgroup_headroom(tmp_path / "none") is None
    monkeypatch.setattr(mem, "_meminfo_available", lambda: 10 << 30)
    monkeypatch.setattr(mem, "_cgroup_headroom", lambda: 1 << 30)
    assert mem.available_bytes() == (1 << 30, "the memory cgroup's limit minus its usage")
    monkeypatch.setattr(mem, "_cgroup_headroom", lambda: None)
    assert mem.available_bytes() == (10 << 30, "MemAvailable in /proc/meminfo")
    monkeypatch.setattr(mem, "_meminfo_available", lambda: None)
    monkeypatch.setattr(mem.os, "sysconf", lambda name: {"SC_AVPHYS_PAGES": 1000, "SC_PAGE_SIZE": 4096}[name])
    assert mem.available_bytes() == (4096000, "free physical pages (os.sysconf)")

    def no_sysconf(name):
        raise ValueError(name)

    monkeypatch.setattr(mem.os, "sysconf", no_sysconf)
    avail, source = mem.available_bytes()
    assert avail is None and "not checked" in source
    assert mem.check_fits(1 << 50, "anything") == 1 << 50  # unknown: not refused, and available_bytes says why


def test_synthetic_city_too_large_is_refused_before_anything_is_generated(monkeypatch):
    import maps.synthetic as synthetic

    def must_not_run(*args, **kwargs):
        raise AssertionError("the city was generated before the memory check")

    monkeypatch.setattr(mem, "available_bytes", lambda: (256 << 20, "test"))
    monkeypatch.setattr(synthetic, "synthetic_roads", must_not_run)
    with pytest.raises(DataError, match=r"synthetic city of about 1,0\d\d,\d{3} states \(\d+ × \d+ blocks at 10 m\): "
                                        r"needs about 0\.\d\d GiB, only 0\.25 GiB available \(test\)"):
        synthetic_city(params=params_for_states(1e6))


def test_map_too_large_is_refused_before_sampling(monkeypatch):
    import maps.build as build

    params = CityParams(blocks_x=4, blocks_y=4)
    rng = np.random.default_rng(0)
    roads = synthetic_roads(params, rng)
    buildings = synthetic_buildings(roads, params, rng)
    fits = build_location_graph(roads, buildings, spacing=1.0)

    def must_not_run(*args, **kwargs):
        raise AssertionError("states were sampled before the memory check")

    monkeypatch.setattr(build, "sample_locations", must_not_run)
    need = mem.build_nbytes(fits.n_states)
    monkeypatch.setattr(mem, "available_bytes", lambda: (need - 1, "test"))
    with pytest.raises(DataError, match=rf"synthetic: map of {fits.n_states:,} states at 1 m: needs about"):
        build_location_graph(roads, buildings, spacing=1.0)
