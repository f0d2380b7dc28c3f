"""The output plan (declared, checked, staged, committed or discarded) and atomic writes with normal permissions."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest

from evaluation.outputs import STAGING_PREFIX, OutputPlan, UndeclaredOutput, check_output
from maps.atomic import atomic_path, destination, save_figure, write_json, write_text
from maps.errors import DataError

ROOT = os.geteuid() == 0 if hasattr(os, "geteuid") else False


def tree(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


# ----------------------------------------------------------------------------- umask
@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o027, 0o640), (0o077, 0o600), (0o002, 0o664)])
def test_atomic_writes_honour_the_umask(tmp_path: Path, umask: int, mode: int) -> None:
    import matplotlib.pyplot as plt

    old = os.umask(umask)
    try:
        write_json(tmp_path / "a.json", {"x": 1})
        write_text(tmp_path / "a.md", "| a |\n")
        fig = plt.figure()
        save_figure(fig, tmp_path / "a.png")
        plt.close(fig)
        with atomic_path(tmp_path / "sub" / "a.npz", suffix=".npz") as tmp:
            tmp.write_bytes(b"x")
    finally:
        os.umask(old)
    assert (tmp_path / "a.md").read_text() == "| a |\n"
    for name in ("a.json", "a.md", "a.png", "sub/a.npz"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == mode, name
    assert stat.S_IMODE((tmp_path / "sub").stat().st_mode) == 0o777 & ~umask


def test_committed_outputs_keep_the_umask_mode(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        with OutputPlan() as plan:
            plan.file(tmp_path / "deep" / "r.json", "--json")
            plan.folder(tmp_path / "out", "--out")
            write_json(tmp_path / "deep" / "r.json", {})
            write_json(tmp_path / "out" / "x" / "y.json", {})
    finally:
        os.umask(old)
    for p in (tmp_path / "deep" / "r.json", tmp_path / "out" / "x" / "y.json"):
        assert stat.S_IMODE(p.stat().st_mode) == 0o644
    for d in (tmp_path / "deep", tmp_path / "out", tmp_path / "out" / "x"):
        assert stat.S_IMODE(d.stat().st_mode) == 0o755  # created by the plan or the commit, not 0700 staging


# ----------------------------------------------------------------------------- commit / abort
def test_outputs_appear_only_at_commit(tmp_path: Path) -> None:
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "old.txt").write_text("keep")
    with OutputPlan() as plan:
        plan.file(tmp_path / "a" / "b" / "r.json", "--json")
        plan.folder(tmp_path / "out", "--out")
        write_json(tmp_path / "a" / "b" / "r.json", {"k": 1})
        write_json(tmp_path / "out" / "curves.json", [1])
        assert not (tmp_path / "a" / "b" / "r.json").exists() and not (tmp_path / "out" / "curves.json").exists()
        assert json.loads(destination(tmp_path / "a" / "b" / "r.json").read_text()) == {"k": 1}  # read back
    assert json.loads((tmp_path / "a" / "b" / "r.json").read_text()) == {"k": 1}
    assert tree(tmp_path / "out") == {"old.txt", "curves.json"}
    assert not any(STAGING_PREFIX in p for p in tree(tmp_path))


def test_failure_leaves_nothing_behind(tmp_path: Path) -> None:
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "old.json").write_text("{}")
    before = tree(tmp_path)
    with pytest.raises(RuntimeError, match="plot failed"):
        with OutputPlan() as plan:
            plan.file(tmp_path / "new" / "deeper" / "r.json", "--json")
            plan.file(tmp_path / "r.png", "--plot", figure=True)
            plan.folder(tmp_path / "out", "--out")
            write_json(tmp_path / "new" / "deeper" / "r.json", {})
            write_json(tmp_path / "out" / "old.json", {"replaced": True})
            raise RuntimeError("plot failed")  # after the JSON was rendered
    assert tree(tmp_path) == before  # the created folders are gone too
    assert (tmp_path / "out" / "old.json").read_text() == "{}"


def test_interrupt_discards_the_staged_outputs(tmp_path: Path) -> None:
    with pytest.raises(KeyboardInterrupt):
        with OutputPlan() as plan:
            plan.file(tmp_path / "r.json", "--json")
            write_json(tmp_path / "r.json", {})
            raise KeyboardInterrupt
    assert tree(tmp_path) == set()


def test_cache_is_written_through_and_kept_on_failure(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError):
        with OutputPlan() as plan:
            plan.folder(tmp_path / "out", "--out")
            plan.cache(tmp_path / "out" / "maps", "--out")  # a cache inside an output folder
            write_json(tmp_path / "out" / "maps" / "city.json", {})
            write_json(tmp_path / "out" / "result.json", {})
            raise RuntimeError
    assert tree(tmp_path / "out") == {"maps", "maps/city.json"}


def test_undeclared_write_is_a_bug(tmp_path: Path) -> None:
    with pytest.raises(UndeclaredOutput, match="did not declare"):
        with OutputPlan() as plan:
            plan.file(tmp_path / "r.json", "--json")
            write_json(tmp_path / "elsewhere.json", {})
    assert tree(tmp_path) == set()
    with OutputPlan(strict=False):
        write_json(tmp_path / "elsewhere.json", {})
    assert (tmp_path / "elsewhere.json").is_file()


def test_command_that_returns_without_writing_leaves_no_folders(tmp_path: Path) -> None:
    with OutputPlan() as plan:
        plan.file(tmp_path / "a" / "r.json", "--json")
        plan.folder(tmp_path / "b", "--out")
    assert tree(tmp_path) == set()


# ----------------------------------------------------------------------------- checks up front
def test_existing_folder_where_a_file_is_expected(tmp_path: Path) -> None:
    (tmp_path / "d").mkdir()
    with pytest.raises(DataError, match=r"--json .*d: is a folder; expected a file name"):
        with OutputPlan() as plan:
            plan.file(tmp_path / "d", "--json")


def test_file_where_a_folder_is_expected(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("")
    with pytest.raises(DataError, match=r"--out .*f: is a file; expected a folder"):
        check_output(tmp_path / "f", "--out", "folder")
    with pytest.raises(DataError, match=r"--json .*f/x/r.json: .*f is a file; expected a folder there"):
        check_output(tmp_path / "f" / "x" / "r.json", "--json")


def test_same_path_twice_and_output_over_an_input(tmp_path: Path) -> None:
    (tmp_path / "in.osm").write_text("")
    with pytest.raises(DataError, match="--json and --plot both name"):
        with OutputPlan() as plan:
            plan.file(tmp_path / "r.json", "--json")
            plan.file(tmp_path / "r.json", "--plot")
    with pytest.raises(DataError, match="would overwrite the input --osm"):
        with OutputPlan() as plan:
            plan.input(tmp_path / "in.osm", "--osm")
            plan.file(tmp_path / "in.osm", "--out")
    with pytest.raises(DataError, match="lies inside .*which --json writes as a file"):
        with OutputPlan() as plan:
            plan.file(tmp_path / "r.json", "--json")
            plan.file(tmp_path / "r.json" / "x.png", "--plot")
    assert tree(tmp_path) == {"in.osm"}


def test_unsupported_figure_format(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"--plot .*r\.txt: cannot save a figure as 'txt'; expected a suffix among"):
        check_output(tmp_path / "r.txt", "--plot", "figure")
    check_output(tmp_path / "r.pdf", "--plot", "figure")
    check_output(tmp_path / "r", "--plot", "figure")  # no suffix: PNG


@pytest.mark.skipif(ROOT, reason="root may write into read-only folders; the mapped error is checked below")
def test_read_only_folder(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(DataError, match=r"--json .*ro/r.json: cannot write in .*ro \(permission denied\)"):
            check_output(ro / "r.json", "--json")
        (tmp_path / "ro2").mkdir()
        (tmp_path / "ro2" / "r.json").write_text("{}")
        (tmp_path / "ro2" / "r.json").chmod(0o444)
        with pytest.raises(DataError, match="the file is read-only"):
            check_output(tmp_path / "ro2" / "r.json", "--json")
    finally:
        ro.chmod(0o755)


def test_folder_that_cannot_be_created_names_the_option(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """What the read-only check says, also where the test runs as root (mkdir/mkdtemp refused by the OS)."""
    import tempfile

    def refuse(*args: object, **kwargs: object) -> None:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkdtemp", refuse)
    with pytest.raises(DataError, match=r"--json .*r\.json: cannot write in .* \(Permission denied\)"):
        with OutputPlan() as plan:
            plan.file(tmp_path / "r.json", "--json")
    monkeypatch.setattr(Path, "mkdir", refuse)
    with pytest.raises(DataError, match=r"--out .*new: cannot create the folder .*new \(Permission denied\)"):
        with OutputPlan() as plan:
            plan.folder(tmp_path / "new", "--out")


def test_inputs_are_compared_through_links(tmp_path: Path) -> None:
    """Issue 21: an output that is an input under another name (a symbolic or a hard link) is refused."""
    (tmp_path / "map.npz").write_text("x")
    (tmp_path / "soft.npz").symlink_to(tmp_path / "map.npz")
    os.link(tmp_path / "map.npz", tmp_path / "hard.npz")
    for other in ("soft.npz", "hard.npz"):
        with pytest.raises(DataError, match=r"would overwrite the input --map .*through a link"), \
                OutputPlan() as plan:
            plan.input(tmp_path / "map.npz", "--map")
            plan.file(tmp_path / other, "--json")
    (tmp_path / "area").mkdir()
    (tmp_path / "area" / "coords.csv").write_text("1,2")
    with pytest.raises(DataError, match="would overwrite a file of the input --dataset"), OutputPlan() as plan:
        plan.input(tmp_path / "area", "--dataset")
        plan.file(tmp_path / "area" / "coords.csv", "--json")
    with OutputPlan() as plan:  # a new file in an input folder is fine
        plan.input(tmp_path / "area", "--dataset")
        plan.file(tmp_path / "area" / "report.json", "--json")
        write_json(tmp_path / "area" / "report.json", {})
    assert (tmp_path / "area" / "coords.csv").read_text() == "1,2"


def test_a_staged_write_onto_an_input_is_refused(tmp_path: Path) -> None:
    """A file an output folder writes (a derived output nobody named) may not land on an input either."""
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "city.npz").write_text("the user's map")
    with pytest.raises(DataError, match="would overwrite the input --map"), OutputPlan() as plan:
        plan.input(tmp_path / "out" / "city.npz", "--map")
        plan.folder(tmp_path / "out", "--out")
        write_json(tmp_path / "out" / "fine.json", {})
        write_json(tmp_path / "out" / "city.npz", {})
    assert (tmp_path / "out" / "city.npz").read_text() == "the user's map"
    assert not (tmp_path / "out" / "fine.json").exists()  # the failure discarded the staged outputs too


def test_a_stream_is_written_in_place(tmp_path: Path) -> None:
    with OutputPlan() as plan:
        path = plan.stream(tmp_path / "new" / "live.jsonl", "--output")
        assert path.parent.is_dir() and not path.exists()
        path.write_text("a line\n")  # written straight through, not staged
        assert path.read_text() == "a line\n"
    with OutputPlan() as plan:
        plan.stream(tmp_path / "empty" / "live.jsonl", "--output")
    assert not (tmp_path / "empty").exists()  # nothing written: the folder it made is gone
