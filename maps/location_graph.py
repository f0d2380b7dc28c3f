"""The location graph: the discrete state space every filter and matcher runs on.

A state is one location *with* one direction of travel. Everything is a plain
numpy array so that kernels (numba) can take the fields directly.

BSD bit order
-------------
Throughout the project a binary semantic descriptor (BSD) is 4 bits in the
order **[front junction, right gap, back junction, left gap]**, i.e. clockwise
from the direction of travel, as in the StreetLearn benchmark files. The
constants :data:`FRONT_JUNCTION`, :data:`RIGHT_GAP`, :data:`BACK_JUNCTION` and
:data:`LEFT_GAP` name the columns.

Headings are compass bearings in degrees: 0 = north, 90 = east (clockwise).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from maps.atomic import atomic_path
from maps.descriptors import N_BSD_BITS, check_bsd
from maps.errors import DataError
from maps.geodesy import on_globe

if TYPE_CHECKING:
    pass

FRONT_JUNCTION, RIGHT_GAP, BACK_JUNCTION, LEFT_GAP = 0, 1, 2, 3
BSD_BIT_NAMES: tuple[str, ...] = ("front_junction", "right_gap", "back_junction", "left_gap")

_FORMAT_VERSION = 1


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class LocationGraph:
    """Immutable directed graph of map locations with headings and BSD bits.

    Parameters
    ----------
    xy
        (N, 2) float64, local metric coordinates in metres (east, north); NaN
        where positions are unknown (some StreetLearn areas).
    heading
        (N,) float64, heading of travel in degrees (compass, clockwise from north).
    succ_indptr, succ_indices
        Directed successors in CSR form: the successors of state ``i`` are
        ``succ_indices[succ_indptr[i]:succ_indptr[i + 1]]``, in a fixed order
        (the order matters for reproducing published tie-breaking).
    bsd
        (N, 4) uint8 map BSD bits, order [front junction, right gap, back junction, left gap].
    latlon
        Optional (N, 2) float64 latitude/longitude in degrees.
    raw
        Optional raw map measurements, each an (N,) float64 array (NaN where
        missing), e.g. ``dist_front_junction_m``.
    name
        Area name.
    source
        Where the graph came from (file, generator and parameters).
    """

    xy: np.ndarray
    heading: np.ndarray
    succ_indptr: np.ndarray
    succ_indices: np.ndarray
    bsd: np.ndarray
    latlon: np.ndarray | None = None
    raw: Mapping[str, np.ndarray] = field(default_factory=dict)
    name: str = "unnamed"
    source: str = ""

    def __post_init__(self) -> None:
        heading = np.asarray(self.heading, dtype=np.float64)
        if heading.ndim != 1:
            raise DataError(f"LocationGraph.heading: expected a 1-D array, got shape {heading.shape}")
        n = heading.shape[0]
        if n == 0:
            raise DataError("LocationGraph: expected at least one location, got 0")
        if not np.all(np.isfinite(heading)):
            raise DataError("LocationGraph.heading: expected finite degrees, found NaN/inf")
        xy = np.asarray(self.xy, dtype=np.float64)
        if xy.shape != (n, 2):
            raise DataError(f"LocationGraph.xy: expected shape ({n}, 2), got {xy.shape}")
        if np.isinf(xy).any():
            raise DataError("LocationGraph.xy: expected finite metres (NaN where a position is unknown), found inf")
        indptr = np.asarray(self.succ_indptr)
        indices = np.asarray(self.succ_indices)
        if indptr.shape != (n + 1,) or not np.issubdtype(indptr.dtype, np.integer):
            raise DataError(f"LocationGraph.succ_indptr: expected {n + 1} integers, got {indptr.dtype} {indptr.shape}")
        if indptr[0] != 0 or np.any(np.diff(indptr) < 0) or indptr[-1] != indices.shape[0]:
            raise DataError("LocationGraph.succ_indptr: expected non-decreasing offsets from 0 to len(succ_indices)")
        if indices.ndim != 1 or (indices.size and not np.issubdtype(indices.dtype, np.integer)):
            raise DataError(f"LocationGraph.succ_indices: expected a 1-D integer array, got {indices.dtype} {indices.shape}")
        if indices.size and (indices.min() < 0 or indices.max() >= n):
            raise DataError(f"LocationGraph.succ_indices: successor index out of range [0, {n})")
        bsd = np.asarray(self.bsd)
        if bsd.shape != (n, N_BSD_BITS):
            raise DataError(f"LocationGraph.bsd: expected shape ({n}, {N_BSD_BITS}), got {bsd.shape}")
        bsd = check_bsd(bsd, "LocationGraph.bsd")
        latlon = None
        if self.latlon is not None:
            latlon = np.asarray(self.latlon, dtype=np.float64)
            if latlon.shape != (n, 2):
                raise DataError(f"LocationGraph.latlon: expected shape ({n}, 2), got {latlon.shape}")
            if not np.isfinite(xy).all():
                raise DataError("LocationGraph.xy: a graph with lat/lon needs every metric position, found NaN")
        raw: dict[str, np.ndarray] = {}
        for key, value in dict(self.raw).items():
            arr = np.asarray(value, dtype=np.float64)
            if arr.shape[:1] != (n,):
                raise DataError(f"LocationGraph.raw[{key!r}]: expected {n} rows, got shape {arr.shape}")
            raw[key] = _frozen(arr)
        set_ = object.__setattr__
        set_(self, "heading", _frozen(heading))
        set_(self, "xy", _frozen(xy))
        # no copy where the dtype already fits (a 10⁷-state map would otherwise hold each array twice)
        set_(self, "succ_indptr", _frozen(indptr.astype(np.int64, copy=False)))
        set_(self, "succ_indices", _frozen(indices.astype(np.int32, copy=False)))
        set_(self, "bsd", _frozen(bsd.astype(np.uint8, copy=False)))
        set_(self, "latlon", None if latlon is None else _frozen(latlon))
        set_(self, "raw", raw)

    # ------------------------------------------------------------------ queries
    @property
    def n_states(self) -> int:
        """Number of states (locations × directions)."""
        return int(self.heading.shape[0])

    @property
    def n_edges(self) -> int:
        """Number of directed successor edges."""
        return int(self.succ_indices.shape[0])

    @functools.cached_property
    def positions_known(self) -> bool:
        """Whether every state has a metric position (read once: the positions are frozen, and a live step asks
        twice per observation)."""
        return bool(np.all(np.isfinite(self.xy)))

    def successors(self, state: int) -> np.ndarray:
        """Successor states of ``state`` in their stored order."""
        return self.succ_indices[self.succ_indptr[state] : self.succ_indptr[state + 1]]

    def out_degree(self) -> np.ndarray:
        """(N,) number of successors of each state."""
        return np.diff(self.succ_indptr)

    def edge_sources(self) -> np.ndarray:
        """(E,) source state of each edge, aligned with ``succ_indices``."""
        return np.repeat(np.arange(self.n_states, dtype=np.int32), self.out_degree())

    # ---------------------------------------------------------------- file I/O
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the graph to a ``.npz`` file atomically."""
        arrays: dict[str, np.ndarray] = {
            "format_version": np.array(_FORMAT_VERSION),
            "xy": self.xy,
            "heading": self.heading,
            "succ_indptr": self.succ_indptr,
            "succ_indices": self.succ_indices,
            "bsd": self.bsd,
            "name": np.array(self.name),
            "source": np.array(self.source),
        }
        if self.latlon is not None:
            arrays["latlon"] = self.latlon
        for key, value in self.raw.items():
            arrays[f"raw__{key}"] = value
        with atomic_path(path, suffix=".npz") as tmp:
            np.savez_compressed(tmp, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> LocationGraph:
        """Read a graph written by :meth:`save`.

        Raises
        ------
        DataError
            If the file is missing, not a readable ``.npz`` (truncated, corrupt),
            lacks a required field, or holds a field of the wrong shape, type or
            range (NaN headings, successors out of range, bits other than 0/1,
            latitudes/longitudes that are not finite degrees).
        """
        path = Path(path)
        if not path.is_file():
            raise DataError(f"{path}: map file not found (expected a LocationGraph .npz)")
        # our own file handle: np.load leaks its own when the archive is corrupt
        with open(path, "rb") as fh:
            try:
                data = np.load(fh, allow_pickle=False)
            except Exception as exc:  # zipfile/OSError/ValueError: all mean "not our file"
                # numpy's own text suggests loading with allow_pickle (running code from the file): never say that
                why = "no .npz archive" if "pickle" in str(exc) else f"{type(exc).__name__}: {exc}"
                raise DataError(f"{path}: not a readable .npz file: not a map written by mapfilter build-map "
                                f"({why})") from exc
            if not isinstance(data, np.lib.npyio.NpzFile):
                raise DataError(f"{path}: a single .npy array, not a LocationGraph .npz archive")
            try:
                with data:
                    return cls._from_npz(data, path)
            except DataError as exc:
                raise DataError(f"{path}: {exc}") from exc
            except Exception as exc:  # noqa: BLE001 - members are read lazily: zlib/zipfile/ValueError/EOFError...
                raise DataError(f"{path}: not a readable LocationGraph .npz ({type(exc).__name__}: {exc})") from exc

    @classmethod
    def _from_npz(cls, data: Mapping[str, np.ndarray], path: Path) -> LocationGraph:
        files = list(data.keys())
        required = ("xy", "heading", "succ_indptr", "succ_indices", "bsd")
        missing = [k for k in required if k not in files]
        if missing:
            raise DataError(f"missing field(s) {missing}; expected a LocationGraph .npz")

        def numeric(key: str) -> np.ndarray:
            arr = data[key]
            if arr.dtype.kind not in "biuf":
                raise DataError(f"field {key!r}: expected numbers, got dtype {arr.dtype}")
            return arr

        def text(key: str, default: str) -> str:
            if key not in files:
                return default
            arr = data[key]
            if arr.ndim != 0 or arr.dtype.kind not in "US":
                raise DataError(f"field {key!r}: expected a text scalar, got {arr.dtype} {arr.shape}")
            return str(arr)

        latlon = numeric("latlon") if "latlon" in files else None
        if latlon is not None:
            ll = np.asarray(latlon, dtype=np.float64)
            if ll.ndim != 2 or ll.shape[1:] != (2,) or not on_globe(ll).all():
                raise DataError("field 'latlon': expected (N, 2) finite latitude/longitude degrees")
        raw = {k[len("raw__"):]: numeric(k) for k in files if k.startswith("raw__")}
        return cls(xy=numeric("xy"), heading=numeric("heading"), succ_indptr=numeric("succ_indptr"),
                   succ_indices=numeric("succ_indices"), bsd=numeric("bsd"), latlon=latlon, raw=raw,
                   name=text("name", path.stem), source=text("source", str(path)))


def csr_from_lists(successors: list[list[int]] | list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Build CSR arrays from a list of successor lists (order kept)."""
    counts = np.fromiter((len(s) for s in successors), dtype=np.int64, count=len(successors))
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    indices = (np.concatenate([np.asarray(s, dtype=np.int64) for s in successors])
               if indptr[-1] else np.zeros(0, dtype=np.int64))
    return indptr, indices.astype(np.int32)
