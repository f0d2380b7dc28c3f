"""Atomic file writing: write to a temporary file beside the target, then rename.

A crash or an exception mid-write leaves the previous file (or none) in place,
never a truncated one. Files get the permission bits of an ordinary
``open(path, "w")``: ``0o666`` less the process umask.

Every file the project writes goes through :func:`atomic_path` (the other
helpers call it). While a write router is installed (:func:`route_writes`,
used by :class:`evaluation.outputs.OutputPlan`), each target is first mapped
to where it should really be written, e.g. a staging folder that is moved
into place only when the whole command has succeeded.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

WriteRouter = Callable[[Path], Path]
_ROUTERS: list[WriteRouter] = []  # a stack: the innermost router decides


@contextlib.contextmanager
def route_writes(router: WriteRouter) -> Iterator[None]:
    """Send every :func:`atomic_path` target through ``router(target) -> path actually written``.

    A plain module-level stack rather than a context variable, so that writes
    from worker threads are routed too.
    """
    _ROUTERS.append(router)
    try:
        yield
    finally:
        _ROUTERS.remove(router)


def destination(target: str | os.PathLike[str]) -> Path:
    """Where a write to ``target`` lands now (``target`` itself unless a router is installed).

    Read a file back through it when the same command wrote it (e.g. reload
    the best checkpoint): while outputs are staged, it is not at ``target`` yet.
    """
    path = Path(target)
    return _ROUTERS[-1](path) if _ROUTERS else path


def _create_temp(folder: Path, prefix: str, suffix: str) -> Path:
    """Create an empty, new file in ``folder``; mode ``0o666`` less the umask (the kernel applies it)."""
    for _ in range(100):
        path = folder / f"{prefix}{secrets.token_hex(4)}{suffix}"
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return path
    raise FileExistsError(f"{folder}: could not create a temporary file {prefix}*{suffix}")


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike[str], suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto ``target`` on success.

    Parameters
    ----------
    target
        Final destination (mapped through the installed write router, if any).
    suffix
        Suffix for the temporary file (some writers, e.g. ``np.savez``, append
        one if it is missing).
    """
    target = destination(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp_path = _create_temp(target.parent, f".{target.name}.", suffix or target.suffix)
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextlib.contextmanager
def atomic_open(target: str | os.PathLike[str], mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file for writing that replaces ``target`` when closed without error."""
    with atomic_path(target) as tmp, open(tmp, mode) as fh:
        yield fh


def write_json(target: str | os.PathLike[str], payload: Any) -> None:
    """Write ``payload`` as indented JSON, atomically."""
    with atomic_open(target) as fh:
        json.dump(payload, fh, indent=2)
        fh.write("\n")


def write_text(target: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (a report, a table), atomically."""
    with atomic_open(target) as fh:
        fh.write(text)


def save_figure(fig: Any, target: str | os.PathLike[str], **kwargs: Any) -> None:
    """Save a matplotlib figure atomically (format from the target's suffix)."""
    fmt = Path(target).suffix.lstrip(".") or "png"
    with atomic_path(target) as tmp:
        fig.savefig(tmp, format=fmt, **kwargs)
