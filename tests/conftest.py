"""Shared fixtures: the project's own synthetic city and the optional real data in ../shared."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = (REPO / ".." / "shared" / "data").resolve()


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
