"""Property-based fuzzing of every reader: a ``DataError`` with a message, or a valid result; never another exception.

Readers: the StreetLearn ``.mat`` / ``coords.csv`` loaders (a small area written in
the benchmark's format, then mutated byte by byte or field by field), the ``.npz``
map loader (:meth:`LocationGraph.load`), the OSM readers (``.osm``, ``.osm.bz2``,
``.osm.pbf``; truncated, random and mutated bytes, and mutated XML values) and
the ``--option KEY=VALUE`` parser. Each property runs with the ``fast`` hypothesis
profile in the default suite and with the ``long`` one under ``-m slow`` (profiles
in ``tests/conftest.py``).

Hooks for later: the sequence-file reader and the model/filter entry points
(NaN, ±inf, all -inf likelihoods through the filters) get their properties here,
written the same way (``run_profile`` + ``expect_data_error_or``).
"""

from __future__ import annotations

import bz2
import shutil
import string
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.io

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, reject, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402
from streetlearn_fixture import write_area  # noqa: E402
from test_maps_osm import _extract  # noqa: E402

from maps.errors import DataError  # noqa: E402
from maps.location_graph import LocationGraph  # noqa: E402
from maps.streetlearn import StreetLearnArea  # noqa: E402

PROFILES = [pytest.param("fast", id="fast"), pytest.param("long", id="long", marks=pytest.mark.slow)]


def run_profile(profile: str, test: Callable[..., None]) -> None:
    """Run a ``@given`` test under the named hypothesis profile."""
    settings(settings.get_profile(profile))(test)()


def expect_data_error_or(call: Callable[[], Any], check: Callable[[Any], None] = lambda _: None) -> None:
    """The property: ``call()`` raises a DataError with a message, or returns a value that passes ``check``."""
    try:
        value = call()
    except DataError as exc:
        assert str(exc).strip(), "a DataError without a message"
        return
    check(value)


# ----------------------------------------------------------------------------- mutations
@st.composite
def mutated_bytes(draw: st.DrawFn, original: bytes) -> bytes:
    """Truncated, randomly overwritten, spliced or entirely random bytes."""
    kind = draw(st.sampled_from(["truncate", "overwrite", "splice", "random", "empty"]))
    n = len(original)
    if kind == "truncate":
        return original[: draw(st.integers(0, max(n - 1, 0)))]
    if kind == "overwrite":
        data = bytearray(original)
        for _ in range(draw(st.integers(1, 8))):
            data[draw(st.integers(0, n - 1))] = draw(st.integers(0, 255))
        return bytes(data)
    if kind == "splice":
        at = draw(st.integers(0, n))
        return original[:at] + draw(st.binary(min_size=1, max_size=64)) + original[at + draw(st.integers(0, 64)):]
    if kind == "random":
        return draw(st.binary(min_size=1, max_size=512))
    return b""


ODD_SCALARS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(10**9), 10**9),
                        st.sampled_from([0.0, -1.0, 0.5, 1.5, 1e300, -1e300]))
ODD_VALUES = st.one_of(
    ODD_SCALARS.map(lambda x: np.array([[x]], dtype=np.float64)),
    st.just(np.zeros((0, 0))),
    hnp.arrays(np.float64, hnp.array_shapes(min_dims=1, max_dims=3, max_side=5),
               elements=st.floats(-1e3, 1e3) | st.sampled_from([np.nan, np.inf, -np.inf, 0.0, 1.0])),
    st.text(alphabet=string.ascii_letters + string.digits + " ", min_size=1, max_size=6).map(lambda t: np.array([t])),
    st.just(np.array([[True, False]])),
)


# ----------------------------------------------------------------------------- StreetLearn
N = 12


@pytest.fixture(scope="module")
def area_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 12-location ring in the benchmark's format, with every optional file (embeddings, highway flags,
    a published reference)."""
    rng = np.random.default_rng(0)
    yaw = (np.arange(N) * 360.0 / N) % 360
    neighbors = [[(i + 1) % N] for i in range(N)]
    neighbors[3].append(8)
    bsd = rng.integers(0, 2, (N, 4))
    routes = np.array([[(s + k) % N for k in range(5)] for s in range(0, 9, 3)])
    latlon = np.column_stack([40.7 + 1e-4 * np.cos(np.radians(yaw)), -74.0 + 1e-4 * np.sin(np.radians(yaw))])
    folder = write_area(tmp_path_factory.mktemp("area") / "ring", yaw, neighbors, bsd, bsd.copy(), routes, latlon)
    emb = np.empty((1, N), dtype=[("x", "O"), ("y", "O")])
    for i in range(N):
        emb[0, i]["x"] = rng.normal(size=(1, 3))
        emb[0, i]["y"] = rng.normal(size=(1, 3))
    scipy.io.savemat(folder / "es_s1.mat", {"routes": emb})
    scipy.io.savemat(folder / "highway_flags.mat", {"highway_flag": (np.arange(N) % 5 == 0).astype(np.float64)})
    (folder / "reference").mkdir()
    top5 = np.empty((1, len(routes)), dtype=object)
    for r, route in enumerate(routes):
        cells = np.empty((1, routes.shape[1]), dtype=object)
        for m in range(routes.shape[1]):
            cells[0, m] = (route[: m + 1] + 1).astype(np.float64)[None, :]
        top5[0, r] = cells
    scipy.io.savemat(folder / "reference" / "bsd_turns1.mat",
                     {"ranking": np.ones(routes.shape, dtype=np.uint8), "best_estimated_top5_routes": top5})
    assert _valid_everything(folder) == 7  # the template itself loads completely
    return folder


def _check_graph(g: LocationGraph) -> None:
    assert isinstance(g, LocationGraph) and g.n_states >= 1
    assert np.all(np.isfinite(g.heading))
    if g.latlon is not None:
        assert np.all(np.isfinite(g.latlon)) and np.all(np.abs(g.latlon) <= [90, 180])
        assert g.positions_known


def _valid_everything(folder: Path) -> int:
    """Call every accessor of the area; each must give a DataError or a valid value. Returns how many were valid."""
    valid = []

    def ok(check: Callable[[Any], None]) -> Callable[[Any], None]:
        def run(value: Any) -> None:
            check(value)
            valid.append(1)
        return run

    def area() -> StreetLearnArea:
        return StreetLearnArea(folder)

    expect_data_error_or(lambda: area().graph, ok(_check_graph))

    def check_latlon(ll: np.ndarray | None) -> None:
        assert ll is None or (ll.ndim == 2 and ll.shape[1] == 2 and np.all(np.isfinite(ll)))

    expect_data_error_or(lambda: area().latlon, ok(check_latlon))

    def check_highway(flags: np.ndarray | None) -> None:
        assert flags is None or (flags.dtype == bool and flags.ndim == 1)

    expect_data_error_or(lambda: area().highway, ok(check_highway))

    def observations() -> list:
        a = area()
        return [a.observations(s) for s in a.sources()]

    def check_tables(tables: list) -> None:
        for t in tables:
            assert t.query.shape[0] >= 1
            if t.kind == "bsd":
                assert set(np.unique(t.query)) <= {0, 1}
            else:
                assert np.all(np.isfinite(t.query)) and np.all(np.isfinite(t.map_values))

    expect_data_error_or(observations, ok(check_tables))

    def routes() -> tuple[np.ndarray, int]:
        a = area()
        return a.test_routes, a.graph.n_states

    def check_routes(value: tuple[np.ndarray, int]) -> None:
        r, n = value
        assert r.ndim == 2 and r.size and r.min() >= 0 and r.max() < n

    expect_data_error_or(routes, ok(check_routes))
    expect_data_error_or(lambda: area().published_turns(30), ok(lambda t: set(np.unique(t)) <= {0, 1}))

    def references() -> list:
        a = area()
        return [a.reference(name) for name in a.reference_names()]

    def check_refs(refs: list) -> None:
        for ref in refs:
            assert ref.ranking.ndim == 2 and np.isfinite(ref.top1).all()

    expect_data_error_or(references, ok(check_refs))
    return len(valid)


def _copy(template: Path) -> Path:
    dst = Path(tempfile.mkdtemp(prefix="fuzz-area-")) / template.name
    shutil.copytree(template, dst)
    return dst


MAT_FILES = ["graph.mat", "bsd_resnet18.mat", "es_s1.mat", "test_routes_500.mat", "test_turns_500_30.mat",
             "highway_flags.mat", "reference/bsd_turns1.mat", "coords.csv"]


@pytest.mark.parametrize("profile", PROFILES)
def test_streetlearn_files_with_mutated_bytes(area_template: Path, profile: str) -> None:
    @given(name=st.sampled_from(MAT_FILES), data=st.data())
    def check(name: str, data: st.DataObject) -> None:
        folder = _copy(area_template)
        try:
            path = folder / name
            path.write_bytes(data.draw(mutated_bytes(path.read_bytes())))
            _valid_everything(folder)
        finally:
            shutil.rmtree(folder.parent)

    run_profile(profile, check)


# which struct fields each file's records carry
STRUCT_FIELDS = {"graph.mat": ["gsv_yaw", "neighbor"], "bsd_resnet18.mat": ["BSDs", "CNNs", "dist_f", "dist_b"],
                 "es_s1.mat": ["x", "y"]}
MATRICES = {"test_routes_500.mat": "test_route", "test_turns_500_30.mat": "test_turn",
            "highway_flags.mat": "highway_flag", "reference/bsd_turns1.mat": "ranking"}


@pytest.mark.parametrize("profile", PROFILES)
def test_streetlearn_mat_fields_with_odd_values(area_template: Path, profile: str) -> None:
    """One record's field (a struct file) or a whole matrix replaced by NaN, inf, text, an empty or a wrong shape."""

    @given(name=st.sampled_from(sorted(STRUCT_FIELDS) + sorted(MATRICES)), data=st.data())
    def check(name: str, data: st.DataObject) -> None:
        folder = _copy(area_template)
        try:
            path = folder / name
            mat = scipy.io.loadmat(path)
            if name in STRUCT_FIELDS:
                field = data.draw(st.sampled_from(STRUCT_FIELDS[name]))
                rec = data.draw(st.integers(0, mat["routes"].shape[1] - 1))
                mat["routes"][0, rec][field] = data.draw(ODD_VALUES)
            else:
                var = MATRICES[name]
                original = mat[var].astype(np.float64)
                if data.draw(st.booleans()):  # one cell changed: gets past the shape checks
                    idx = tuple(data.draw(st.integers(0, s - 1)) for s in original.shape)
                    original[idx] = data.draw(ODD_SCALARS)
                    mat[var] = original
                else:
                    mat[var] = data.draw(ODD_VALUES)
            try:
                scipy.io.savemat(path, {k: v for k, v in mat.items() if not k.startswith("__")})
            except Exception:  # noqa: BLE001 - a value scipy cannot write: not a file a user could have
                reject()
            _valid_everything(folder)
        finally:
            shutil.rmtree(folder.parent)

    run_profile(profile, check)


CSV_CELLS = st.one_of(st.sampled_from(["nan", "NaN", "inf", "-inf", "", "abc", "1e400", "91", "-90.5", "181",
                                       "-181", "40.7", "-74.0", " 40.7", "0x10"]),
                      st.text(alphabet=string.printable, max_size=8))


@pytest.mark.parametrize("profile", PROFILES)
def test_coords_csv_with_odd_cells_and_rows(area_template: Path, profile: str) -> None:
    """NaN / out-of-range / non-numeric cells, missing columns, missing or extra rows."""

    @given(data=st.data())
    def check(data: st.DataObject) -> None:
        folder = _copy(area_template)
        try:
            path = folder / "coords.csv"
            rows = [line.split(",") for line in path.read_text().splitlines()]
            for _ in range(data.draw(st.integers(1, 3))):
                kind = data.draw(st.sampled_from(["cell", "drop_column", "drop_row", "add_row"]))
                r = data.draw(st.integers(0, len(rows) - 1)) if rows else 0
                if kind == "cell" and rows and rows[r]:
                    rows[r][data.draw(st.integers(0, len(rows[r]) - 1))] = data.draw(CSV_CELLS)
                elif kind == "drop_column" and rows and rows[r]:
                    rows[r] = rows[r][:-data.draw(st.integers(1, len(rows[r])))]
                elif kind == "drop_row" and rows:
                    rows.pop(r)
                elif kind == "add_row":
                    rows.insert(r, [data.draw(CSV_CELLS) for _ in range(4)])
            path.write_text("\n".join(",".join(row) for row in rows) + "\n")
            _valid_everything(folder)
        finally:
            shutil.rmtree(folder.parent)

    run_profile(profile, check)


def test_coords_csv_nan_latitude_names_file_row_and_column(area_template: Path) -> None:
    folder = _copy(area_template)
    try:
        path = folder / "coords.csv"
        lines = path.read_text().splitlines()
        lines[4] = "nan," + lines[4].split(",", 1)[1]
        path.write_text("\n".join(lines) + "\n")
        with pytest.raises(DataError, match=r"coords\.csv: row 5, column 1 \(latitude\).*'nan'"):
            StreetLearnArea(folder).graph
    finally:
        shutil.rmtree(folder.parent)


# ----------------------------------------------------------------------------- .npz maps
def _small_graph() -> LocationGraph:
    n = 6
    return LocationGraph(xy=np.column_stack([np.arange(n) * 10.0, np.zeros(n)]), heading=np.full(n, 90.0),
                         succ_indptr=np.arange(n + 1), succ_indices=(np.arange(n) + 1) % n,
                         bsd=np.eye(n, 4, dtype=np.uint8),
                         latlon=np.column_stack([np.full(n, 51.5), np.arange(n) * 1e-4]),
                         raw={"dist_front_junction_m": np.arange(n, dtype=float)}, name="ring", source="test")


NPZ_FIELDS = ["xy", "heading", "succ_indptr", "succ_indices", "bsd", "latlon", "raw__dist_front_junction_m", "name",
              "source", "format_version"]


def _check_loaded(g: LocationGraph) -> None:
    _check_graph(g)
    assert g.succ_indices.size == 0 or (g.succ_indices.min() >= 0 and g.succ_indices.max() < g.n_states)
    assert set(np.unique(g.bsd)) <= {0, 1}


@pytest.mark.parametrize("profile", PROFILES)
def test_npz_map_with_mutated_bytes(tmp_path: Path, profile: str) -> None:
    src = tmp_path / "map.npz"
    _small_graph().save(src)
    original = src.read_bytes()

    @given(data=st.data())
    def check(data: st.DataObject) -> None:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "map.npz"
            path.write_bytes(data.draw(mutated_bytes(original)))
            expect_data_error_or(lambda: LocationGraph.load(path), _check_loaded)

    run_profile(profile, check)


@pytest.mark.parametrize("profile", PROFILES)
def test_npz_map_with_odd_fields(profile: str) -> None:
    """A field replaced (NaN, inf, text, another shape or dtype) or removed; the archive itself is sound."""
    g = _small_graph()
    fields = {"xy": g.xy, "heading": g.heading, "succ_indptr": g.succ_indptr, "succ_indices": g.succ_indices,
              "bsd": g.bsd, "latlon": g.latlon, "raw__dist_front_junction_m": g.raw["dist_front_junction_m"],
              "name": np.array(g.name), "source": np.array(g.source), "format_version": np.array(1)}

    @given(field=st.sampled_from(NPZ_FIELDS), value=st.one_of(ODD_VALUES, st.none()), cell=st.booleans(),
           scalar=ODD_SCALARS, data=st.data())
    def check(field: str, value: np.ndarray | None, cell: bool, scalar: float, data: st.DataObject) -> None:
        arrays = dict(fields)
        if value is None:
            del arrays[field]
        elif cell and arrays[field].ndim and arrays[field].dtype.kind in "biuf":
            arr = arrays[field].astype(np.float64)
            arr[tuple(data.draw(st.integers(0, s - 1)) for s in arr.shape)] = scalar
            arrays[field] = arr
        else:
            arrays[field] = value
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "map.npz"
            np.savez(path, **arrays)
            expect_data_error_or(lambda: LocationGraph.load(path), _check_loaded)

    run_profile(profile, check)


# ----------------------------------------------------------------------------- OSM
@pytest.fixture(scope="module")
def osm_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    import osmium

    d = tmp_path_factory.mktemp("osm")
    xml = d / "cross.osm"
    xml.write_text(_extract())
    pbf = d / "cross.osm.pbf"
    with osmium.SimpleWriter(str(pbf)) as writer:
        for obj in osmium.FileProcessor(str(xml)):
            writer.add(obj)
    return {".osm": xml.read_bytes(), ".osm.bz2": bz2.compress(xml.read_bytes()), ".osm.pbf": pbf.read_bytes()}


def _check_osm(osm: Any) -> None:
    assert osm.roads.n_edges >= 1
    assert np.all(np.isfinite(osm.roads.node_xy))
    assert all(np.all(np.isfinite(ring)) for ring in osm.buildings.polygons)


def _read_all_ways(path: Path, engine: str = "osmium") -> None:
    from maps.osm import file_bbox, read_osm

    expect_data_error_or(lambda: read_osm(path, engine=engine), _check_osm)
    box = file_bbox(path)  # None, or a box: never an exception
    assert box is None or len(box) == 4


@pytest.mark.parametrize("profile", PROFILES)
def test_osm_files_with_mutated_bytes(osm_files: dict[str, bytes], profile: str) -> None:
    @given(suffix=st.sampled_from(sorted(osm_files)), data=st.data())
    def check(suffix: str, data: st.DataObject) -> None:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / f"cross{suffix}"
            path.write_bytes(data.draw(mutated_bytes(osm_files[suffix])))
            _read_all_ways(path)

    run_profile(profile, check)


XML_VALUES = st.sampled_from(['nan', 'inf', '-inf', '', '1e400', '91', '-181', 'abc', '0', '-1',
                              '999999999999999999999', '51.5', '"', '<', '&amp;'])


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("engine", ["osmium", "osmnx"])
def test_osm_xml_with_odd_values(osm_files: dict[str, bytes], profile: str, engine: str) -> None:
    """Attribute values (lat, lon, ids, refs, tags) replaced by NaN, out-of-range, huge or non-numeric text."""
    text = osm_files[".osm"].decode()
    import re

    spans = [m.span(1) for m in re.finditer(r'="([^"]*)"', text)]

    @given(picks=st.dictionaries(st.integers(0, len(spans) - 1), XML_VALUES, min_size=1, max_size=4))
    def check(picks: dict[int, str]) -> None:
        out = text
        for idx in sorted(picks, reverse=True):  # the last span first, so the earlier spans stay where they were
            a, b = spans[idx]
            out = out[:a] + picks[idx] + out[b:]
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "cross.osm"
            path.write_text(out)
            _read_all_ways(path, engine)

    run_profile(profile, check)


# ----------------------------------------------------------------------------- --option
@pytest.mark.parametrize("profile", PROFILES)
def test_option_parsing(profile: str) -> None:
    from evaluation.routes.methods import METHOD_OPTIONS, available_methods, parse_method_options

    names = available_methods()
    keys = sorted({k for spec in METHOD_OPTIONS.values() if spec for k in spec}) + ["frob", "", " particles"]
    values = st.one_of(st.sampled_from(["1", "0", "-3", "abc", "nan", "inf", "1.5", "1e9", "true", "no", "scan",
                                        "bktree", ""]), st.text(max_size=6))
    items = st.one_of(st.tuples(st.sampled_from(keys), values).map(lambda kv: f"{kv[0]}={kv[1]}"),
                      st.text(max_size=8))

    @given(methods=st.lists(st.sampled_from(names), min_size=1, max_size=3, unique=True),
           items=st.lists(items, max_size=4))
    def check(methods: list[str], items: list[str]) -> None:
        def valid(opts: dict[str, Any]) -> None:
            for key, value in opts.items():
                specs = [METHOD_OPTIONS[m] for m in methods]
                declared = [s[key] for s in specs if s and key in s]
                for parse in declared:  # typed as every declaring method expects
                    assert value == parse(str(value)) or isinstance(value, bool)
                if not declared:
                    assert any(s is None for s in specs), f"{key} accepted though no method declares it"
                if isinstance(value, float):
                    assert np.isfinite(value) or not declared

        expect_data_error_or(lambda: parse_method_options(items, methods), valid)

    run_profile(profile, check)


def test_option_errors_name_the_option_and_the_known_keys() -> None:
    from evaluation.routes.methods import parse_method_options

    with pytest.raises(DataError, match=r"--option db_length=abc: expected an integer in \[1, 16\], got 'abc'"):
        parse_method_options(["db_length=abc"], ["thesis"])
    with pytest.raises(DataError, match=r"unknown option 'frob' for thesis; expected one of db_length, index, "
                                        r"progress, top_k, window"):
        parse_method_options(["frob=1"], ["thesis"])
    with pytest.raises(DataError, match="take no --option"):
        parse_method_options(["frob=1"], ["hamming"])
    with pytest.raises(DataError, match="KEY=VALUE"):
        parse_method_options(["oops"], ["thesis"])
    assert parse_method_options(["index=scan", "top_k=5", "progress=no"], ["thesis", "hamming"]) == \
        {"index": "scan", "top_k": 5, "progress": False}


def test_every_method_declares_its_options() -> None:
    """Undeclared methods accept any --option key (a typo passes silently): every method must declare its keys."""
    from evaluation.routes.methods import METHOD_OPTIONS, available_methods

    undeclared = [m for m in available_methods() if METHOD_OPTIONS.get(m) is None]
    assert undeclared == []
