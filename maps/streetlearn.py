"""Loader for the StreetLearn Manhattan route-localisation benchmark.

An *area folder* holds the files published with "You Are Here" (Samano, Zhou,
Calway 2020), see ``data/streetlearn/README.md`` of the shared data:

``graph.mat``            headings (``gsv_yaw``) and 1-based ``neighbor`` lists
``coords.csv``           latitude, longitude, yaw, city (optional)
``highway_flags.mat``    ``highway_flag`` (optional)
``bsd_<net>.mat``        map ``BSDs`` (OSM) and ``CNNs`` (bits predicted by CNN ``<net>``)
``es_<scale>.mat``       ``x`` (map-tile embedding) and ``y`` (panorama embedding)
``mes_<variant>.mat``    the same for multi-modal 2.5-D embeddings
``test_routes_500.mat``  ``test_route`` (R×40, 1-based)
``test_turns_500_<t>.mat`` ``test_turn`` (R×39)
``reference/*.mat``      published ``ranking`` and ``best_estimated_top5_routes``

MATLAB's 1-based indices become 0-based in exactly one place:
:func:`_to_zero_based`.
"""

from __future__ import annotations

import csv
import functools
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from maps.descriptors import N_BSD_BITS, check_bsd
from maps.errors import DataError
from maps.geodesy import equidistant_xy
from maps.location_graph import LocationGraph, csr_from_lists

_BSD_RE = re.compile(r"^bsd_(?P<net>[A-Za-z0-9]+)\.mat$")
_ES_RE = re.compile(r"^es_(?P<scale>s\d+)\.mat$")
_MES_RE = re.compile(r"^mes_(?P<variant>[A-Za-z0-9]+)\.mat$")
_PREFERRED_MAP_BSD = "resnet18"  # any bsd_<net>.mat carries the same OSM bits


def _numbers(value: Any, where: str) -> np.ndarray:
    """``value`` as a float64 array, or a DataError naming ``where`` (text, cells and structs are not numbers)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        kind = getattr(np.asarray(value), "dtype", type(value))
        raise DataError(f"{where}: expected numbers, got {kind}") from exc
    return arr


def _to_zero_based(index: np.ndarray, n: int, where: str) -> np.ndarray:
    """Convert MATLAB 1-based indices to 0-based, checking the range [1, n]."""
    idx = _numbers(index, where)
    if idx.size and not np.all(np.isfinite(idx)):
        raise DataError(f"{where}: expected 1-based integer indices in [1, {n}], found NaN or inf")
    if idx.size and (np.any(idx != np.round(idx)) or idx.min() < 1 or idx.max() > n):
        raise DataError(f"{where}: expected 1-based integer indices in [1, {n}], "
                        f"got values in [{idx.min():g}, {idx.max():g}]")
    return idx.astype(np.int64) - 1


def _loadmat(path: Path) -> dict[str, Any]:
    import io

    import scipy.io

    from maps.matfile import MatFileError, check_mat_bytes

    if not path.is_file():
        raise DataError(f"{path}: file not found")
    data = path.read_bytes()
    try:
        check_mat_bytes(data)  # scipy's reader can crash the interpreter on a damaged file: check it first
        return scipy.io.loadmat(io.BytesIO(data), mat_dtype=True)
    except MatFileError as exc:
        raise DataError(f"{path}: not a readable MATLAB .mat file (damaged: {exc})") from exc
    except Exception as exc:  # scipy raises several types for corrupt files
        raise DataError(f"{path}: not a readable MATLAB .mat file ({exc})") from exc


def _field(mat: dict[str, Any], name: str, path: Path) -> np.ndarray:
    if name not in mat:
        found = sorted(k for k in mat if not k.startswith("__"))
        raise DataError(f"{path}: missing variable {name!r} (found {found})")
    return mat[name]


def _routes_struct(path: Path, fields: tuple[str, ...]) -> np.ndarray:
    """The 1×N struct array ``routes`` of a benchmark .mat, with the given fields checked."""
    routes = _field(_loadmat(path), "routes", path)
    if routes.dtype.names is None or routes.ndim != 2 or routes.shape[0] != 1:
        raise DataError(f"{path}: 'routes' must be a 1×N struct array, got {routes.dtype} {routes.shape}")
    missing = [f for f in fields if f not in routes.dtype.names]
    if missing:
        raise DataError(f"{path}: 'routes' lacks field(s) {missing} (has {list(routes.dtype.names)})")
    return routes[0]


def _stack_rows(routes: np.ndarray, name: str, width: int | None, path: Path) -> np.ndarray:
    rows = [_numbers(r[name], f"{path}: routes({i + 1}).{name}").ravel() for i, r in enumerate(routes)]
    lengths = {len(r) for r in rows}
    if len(lengths) != 1 or (width is not None and lengths != {width}) or 0 in lengths:
        want = f"{width} values" if width is not None else "the same number of values (at least one)"
        raise DataError(f"{path}: routes.{name} must hold {want} per location, found lengths {sorted(lengths)}")
    return np.vstack(rows)


def _finite(values: np.ndarray, where: str) -> np.ndarray:
    if not np.all(np.isfinite(values)):
        first = int(np.flatnonzero(~np.isfinite(values.reshape(len(values), -1)).any(axis=1))[0])
        raise DataError(f"{where}: expected finite numbers, found NaN or inf (location {first + 1}, 1-based)")
    return values


def _bits(values: np.ndarray, where: str) -> np.ndarray:
    if values.ndim != 2:
        raise DataError(f"{where}: expected {N_BSD_BITS} bits per location, got shape {values.shape}")
    return check_bsd(values, where)


def _scalar_or_nan(value: np.ndarray, where: str, reducer: Any = None) -> float:
    arr = _numbers(value, where).ravel()
    if arr.size == 0:
        return float("nan")
    return float(reducer(arr)) if reducer is not None else float(arr[0])


_LATLON_RANGE = ((-90.0, 90.0), (-180.0, 180.0))


def _coords_row(row: list[str], path: Path, lineno: int) -> tuple[float, float]:
    """(latitude, longitude) of one ``coords.csv`` row, each finite and in range."""
    if len(row) < 2:
        raise DataError(f"{path}: row {lineno}: expected 'latitude,longitude,yaw,city', got {row}")
    values = []
    for col, (name, (lo, hi)) in enumerate(zip(("latitude", "longitude"), _LATLON_RANGE)):
        try:
            v = float(row[col])
        except ValueError as exc:
            raise DataError(f"{path}: row {lineno}, column {col + 1} ({name}): expected a number, "
                            f"got {row[col]!r}") from exc
        if not (np.isfinite(v) and lo <= v <= hi):
            raise DataError(f"{path}: row {lineno}, column {col + 1} ({name}): expected degrees in "
                            f"[{lo:g}, {hi:g}], got {row[col]!r}")
        values.append(v)
    return values[0], values[1]


@dataclass(frozen=True)
class ObservationTable:
    """Observations of one source for every location of an area.

    Attributes
    ----------
    source
        Source name, e.g. ``"bsd:resnet18"`` or ``"es:s1"``.
    kind
        ``"bsd"`` (``query`` holds N×4 bits predicted from images) or
        ``"embedding"`` (``query`` holds the panorama embedding ``y`` and
        ``map_values`` the map-tile embedding ``x``).
    query
        What a user at location ``i`` observes: ``query[i]``.
    map_values
        Embedding of each map location (embeddings only; BSD map bits are the
        graph's ``bsd``).
    """

    source: str
    kind: str
    query: np.ndarray
    map_values: np.ndarray | None = None


@dataclass(frozen=True)
class ReferenceResult:
    """Published result of the reference route search.

    Attributes
    ----------
    ranking
        (R, L) uint8 as published: the position (1-based) of the first of the
        reported best routes whose last 5 locations equal the truth, 0 if none.
        Most files report only the best route (values 0/1); wallstreet5k's
        ``bsd_turns1`` reports the top 5 (values 0..5).
    top5_routes
        ``top5_routes[r][m]`` (k × (m+1) int, 0-based) the best k ≤ 5 routes of
        route ``r`` after ``m + 1`` observations.
    """

    ranking: np.ndarray
    top5_routes: list[list[np.ndarray]]

    @property
    def top1_hits(self) -> np.ndarray:
        """(R, L) bool: the best route's last 5 locations equal the truth."""
        return self.ranking == 1

    @property
    def top1(self) -> np.ndarray:
        """Published top-1 accuracy per route length (the last-5 criterion)."""
        return self.top1_hits.mean(axis=0)


class StreetLearnArea:
    """One area folder of the StreetLearn benchmark.

    Parameters
    ----------
    folder
        The area folder (e.g. ``../shared/data/streetlearn/unionsquare5k``).

    Raises
    ------
    DataError
        If the folder, ``graph.mat`` or every ``bsd_<net>.mat`` is missing, or a
        file lacks an expected field.
    """

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise DataError(f"{self.folder}: dataset folder not found (expected a StreetLearn area folder)")
        if not (self.folder / "graph.mat").is_file():
            raise DataError(f"{self.folder}: missing graph.mat (expected a StreetLearn area folder)")
        self.name = self.folder.name

    # ---------------------------------------------------------------- sources
    def bsd_networks(self) -> list[str]:
        """Networks with a ``bsd_<net>.mat`` file."""
        return sorted(m["net"] for p in self.folder.iterdir() if (m := _BSD_RE.match(p.name)))

    def sources(self) -> list[str]:
        """All observation sources this area provides (``bsd:<net>``, ``es:<s>``, ``mes:<v>``)."""
        out = [f"bsd:{n}" for n in self.bsd_networks()]
        for p in sorted(self.folder.iterdir()):
            if m := _ES_RE.match(p.name):
                out.append(f"es:{m['scale']}")
            elif m := _MES_RE.match(p.name):
                out.append(f"mes:{m['variant']}")
        return out

    def _source_file(self, source: str) -> Path:
        kind, _, name = source.partition(":")
        prefix = {"bsd": "bsd", "es": "es", "mes": "mes"}.get(kind)
        if prefix is None or not name:
            raise DataError(f"--observations {source!r}: expected bsd:<net>, es:<scale> or mes:<variant>; "
                            f"{self.name} has {self.sources()}")
        path = self.folder / f"{prefix}_{name}.mat"
        if not path.is_file():
            raise DataError(f"--observations {source!r}: {path} not found; {self.name} has {self.sources()}")
        return path

    # ------------------------------------------------------------------ graph
    @functools.cached_property
    def graph(self) -> LocationGraph:
        """The area's location graph with the OSM map BSDs and raw measurements."""
        gpath = self.folder / "graph.mat"
        routes = _routes_struct(gpath, ("gsv_yaw", "neighbor"))
        n = len(routes)
        if n == 0:
            raise DataError(f"{gpath}: 'routes' holds no location")
        heading = _finite(_stack_rows(routes, "gsv_yaw", 1, gpath)[:, 0], f"{gpath}: routes.gsv_yaw")
        succ = [_to_zero_based(np.asarray(r["neighbor"]).ravel(), n, f"{gpath}: routes({i + 1}).neighbor")
                for i, r in enumerate(routes)]
        indptr, indices = csr_from_lists(succ)
        nets = self.bsd_networks()
        if not nets:
            raise DataError(f"{self.folder}: no bsd_<net>.mat file (needed for the map BSDs)")
        net = _PREFERRED_MAP_BSD if _PREFERRED_MAP_BSD in nets else nets[0]
        bpath = self.folder / f"bsd_{net}.mat"
        broutes = _routes_struct(bpath, ("BSDs",))
        if len(broutes) != n:
            raise DataError(f"{bpath}: {len(broutes)} locations, but graph.mat has {n}")
        bsd = _bits(_stack_rows(broutes, "BSDs", N_BSD_BITS, bpath), f"{bpath}: routes.BSDs")
        raw: dict[str, np.ndarray] = {}
        names = broutes.dtype.names or ()
        for field_, key in (("dist_f", "dist_front_junction_m"), ("dist_b", "dist_back_junction_m")):
            if field_ in names:
                raw[key] = np.array([_scalar_or_nan(r[field_], f"{bpath}: routes({i + 1}).{field_}")
                                     for i, r in enumerate(broutes)])
        for field_, key in (("zerL_r", "gap_run_max_right"), ("zerL_l", "gap_run_max_left")):
            if field_ in names:
                raw[key] = np.array([_scalar_or_nan(r[field_], f"{bpath}: routes({i + 1}).{field_}", np.max)
                                     for i, r in enumerate(broutes)])
        latlon = self.latlon
        if latlon is not None and len(latlon) != n:
            raise DataError(f"{self.folder / 'coords.csv'}: {len(latlon)} rows, but graph.mat has {n} locations")
        xy = equidistant_xy(latlon) if latlon is not None else np.full((n, 2), np.nan)
        try:
            return LocationGraph(xy=xy, heading=heading, succ_indptr=indptr, succ_indices=indices, bsd=bsd,
                                 latlon=latlon, raw=raw, name=self.name, source=str(self.folder))
        except DataError as exc:
            raise DataError(f"{self.folder}: {exc}") from exc

    @functools.cached_property
    def latlon(self) -> np.ndarray | None:
        """(N, 2) latitude/longitude from ``coords.csv``, or None where the area lacks it."""
        path = self.folder / "coords.csv"
        if not path.is_file():
            return None
        rows: list[tuple[float, float]] = []
        try:
            with open(path, newline="", encoding="utf-8") as fh:
                for lineno, row in enumerate(csv.reader(fh), start=1):
                    if not row:
                        continue
                    rows.append(_coords_row(row, path, lineno))
        except (UnicodeDecodeError, csv.Error) as exc:
            raise DataError(f"{path}: not a readable CSV text file ({exc})") from exc
        if not rows:
            raise DataError(f"{path}: no rows; expected 'latitude,longitude,yaw,city' per location")
        return np.array(rows, dtype=np.float64)

    @functools.cached_property
    def panorama_ids(self) -> np.ndarray | None:
        """(N,) original StreetLearn panorama index of each location (``graph.mat`` field ``oidx``), if present."""
        gpath = self.folder / "graph.mat"
        routes = _routes_struct(gpath, ("gsv_yaw", "neighbor"))
        if "oidx" not in (routes.dtype.names or ()):
            return None
        return _stack_rows(routes, "oidx", 1, gpath)[:, 0].astype(np.int64)

    def fingerprint(self) -> dict[str, Any]:
        """What identifies this area's panoramas (for leakage checks): their ids and their rounded positions."""
        out: dict[str, Any] = {}
        ids = self.panorama_ids
        if ids is not None:
            out["oidx"] = sorted(set(ids.tolist()))
        if self.latlon is not None:
            out["latlon_1e5"] = sorted(set(position_keys(self.latlon).tolist()))
        return out

    @functools.cached_property
    def highway(self) -> np.ndarray | None:
        """(N,) bool highway flags, or None where the area lacks ``highway_flags.mat``."""
        path = self.folder / "highway_flags.mat"
        if not path.is_file():
            return None
        flags = _numbers(_field(_loadmat(path), "highway_flag", path), f"{path}: highway_flag").ravel()
        if not np.all((flags == 0) | (flags == 1)):
            raise DataError(f"{path}: highway_flag: expected 0/1 per location")
        if flags.shape != (self.graph.n_states,):
            raise DataError(f"{path}: highway_flag: {flags.size} values, but graph.mat has {self.graph.n_states} "
                            "locations")
        return flags.astype(bool)

    # ----------------------------------------------------------- observations
    @functools.lru_cache(maxsize=None)  # noqa: B019 - one area object lives as long as its data
    def observations(self, source: str) -> ObservationTable:
        """The observation table of ``source`` (``bsd:<net>``, ``es:<scale>``, ``mes:<variant>``)."""
        path = self._source_file(source)
        n = self.graph.n_states
        kind = source.partition(":")[0]
        if kind == "bsd":
            routes = _routes_struct(path, ("CNNs",))
            if len(routes) != n:
                raise DataError(f"{path}: {len(routes)} locations, expected {n}")
            bits = _bits(_stack_rows(routes, "CNNs", N_BSD_BITS, path), f"{path}: routes.CNNs")
            return ObservationTable(source=source, kind="bsd", query=bits)
        routes = _routes_struct(path, ("x", "y"))
        if len(routes) != n:
            raise DataError(f"{path}: {len(routes)} locations, expected {n}")
        x = _stack_rows(routes, "x", None, path)
        y = _stack_rows(routes, "y", x.shape[1], path)  # (at least one value per location)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise DataError(f"{path}: routes.x / routes.y contain NaN or inf")
        return ObservationTable(source=source, kind="embedding", query=y, map_values=x)

    # ----------------------------------------------------------------- routes
    @functools.cached_property
    def test_routes(self) -> np.ndarray:
        """(R, L) int64 published test routes, 0-based."""
        path = self.folder / "test_routes_500.mat"
        routes = _numbers(_field(_loadmat(path), "test_route", path), f"{path}: test_route")
        if routes.ndim != 2 or min(routes.shape) < 1:
            raise DataError(f"{path}: test_route must be a routes × locations matrix, got shape {routes.shape}")
        return _to_zero_based(routes, self.graph.n_states, f"{path}: test_route")

    def published_turns(self, threshold: int = 30) -> np.ndarray:
        """(R, L-1) uint8 published binary turns of the test routes at ``threshold`` degrees."""
        path = self.folder / f"test_turns_500_{threshold}.mat"
        turns = _numbers(_field(_loadmat(path), "test_turn", path), f"{path}: test_turn")
        if turns.shape != (self.test_routes.shape[0], self.test_routes.shape[1] - 1):
            raise DataError(f"{path}: test_turn shape {turns.shape}, expected "
                            f"{(self.test_routes.shape[0], self.test_routes.shape[1] - 1)}")
        if not np.all((turns == 0) | (turns == 1)):
            raise DataError(f"{path}: test_turn: expected 0/1 (turn or not) per step")
        return turns.astype(np.uint8)

    def reference_names(self) -> list[str]:
        """Names of the published reference results (files in ``reference/``)."""
        ref = self.folder / "reference"
        return sorted(p.stem for p in ref.glob("*.mat")) if ref.is_dir() else []

    def reference(self, name: str) -> ReferenceResult:
        """A published reference result, e.g. ``"bsd_turns1"``."""
        path = self.folder / "reference" / f"{name}.mat"
        mat = _loadmat(path)
        ranking = _numbers(_field(mat, "ranking", path), f"{path}: ranking")
        if ranking.shape != self.test_routes.shape:
            raise DataError(f"{path}: ranking shape {ranking.shape}, expected the test routes' "
                            f"{self.test_routes.shape}")
        if not np.all(np.isin(ranking, np.arange(6))):
            raise DataError(f"{path}: ranking: expected ranks 0 … 5 (0 = not among the reported routes)")
        top5: list[list[np.ndarray]] = []
        if "best_estimated_top5_routes" in mat:
            n = self.graph.n_states
            cells = np.asarray(mat["best_estimated_top5_routes"]).ravel()
            for r, per_route in enumerate(cells):
                steps = []
                where = f"{path}: best_estimated_top5_routes{{{r + 1}}}"
                for m, block in enumerate(np.asarray(per_route).ravel()):
                    values = _numbers(block, where) if np.size(block) else np.zeros((0, m + 1))
                    if values.size % (m + 1):
                        raise DataError(f"{where}{{{m + 1}}}: expected routes of {m + 1} locations, "
                                        f"got {values.size} values")
                    steps.append(_to_zero_based(values.reshape(-1, m + 1), n, where))
                top5.append(steps)
        return ReferenceResult(ranking=ranking.astype(np.uint8), top5_routes=top5)

    def reference_for(self, source: str, turns: str) -> ReferenceResult | None:
        """The published curve matching an observation source and turn mode, if any."""
        kind, _, name = source.partition(":")
        suffix = "turns1" if turns in ("binary",) else "turns0" if turns == "none" else None
        if suffix is None:
            return None
        # the published BSD curves were produced with the resnet18 bits
        stem = {"bsd": "bsd" if name == _PREFERRED_MAP_BSD else None, "es": f"es_{name}",
                "mes": f"mes_{name}"}.get(kind)
        if stem is None or f"{stem}_{suffix}" not in self.reference_names():
            return None
        return self.reference(f"{stem}_{suffix}")


def shares_panoramas(a: StreetLearnArea, b: StreetLearnArea | dict[str, Any]) -> bool:
    """True when two areas (or an area and a stored fingerprint) may hold a panorama in common.

    Fitting a model on ``b`` and evaluating it on ``a`` is then leakage: a
    backup copy of the test area, or an area cut from the same panoramas.
    Panoramas are compared by id and by position (rounded to 1e-5°, about
    1 m); when the two share no way to compare, they are taken to overlap.
    """
    if isinstance(b, StreetLearnArea) and a.folder.resolve() == b.folder.resolve():
        return True
    fa = a.fingerprint()
    fb = b.fingerprint() if isinstance(b, StreetLearnArea) else b
    common = [k for k in fa if k in fb]
    if not common:
        return True
    return any(not set(fa[key]).isdisjoint(fb[key]) for key in common)


def position_keys(latlon: np.ndarray) -> np.ndarray:
    """One integer per position rounded to 1e-5° (about 1 m): equal keys, the same place."""
    q = np.rint(np.asarray(latlon, dtype=np.float64) * 1e5).astype(np.int64)
    return (q[:, 0] + 9_000_000) * 36_000_001 + (q[:, 1] + 18_000_000)
