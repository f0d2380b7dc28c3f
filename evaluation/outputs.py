"""Outputs planned before the work, committed at the end.

A command declares every file and folder it will write before doing any work.
The plan checks each one (an existing folder where a file is expected, a file
where a folder is expected, a read-only folder, two options naming the same
path, an output that would overwrite an input, an unsupported figure format)
and refuses with a :class:`~maps.errors.DataError` naming the option. While the
command runs, every write (all of them go through :func:`maps.atomic.atomic_path`)
lands in a hidden staging folder beside its target; only when the whole
command has succeeded are the staged files moved into place, one atomic rename
each. A failure, an exception or an interrupt anywhere removes the staging
folders and any folder the plan created, so nothing is left behind.

Caches are declared too (:meth:`OutputPlan.cache`): they are written straight
through, each file atomically, so that work done before a failure is kept.
Writing to a path that is neither declared nor under a declared cache is a
programming error (:class:`UndeclaredOutput`), so a new output cannot be
forgotten.

Declared outputs are not visible at their final path until the commit: a
command that reads back what it wrote in the same run reads
:func:`maps.atomic.destination(path) <maps.atomic.destination>` (or keeps it
in memory, or declares it as a cache).

On the command line the plan is built from the arguments: the argparse types
of :mod:`evaluation.arguments` (``output_file``, ``output_figure``,
``output_dir``, ``cache_dir``, ``existing_file`` ...) mark their values, and
:meth:`OutputPlan.declare_args` declares every marked value. Outputs derived
from an argument (``report.json`` → ``report_table.md``) are declared in the
command's ``run`` with :func:`declare_file`, :func:`declare_folder` or
:func:`declare_cache`, before the work.

Inputs are declared too (``existing_file``, ``existing_dir``, ``input_stream``
...), and nothing a user gave is ever overwritten: an output that is an input
(also through a symbolic or a hard link: the same device and inode), an output
file that would replace an existing file inside an input folder, and a staged
write that lands on an input (a derived output, a file inside an output
folder) are refused. A *stream* (:class:`OutputStream`, ``localise --output``)
is checked like a file but written straight through, line by line, for a
reader that follows it.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

from maps.atomic import route_writes
from maps.errors import DataError

STAGING_PREFIX = ".mapfilter-staging-"


class UndeclaredOutput(RuntimeError):
    """A command wrote to a path it did not declare (a bug in the command, not bad input)."""


# ----------------------------------------------------------------------------- markers
class PlannedPath(str):
    """A path-valued argument that the output plan knows about (a ``str``, so commands use it as before)."""

    kind = "input"


class InputPath(PlannedPath):
    """An input file or folder: outputs may not overwrite it."""

    kind = "input"


class OutputFile(PlannedPath):
    """A file the command writes."""

    kind = "file"


class OutputFigure(OutputFile):
    """A figure the command writes (format from the suffix, checked against matplotlib's)."""

    kind = "figure"


class OutputFolder(PlannedPath):
    """A folder the command writes into (existing files it does not write are left alone)."""

    kind = "folder"


class CacheFolder(PlannedPath):
    """A cache folder: written straight through, file by file, atomically."""

    kind = "cache"


class OutputStream(PlannedPath):
    """A file written line by line while the command runs (a live stream), straight through, not staged."""

    kind = "stream"


# ----------------------------------------------------------------------------- checks
def _norm(path: str | os.PathLike[str]) -> Path:
    return Path(os.path.abspath(os.fspath(path)))


def same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """Whether two paths name one file or folder: equal after resolving symbolic links, or, when both exist,
    the same device and inode (hard links)."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samestat(os.stat(a), os.stat(b))
    except OSError:  # one of them does not exist (yet): only the resolved paths can tell
        return False


def _inside(path: Path, folder: Path) -> bool:
    """Whether ``path`` lies inside ``folder`` (after resolving symbolic links)."""
    real, top = Path(os.path.realpath(path)), Path(os.path.realpath(folder))
    return top in real.parents


def _strerror(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def figure_formats() -> list[str]:
    """File suffixes matplotlib can save figures as (``png``, ``pdf``, ``svg`` ...)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return sorted(Figure().canvas.get_supported_filetypes())


def _check_ancestors(path: Path, option: str) -> Path:
    """The nearest existing ancestor of ``path`` (which must be a folder); every existing one must be a folder."""
    for anc in path.parents:
        if anc.exists():
            if not anc.is_dir():
                raise DataError(f"{option} {path}: {anc} is a file; expected a folder there")
            return anc
        if anc.is_symlink():  # a dangling link cannot be made into a folder
            raise DataError(f"{option} {path}: {anc} is a broken symbolic link; expected a folder there")
    return Path(path.anchor)


def check_output(path: str | os.PathLike[str], option: str, kind: str = "file") -> Path:
    """Check that ``path`` can be written as an output of ``kind`` (``file``, ``figure``, ``folder``, ``cache``).

    Nothing is created. Returns the absolute path.

    Raises
    ------
    DataError
        Naming the option and what was expected.
    """
    p = _norm(path)
    if not os.fspath(path):
        raise DataError(f"{option}: expected a path, got an empty string")
    if kind in ("file", "figure", "stream"):
        if p.is_dir():
            raise DataError(f"{option} {p}: is a folder; expected a file name")
        if p.exists() and not p.is_file():
            if kind == "stream" and (p.is_fifo() or p.is_char_device()):  # a live stream may go into a pipe
                if not os.access(p, os.W_OK):
                    raise DataError(f"{option} {p}: cannot write to it (permission denied)")
                return p
            raise DataError(f"{option} {p}: is not a regular file (a device or a pipe); expected a file name")
        if p.is_file() and not os.access(p, os.W_OK):
            raise DataError(f"{option} {p}: the file is read-only")
        if kind == "figure":
            fmt = p.suffix.lstrip(".").lower() or "png"
            formats = figure_formats()
            if fmt not in formats:
                raise DataError(f"{option} {p}: cannot save a figure as {fmt!r}; expected a suffix among "
                                f"{', '.join('.' + f for f in formats)}")
    elif kind in ("folder", "cache"):
        if p.exists() and not p.is_dir():
            raise DataError(f"{option} {p}: is a file; expected a folder")
    else:
        raise ValueError(f"unknown output kind {kind!r}")
    anc = p if p.is_dir() else _check_ancestors(p, option)
    if not os.access(anc, os.W_OK | os.X_OK):
        raise DataError(f"{option} {p}: cannot write in {anc} (permission denied)")
    return p


@dataclass
class _Entry:
    kind: str  # input | file | figure | folder | cache
    path: Path
    option: str
    staging: Path | None = None

    @property
    def is_output(self) -> bool:
        return self.kind in ("file", "figure", "folder", "stream")


# ----------------------------------------------------------------------------- the plan
_ACTIVE: list[OutputPlan] = []


class OutputPlan:
    """The outputs of one command: checked up front, staged while it runs, committed when it has succeeded.

    Use as a context manager: the outputs are committed when the block ends
    without an exception, discarded otherwise (or with :meth:`abort`)::

        with OutputPlan() as plan:
            plan.file(args.json, "--json")
            plan.folder(args.out, "--out")
            ...  # write with maps.atomic as usual

    Parameters
    ----------
    strict
        Refuse writes to undeclared paths (:class:`UndeclaredOutput`); with
        False they go straight through.
    """

    def __init__(self, strict: bool = True) -> None:
        self.strict = strict
        self._entries: list[_Entry] = []
        self._created: list[Path] = []  # folders this plan made, outermost first
        self._closed = False
        self._route_cm: contextlib.AbstractContextManager[None] | None = None

    # ---------------------------------------------------------------- declaring
    def input(self, path: str | os.PathLike[str], option: str) -> Path:
        """Declare an input (outputs may not overwrite it)."""
        return self._add(_Entry("input", _norm(path), option))

    def file(self, path: str | os.PathLike[str], option: str, figure: bool = False) -> Path:
        """Declare an output file (``figure``: its suffix must be a matplotlib format); returns its absolute path."""
        return self._add(_Entry("figure" if figure else "file", check_output(path, option, "figure" if figure
                                                                               else "file"), option))

    def folder(self, path: str | os.PathLike[str], option: str) -> Path:
        """Declare an output folder: everything written under it is staged."""
        return self._add(_Entry("folder", check_output(path, option, "folder"), option))

    def cache(self, path: str | os.PathLike[str], option: str) -> Path:
        """Declare a cache folder: written straight through (each file atomically), kept on failure."""
        return self._add(_Entry("cache", check_output(path, option, "cache"), option))

    def stream(self, path: str | os.PathLike[str], option: str) -> Path:
        """Declare a file the command writes line by line as it runs (not staged: a reader follows it)."""
        return self._add(_Entry("stream", check_output(path, option, "stream"), option))

    def declare_args(self, args: argparse.Namespace) -> None:
        """Declare every :class:`PlannedPath` among the parsed arguments (lists of them too)."""
        for dest, value in sorted(vars(args).items()):
            values = value if isinstance(value, (list, tuple)) else [value]
            option = "--" + dest.replace("_", "-")
            for v in values:
                if not isinstance(v, PlannedPath):
                    continue
                if v.kind == "input":
                    self.input(v, option)
                elif v.kind == "folder":
                    self.folder(v, option)
                elif v.kind == "cache":
                    self.cache(v, option)
                elif v.kind == "stream":
                    self.stream(v, option)
                else:
                    self.file(v, option, figure=v.kind == "figure")

    def _add(self, entry: _Entry) -> Path:
        if self._closed:
            raise RuntimeError("the output plan is already committed or discarded")
        for other in self._entries:
            self._check_pair(entry, other)
        self._entries.append(entry)
        if entry.kind == "stream":  # written in place as it runs: only its folder is made (removed if left empty)
            self._make_dirs(entry.path.parent, entry.option, entry.path)
        elif entry.is_output:
            self._stage(entry)
        return entry.path

    @staticmethod
    def _check_pair(a: _Entry, b: _Entry) -> None:
        if not (a.is_output or b.is_output):
            return
        if a.path == b.path or same_file(a.path, b.path):
            if a.kind == b.kind and a.option == b.option:
                raise DataError(f"{a.option} {a.path}: given twice; give each output its own path")
            if "input" in (a.kind, b.kind):
                out, inp = (a, b) if a.kind != "input" else (b, a)
                how = "" if out.path == inp.path else f" ({inp.path}, through a link)"
                raise DataError(f"{out.option} {out.path}: would overwrite the input {inp.option}{how}; "
                                "write the output elsewhere")
            raise DataError(f"{b.option} and {a.option} both name {a.path}; give each output its own path")
        for inner, outer in ((a, b), (b, a)):
            if outer.kind in ("file", "figure", "stream") and outer.path in inner.path.parents:
                raise DataError(f"{inner.option} {inner.path}: lies inside {outer.path}, which {outer.option} "
                                "writes as a file")
        for out, inp in ((a, b), (b, a)):
            if out.kind in ("file", "figure", "stream") and inp.kind == "input" and inp.path.is_dir() \
                    and out.path.exists() and _inside(out.path, inp.path):
                raise DataError(f"{out.option} {out.path}: would overwrite a file of the input {inp.option} "
                                f"{inp.path}; write the output elsewhere")

    # ---------------------------------------------------------------- staging
    def _make_dirs(self, folder: Path, option: str, target: Path) -> None:
        missing = [d for d in (folder, *folder.parents) if not d.exists()][::-1]
        for d in missing:
            try:
                d.mkdir()
            except FileExistsError:
                continue
            except OSError as exc:
                raise DataError(f"{option} {target}: cannot create the folder {d} ({_strerror(exc)})") from exc
            self._created.append(d)

    def _stage(self, entry: _Entry) -> None:
        home = entry.path if entry.kind == "folder" else entry.path.parent
        self._make_dirs(home, entry.option, entry.path)
        try:
            entry.staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=home))
        except OSError as exc:
            raise DataError(f"{entry.option} {entry.path}: cannot write in {home} ({_strerror(exc)})") from exc

    def route(self, target: Path) -> Path:
        """Where a write to ``target`` goes while the plan is open (see :func:`maps.atomic.route_writes`)."""
        t = _norm(target)
        best: _Entry | None = None
        for e in self._entries:
            if e.kind in ("file", "figure", "stream") and e.path == t:
                best = e
                break
            if e.kind in ("folder", "cache") and e.path in t.parents:
                if best is None or len(e.path.parts) > len(best.path.parts):
                    best = e
        if best is not None and best.kind in ("folder", "cache"):  # a file nobody named: not over an input
            for e in self._entries:
                if e.kind == "input" and (e.path == t or same_file(e.path, t)):
                    raise DataError(f"{best.option} {best.path}: would overwrite the input {e.option} {e.path} "
                                    "(a file it writes there); write the output elsewhere")
        if best is None:
            if self.strict:
                declared = ", ".join(f"{e.option} {e.path}" for e in self._entries if e.kind != "input") or "none"
                raise UndeclaredOutput(f"write to {t}, which the command did not declare (declared: {declared})")
            return Path(target)
        if best.kind in ("cache", "stream"):
            return Path(target)
        assert best.staging is not None
        if best.kind == "folder":
            return best.staging / t.relative_to(best.path)
        return best.staging / t.name

    # ---------------------------------------------------------------- ending
    def commit(self) -> list[Path]:
        """Move every staged file into place; returns the paths written."""
        if self._closed:
            return []
        written: list[Path] = []
        with _signals_deferred():
            try:
                for e in self._entries:
                    if e.staging is None:
                        continue
                    if e.kind == "folder":
                        for src in sorted(p for p in e.staging.rglob("*") if p.is_file()):
                            dst = e.path / src.relative_to(e.staging)
                            dst.parent.mkdir(parents=True, exist_ok=True)
                            os.replace(src, dst)
                            written.append(dst)
                    else:
                        src = e.staging / e.path.name
                        if src.is_file():
                            os.replace(src, e.path)
                            written.append(e.path)
            finally:
                self._cleanup()
        return written

    def abort(self) -> None:
        """Discard everything staged and remove the folders the plan created."""
        if self._closed:
            return
        with _signals_deferred():
            self._cleanup()

    def _cleanup(self) -> None:
        self._closed = True
        for e in self._entries:
            if e.staging is not None:
                shutil.rmtree(e.staging, ignore_errors=True)
        for d in reversed(self._created):
            with contextlib.suppress(OSError):
                d.rmdir()  # only if empty: what the commit put there stays

    # ---------------------------------------------------------------- context
    def __enter__(self) -> OutputPlan:
        _ACTIVE.append(self)
        self._route_cm = route_writes(self.route)
        self._route_cm.__enter__()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        try:
            assert self._route_cm is not None
            self._route_cm.__exit__(None, None, None)
            _ACTIVE.remove(self)
        finally:
            if exc_type is None:
                self.commit()
            else:
                self.abort()

    @property
    def outputs(self) -> list[tuple[str, Path]]:
        """(option, path) of every declared output."""
        return [(e.option, e.path) for e in self._entries if e.is_output]


def current_plan() -> OutputPlan | None:
    """The innermost open plan, or None outside one."""
    return _ACTIVE[-1] if _ACTIVE else None


def declare_file(path: str | os.PathLike[str], option: str, figure: bool = False) -> Path:
    """Declare an output file in the open plan (outside a plan: only check it)."""
    plan = current_plan()
    return plan.file(path, option, figure) if plan else check_output(path, option, "figure" if figure else "file")


def declare_folder(path: str | os.PathLike[str], option: str) -> Path:
    """Declare an output folder in the open plan (outside a plan: only check it)."""
    plan = current_plan()
    return plan.folder(path, option) if plan else check_output(path, option, "folder")


def declare_input(path: str | os.PathLike[str], option: str) -> Path:
    """Declare an input in the open plan, one the arguments name only indirectly (outside a plan: nothing)."""
    plan = current_plan()
    return plan.input(path, option) if plan else _norm(path)


def declare_cache(path: str | os.PathLike[str], option: str) -> Path:
    """Declare a cache folder in the open plan (outside a plan: only check it)."""
    plan = current_plan()
    return plan.cache(path, option) if plan else check_output(path, option, "cache")


@contextlib.contextmanager
def _signals_deferred() -> Iterator[None]:
    """Hold SIGINT/SIGTERM while files are moved, so a commit or a clean-up is never half done."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []
    previous = {s: signal.signal(s, lambda n, _f: received.append(n)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        for s in received[:1]:
            handler = previous[s]
            if callable(handler):
                handler(s, None)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(s)
