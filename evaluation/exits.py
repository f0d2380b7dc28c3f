"""One exit path for every command and every ``python -m`` script.

* bad input (:class:`maps.errors.DataError`) and unusable paths (``OSError``)
  are one line ``<prog>: error: ...`` and exit code 2;
* Ctrl-C (``KeyboardInterrupt``, also when numba wraps it in a
  ``SystemError`` on the way out of a compiled kernel) is
  ``<prog>: interrupted`` and 130; SIGTERM ``terminated`` and 143;
* anything else is a bug: one line ``internal error`` and exit code 1.

``--debug`` adds the traceback. :func:`report_failure` prints the line,
:func:`signals_raise_safely` turns the signals into exceptions outside
compiled code, and :func:`script` wraps a script's ``main`` in all of it
(the commands' own wrapper is :func:`evaluation.cli.main`).
"""

from __future__ import annotations

import contextlib
import functools
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Iterator, Sequence
from types import FrameType

from maps.errors import DataError

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 1, 2, 130, 143


class Terminated(BaseException):
    """SIGTERM, raised like ``KeyboardInterrupt`` so that every clean-up runs."""


def _exception_chain(exc: BaseException) -> Iterator[BaseException]:
    seen: set[int] = set()
    todo = [exc]
    while todo:
        e = todo.pop()
        if id(e) in seen:
            continue
        seen.add(id(e))
        yield e
        todo.extend(x for x in (e.__cause__, e.__context__) if x is not None)


def failure_line(exc: BaseException) -> tuple[int, str]:
    """The exit code and the one line (after ``mapfilter <command>: ``) that report ``exc``."""
    code, text = _failure(exc)
    # messages from libraries (torch, osmnx) may span lines: join them into one
    return code, " ".join(part.strip() for part in text.splitlines() if part.strip())


def _failure(exc: BaseException) -> tuple[int, str]:
    chain = list(_exception_chain(exc))
    if any(isinstance(e, KeyboardInterrupt) for e in chain):
        return EXIT_INTERRUPTED, "interrupted"
    if any(isinstance(e, Terminated) for e in chain):
        return EXIT_TERMINATED, "terminated"
    if isinstance(exc, DataError):
        return EXIT_BAD_INPUT, f"error: {exc}"
    if isinstance(exc, OSError):
        where = " -> ".join(str(f) for f in (exc.filename, exc.filename2) if f is not None)
        what = exc.strerror or str(exc) or type(exc).__name__
        return EXIT_BAD_INPUT, f"error: {where}: {what}" if where else f"error: {what}"
    if isinstance(exc, MemoryError):
        return EXIT_BAD_INPUT, "error: out of memory; try fewer routes, particles or a smaller map"
    text = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return EXIT_INTERNAL, f"internal error: {text} (a bug; rerun with --debug for the traceback)"


def _close_progress_bars() -> None:
    """End the live tqdm bars, so the last line on the terminal is ours."""
    tqdm_mod = sys.modules.get("tqdm")
    if tqdm_mod is None:
        return
    for bar in list(getattr(tqdm_mod.tqdm, "_instances", ())):
        with contextlib.suppress(Exception):
            bar.close()


def report_failure(prog: str, exc: BaseException, debug: bool = False) -> int:
    """Print the one line for ``exc`` (and the traceback with ``debug``); return the exit code."""
    code, line = failure_line(exc)
    _close_progress_bars()
    with contextlib.suppress(Exception):
        sys.stdout.flush()
    if debug:
        traceback.print_exception(exc, file=sys.stderr)
    print(f"{prog}: {line}", file=sys.stderr, flush=True)
    return code


def _inside_numba(frame: FrameType | None) -> bool:
    """Whether the main thread is running numba's own Python code (e.g. a callback from a compiled kernel)."""
    depth = 0
    while frame is not None and depth < 200:
        if str(frame.f_globals.get("__name__", "")).startswith("numba"):
            return True
        frame, depth = frame.f_back, depth + 1
    return False


def _raising(exc_type: type[BaseException]) -> Callable[[int, FrameType | None], None]:
    """A signal handler raising ``exc_type`` — but never inside numba's machinery.

    A compiled kernel calls back into Python once per call (numba unpickles a
    constant), and that callback is where Python handles a signal that came
    while the kernel ran. An exception raised there unwinds through compiled
    code: numba reports it as ``SystemError ... returned a result with an
    exception set`` at best, and at worst the interpreter crashes (seen with
    Ctrl-C in a ``parallel=True`` kernel). So the handler then installs a trace
    function that raises at the first Python call outside numba instead.
    """

    def handler(signum: int, frame: FrameType | None) -> None:
        if not _inside_numba(frame):
            raise exc_type()
        previous = sys.gettrace()

        def trace(frame: FrameType, event: str, arg: object) -> object:
            if event == "call" and not _inside_numba(frame):
                sys.settrace(previous)
                raise exc_type()
            return previous(frame, event, arg) if previous is not None else None

        sys.settrace(trace)

    return handler


@contextlib.contextmanager
def signals_raise_safely() -> Iterator[None]:
    """SIGINT → KeyboardInterrupt and SIGTERM → :class:`Terminated`, raised outside compiled code."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {signal.SIGINT: signal.getsignal(signal.SIGINT), signal.SIGTERM: signal.getsignal(signal.SIGTERM)}
    if previous[signal.SIGINT] is signal.default_int_handler:  # not when the caller ignores Ctrl-C
        signal.signal(signal.SIGINT, _raising(KeyboardInterrupt))
    signal.signal(signal.SIGTERM, _raising(Terminated))
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def script(prog: str) -> Callable[[Callable[[Sequence[str] | None], int | None]], Callable[..., int]]:
    """The same exit path for a ``python -m`` script (studies, benchmarks, converters) as for the commands.

    Decorate the script's ``main(argv)``; the wrapped ``main`` returns the exit
    code: bad input (:class:`DataError`, ``OSError``) prints one line
    ``<prog>: error: ...`` and gives 2, Ctrl-C ``<prog>: interrupted`` and 130,
    anything else ``internal error`` and 1; ``--debug`` adds the traceback.
    A script reads::

        @script("python -m evaluation.studies.trial_report")
        def main(argv: Sequence[str] | None = None) -> int:
            ...
    """

    def wrap(run: Callable[[Sequence[str] | None], int | None]) -> Callable[..., int]:
        @functools.wraps(run)
        def entry(argv: Sequence[str] | None = None) -> int:
            args = list(sys.argv[1:] if argv is None else argv)
            debug = "--debug" in args
            args = [a for a in args if a != "--debug"]
            with signals_raise_safely():
                try:
                    return int(run(args) or 0)
                except SystemExit as exc:  # argparse's own exit (--help, or its error line)
                    return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else EXIT_BAD_INPUT)
                except BaseException as exc:  # noqa: BLE001 - the one exit path
                    return report_failure(prog, exc, debug)

        return entry

    return wrap
