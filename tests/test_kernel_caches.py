"""The suite's guard against numba's stale caches (tests/conftest.py): a changed kernel file clears them all."""

from __future__ import annotations

import os

from conftest import stale_kernel_caches


def _tree(tmp_path):
    pkg = tmp_path / "mapfilter"
    (pkg / "__pycache__").mkdir(parents=True)
    kernel = pkg / "_kernel.py"
    kernel.write_text("from numba import njit\n")
    plain = pkg / "plain.py"
    plain.write_text("x = 1\n")
    caches = [pkg / "__pycache__" / "_caller.f-1.py311.nbi", pkg / "__pycache__" / "_caller.f-1.py311.1.nbc"]
    for c in caches:
        c.write_bytes(b"")
    return kernel, plain, caches


def _age(path, seconds):
    t = path.stat().st_mtime + seconds
    os.utime(path, (t, t))


def test_caches_newer_than_every_kernel_file_are_kept(tmp_path):
    kernel, _, _ = _tree(tmp_path)
    _age(kernel, -100)
    assert stale_kernel_caches(tmp_path) == []


def test_a_kernel_file_changed_after_a_cache_clears_them_all(tmp_path):
    kernel, plain, caches = _tree(tmp_path)
    _age(kernel, -100)
    _age(plain, +100)  # a file without kernels: no cache depends on it
    assert stale_kernel_caches(tmp_path) == []
    _age(kernel, +200)
    assert sorted(stale_kernel_caches(tmp_path)) == sorted(caches)


def test_no_caches_nothing_to_clear(tmp_path):
    (tmp_path / "mapfilter").mkdir()
    assert stale_kernel_caches(tmp_path) == []
