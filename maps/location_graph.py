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

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from maps.atomic import atomic_path
from maps.errors import DataError

FRONT_JUNCTION, RIGHT_GAP, BACK_JUNCTION, LEFT_GAP = 0, 1, 2, 3
BSD_BIT_NAMES: tuple[str, ...] = ("front_junction", "right_gap", "back_junction", "left_gap")
N_BSD_BITS = 4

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
        if not np.all((bsd == 0) | (bsd == 1)):
            raise DataError("LocationGraph.bsd: expected bits 0/1 only")
        latlon = None
        if self.latlon is not None:
            latlon = np.asarray(self.latlon, dtype=np.float64)
            if latlon.shape != (n, 2):
                raise DataError(f"LocationGraph.latlon: expected shape ({n}, 2), got {latlon.shape}")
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

    @property
    def positions_known(self) -> bool:
        """Whether every state has a metric position."""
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

    def predecessors_csr(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reverse adjacency in CSR form.

        Returns
        -------
        indptr, indices, edge_ids
            The predecessors of ``j`` are ``indices[indptr[j]:indptr[j+1]]``;
            ``edge_ids`` gives the position of each such edge in ``succ_indices``.
        """
        src = self.edge_sources()
        order = np.argsort(self.succ_indices, kind="stable")
        counts = np.bincount(self.succ_indices, minlength=self.n_states)
        indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        return indptr, src[order].astype(np.int32), order.astype(np.int64)

    def to_networkx(self):  # noqa: ANN201 - networkx is an optional view
        """The graph as a ``networkx.DiGraph`` with node attributes heading, x, y and bsd."""
        import networkx as nx

        g = nx.DiGraph(name=self.name)
        for i in range(self.n_states):
            g.add_node(i, heading=float(self.heading[i]), x=float(self.xy[i, 0]), y=float(self.xy[i, 1]),
                       bsd=tuple(int(b) for b in self.bsd[i]))
        g.add_edges_from(zip(self.edge_sources().tolist(), self.succ_indices.tolist()))
        return g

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
            If the file is missing or lacks a required field.
        """
        path = Path(path)
        if not path.is_file():
            raise DataError(f"{path}: map file not found (expected a LocationGraph .npz)")
        try:
            data = np.load(path, allow_pickle=False)
        except Exception as exc:  # zipfile/OSError/ValueError: all mean "not our file"
            raise DataError(f"{path}: not a readable .npz file ({exc})") from exc
        with data:
            required = ("xy", "heading", "succ_indptr", "succ_indices", "bsd")
            missing = [k for k in required if k not in data.files]
            if missing:
                raise DataError(f"{path}: missing field(s) {missing}; expected a LocationGraph .npz")
            raw = {k[len("raw__"):]: data[k] for k in data.files if k.startswith("raw__")}
            return cls(
                xy=data["xy"],
                heading=data["heading"],
                succ_indptr=data["succ_indptr"],
                succ_indices=data["succ_indices"],
                bsd=data["bsd"],
                latlon=data["latlon"] if "latlon" in data.files else None,
                raw=raw,
                name=str(data["name"]) if "name" in data.files else path.stem,
                source=str(data["source"]) if "source" in data.files else str(path),
            )


def csr_from_lists(successors: list[list[int]] | list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Build CSR arrays from a list of successor lists (order kept)."""
    counts = np.fromiter((len(s) for s in successors), dtype=np.int64, count=len(successors))
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    indices = (np.concatenate([np.asarray(s, dtype=np.int64) for s in successors])
               if indptr[-1] else np.zeros(0, dtype=np.int64))
    return indptr, indices.astype(np.int32)
