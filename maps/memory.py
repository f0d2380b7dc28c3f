"""Memory estimates of maps and filters, and the refusal of work that cannot fit, before it allocates.

A map of N states with E successor edges holds ``graph_nbytes(N, E)`` bytes
(the arrays of :class:`~maps.location_graph.LocationGraph`); building it needs
more for a while (roads, buildings, ray-casting inputs): ``build_nbytes``, a
per-state figure measured on synthetic cities and OpenStreetMap extracts (see
:data:`BUILD_BYTES_PER_STATE`). A filter states its own costs per state and per
transition and calls :func:`check_filter_memory` before allocating.

What is available is read from ``/proc/meminfo`` (``MemAvailable``) and capped
by the cgroup limit of a container; elsewhere from ``os.sysconf``. Where neither
exists the check is skipped, and :func:`available_bytes` says so.

Examples
--------
>>> graph_nbytes(1_000_000) < 200 * 2**20
True
>>> check_fits(2**20, "a small job", available=2**30)  # fits: returns the estimate
1048576
"""

from __future__ import annotations

import os
from pathlib import Path

from maps.errors import DataError

GiB = float(1 << 30)

# bytes per state of LocationGraph: xy (2 float64), heading (float64), succ_indptr (int64), bsd (4 uint8),
# latlon (2 float64) and the raw measurements (float64 each): 8 BSD ones + edge_id, offset_m, direction
N_RAW_DEFAULT = 11
_PER_STATE_FIXED = 16 + 8 + 8 + 4
_PER_LATLON = 16
_PER_EDGE = 4  # succ_indices, int32

# Peak resident memory of building a map, above the graph it returns, per state (roads, buildings, building
# edges and their grid, sampling and BSD temporaries). Measured with ``python -m evaluation.benchmarks.bench_scale``
# as ("build peak" - "RSS before build") / states - graph_nbytes / states on synthetic cities of 10⁶ and 2·10⁶
# states at 10 m and 10⁶ at 2 m: 148-232 B, of which ~60 B are libraries the first build loads (~60 MiB, once).
BUILD_BYTES_PER_STATE = 200


def graph_nbytes(n_states: int, n_edges: int | None = None, latlon: bool = True, n_raw: int = N_RAW_DEFAULT) -> int:
    """Bytes of the arrays of a location graph of ``n_states`` states and ``n_edges`` successor edges.

    Parameters
    ----------
    n_states
        Number of states.
    n_edges
        Number of successor edges (default: ``1.15 · n_states``, a road map's typical count).
    latlon
        Whether the graph stores latitude/longitude.
    n_raw
        Number of raw per-state measurements (float64 each).
    """
    n_edges = int(round(1.15 * n_states)) if n_edges is None else int(n_edges)
    per_state = _PER_STATE_FIXED + (_PER_LATLON if latlon else 0) + 8 * n_raw
    return int(n_states) * per_state + 8 + n_edges * _PER_EDGE


def build_nbytes(n_states: int, n_edges: int | None = None) -> int:
    """Peak bytes of building a map of ``n_states`` states: the graph plus :data:`BUILD_BYTES_PER_STATE` each."""
    return graph_nbytes(n_states, n_edges) + int(n_states) * BUILD_BYTES_PER_STATE


def filter_nbytes(n_states: int, n_transitions: int, per_state: float, per_transition: float,
                  fixed: float = 0.0) -> int:
    """Bytes of a filter: ``n_states · per_state + n_transitions · per_transition + fixed``.

    The costs are the filter's own (its belief, likelihood tables, chain arrays …);
    ``n_states`` and ``n_transitions`` are those of the chain it runs on.
    """
    if min(n_states, n_transitions, per_state, per_transition, fixed) < 0:
        raise DataError("filter_nbytes: counts and costs must be non-negative")
    return int(n_states * per_state + n_transitions * per_transition + fixed)


def _meminfo_available(meminfo: Path = Path("/proc/meminfo")) -> int | None:
    try:
        for line in meminfo.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def _cgroup_headroom(root: Path = Path("/sys/fs/cgroup")) -> int | None:
    """Limit minus usage of the memory cgroup under ``root`` (v2, then v1); None without a finite limit."""
    pairs = ((root / "memory.max", root / "memory.current"),
             (root / "memory" / "memory.limit_in_bytes", root / "memory" / "memory.usage_in_bytes"))
    for limit_path, usage_path in pairs:
        try:
            limit_text = limit_path.read_text().strip()
            if limit_text == "max":
                return None
            limit, usage = int(limit_text), int(usage_path.read_text().strip())
        except (OSError, ValueError):
            continue
        if limit >= 1 << 60:  # v1 writes "no limit" as a huge number
            return None
        return max(0, limit - usage)
    return None


def available_bytes() -> tuple[int | None, str]:
    """Memory available to this process now, and where the figure comes from.

    Returns
    -------
    bytes, source
        ``MemAvailable`` of ``/proc/meminfo`` (capped by the cgroup's limit
        minus its usage when that is lower), else free physical pages from
        ``os.sysconf``; ``(None, reason)`` when none can be read.
    """
    avail = _meminfo_available()
    source = "MemAvailable in /proc/meminfo"
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
            source = "free physical pages (os.sysconf)"
        except (ValueError, OSError, AttributeError):
            return None, "no /proc/meminfo and no os.sysconf page counts: memory not checked"
    headroom = _cgroup_headroom()
    if headroom is not None and headroom < avail:
        return headroom, "the memory cgroup's limit minus its usage"
    return int(avail), source


def check_fits(estimate: int, what: str, available: int | None = None) -> int:
    """Refuse ``what`` with a :class:`DataError` when its ``estimate`` (bytes) exceeds the memory available.

    Parameters
    ----------
    estimate
        Bytes the work will need at its peak.
    what
        What is refused, for the message (e.g. ``"map of 12,000,000 states"``).
    available
        Bytes available (default: :func:`available_bytes`).

    Returns
    -------
    int
        The estimate, when it fits (or when the available memory cannot be read).
    """
    source = "given"
    if available is None:
        available, source = available_bytes()
        if available is None:
            return int(estimate)
    if estimate > available:
        raise DataError(f"{what}: needs about {estimate / GiB:.2f} GiB, only {available / GiB:.2f} GiB available "
                        f"({source}); use a smaller map or free memory")
    return int(estimate)


def check_filter_memory(n_states: int, n_transitions: int, per_state: float, per_transition: float,
                        what: str, fixed: float = 0.0) -> int:
    """:func:`check_fits` for a filter of :func:`filter_nbytes` bytes; the filters call it before allocating."""
    return check_fits(filter_nbytes(n_states, n_transitions, per_state, per_transition, fixed),
                      f"{what} on {n_states:,} states and {n_transitions:,} transitions")


#: builds of at least this many states hand their scratch back to the system when they end (below it the heap's
#: free pages are few, and a small build — the tests make thousands — should not pay the call)
RELEASE_AFTER_STATES = 100_000


def release_free_memory(n_states: int | None = None) -> bool:
    """Hand the C heap's free pages back to the system (glibc's ``malloc_trim``); False where there is none, or
    after a build of ``n_states`` below :data:`RELEASE_AFTER_STATES` (None: whatever the build).

    A large build (a map, a filter's along-road tables) frees arrays of tens of
    MiB in an order the heap cannot return by itself: glibc serves allocations
    below its mmap threshold (which grows up to 32 MiB as large arrays are
    freed) from the heap and keeps their pages once freed, so a large build
    can leave far more resident than it holds. This frees nothing in use and
    takes milliseconds.
    """
    global _TRIM
    if n_states is not None and n_states < RELEASE_AFTER_STATES:
        return False
    if _TRIM is None:
        import ctypes
        import ctypes.util

        name = ctypes.util.find_library("c")
        try:
            lib = ctypes.CDLL(name) if name else None
        except OSError:  # a C library that cannot be loaded by name: nothing to hand back through it
            lib = None
        _TRIM = getattr(lib, "malloc_trim", False) if lib is not None else False
    if not _TRIM:
        return False
    _TRIM(0)
    return True


_TRIM = None  # malloc_trim, once looked up (False where the C library has none: musl, macOS, Windows)
