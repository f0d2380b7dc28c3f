"""Shared fixtures: the project's own synthetic city and the optional real data in ../shared."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = (REPO / ".." / "shared" / "data").resolve()
KERNEL_PACKAGES = ("mapfilter", "maps", "observation_models", "evaluation")


def stale_kernel_caches(root: Path = REPO) -> list[Path]:
    """numba's cache files under ``root``'s packages, all of them, when a file with kernels is newer than one of
    the caches' indexes; else none.

    numba checks a cached kernel only against its own file. A kernel cached in one file that calls a kernel of
    another (``step_route`` → ``predict_dense``) keeps the callee's old code after that file changes, and the
    tests would run it, silently. CI starts from a clean clone; a working tree may not.
    """
    caches = [p for pkg in KERNEL_PACKAGES for p in (root / pkg).rglob("__pycache__/*.nb[ic]")]
    indexes = [p.stat().st_mtime for p in caches if p.suffix == ".nbi"]
    if not indexes:
        return []
    oldest = min(indexes)
    for pkg in KERNEL_PACKAGES:
        for src in (root / pkg).rglob("*.py"):
            if src.stat().st_mtime > oldest and "njit" in src.read_text(encoding="utf-8", errors="ignore"):
                return caches
    return []


if "NUMBA_CACHE_DIR" not in os.environ:  # caches elsewhere are the user's to manage
    _stale = stale_kernel_caches()
    for _path in _stale:
        _path.unlink(missing_ok=True)
    if _stale:
        print(f"conftest: {len(_stale)} numba cache files removed: a file with kernels changed after they were "
              "written (numba would keep its callers' old code)", file=sys.stderr)


def shared_path(*parts: str) -> Path:
    """A path under ../shared/data, or skip the test with the reason it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real data not present: {path} (place the shared data at ../shared to run this check)")
    return path


@pytest.fixture(scope="session")
def streetlearn_dir() -> Path:
    """../shared/data/streetlearn, skipping when absent."""
    return shared_path("streetlearn")


@pytest.fixture(scope="session")
def osm_dir() -> Path:
    """../shared/data/osm, skipping when absent."""
    return shared_path("osm")


# ----------------------------------------------------------------------------- hypothesis profiles
# "fast" runs in the default suite (a few examples per reader); "long" runs with the slow checks (-m slow).
# Property-based tests take the profile as a parameter (see tests/test_fuzz_readers.py: fuzz_profiles).
try:
    from hypothesis import HealthCheck, settings

    settings.register_profile("fast", max_examples=40, deadline=None, derandomize=True,
                              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    settings.register_profile("long", max_examples=1000, deadline=None,
                              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
except ImportError:  # pragma: no cover - hypothesis is in the test extra
    pass
