"""The ``mapfilter`` command line.

Each sub-command lives in its own module under :mod:`evaluation.commands`
defining ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``;
:data:`COMMAND_MODULES` lists them.

One exit path for every command (:func:`main`):

* bad arguments (argparse, the types of :mod:`evaluation.arguments`), bad input
  (:class:`maps.errors.DataError`) and unusable paths (``OSError``) print one
  line ``mapfilter <command>: error: ...`` and exit with code 2;
* Ctrl-C (``KeyboardInterrupt``, also when numba wraps it in a
  ``SystemError`` on the way out of a compiled kernel) prints
  ``mapfilter <command>: interrupted`` and exits with 130; SIGTERM prints
  ``terminated`` and exits with 143;
* anything else is a bug: one line ``internal error`` and exit code 1.

``--debug`` (before or after the command) adds the traceback. Every output
goes through an :class:`evaluation.outputs.OutputPlan`: declared and checked
before the command starts, committed only when it succeeds, so a failure or an
interrupt leaves nothing behind.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Iterator, Sequence
from types import FrameType

from maps.errors import DataError

COMMAND_MODULES: tuple[str, ...] = (
    "evaluation.commands.demo",
    "evaluation.commands.evaluate",
    "evaluation.commands.build_map",
    "evaluation.commands.validate_bsd",
    "evaluation.commands.experiment",
    "evaluation.commands.train_bsd",
    "evaluation.commands.predict_bsd",
    "evaluation.commands.ldd_eval",
    "evaluation.commands.trial",
    "evaluation.commands.localise",
    "evaluation.commands.import_bag",
    "evaluation.commands.label_bsd",
)


def command_name(module: str) -> str:
    """``evaluation.commands.build_map`` → ``build-map`` (every command module's ``NAME`` follows this rule)."""
    return module.rsplit(".", 1)[1].replace("_", "-")


EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 1, 2, 130, 143


class CommandParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line, ``<prog>: error: <message>``, with exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


class Terminated(BaseException):
    """SIGTERM, raised like ``KeyboardInterrupt`` so that every clean-up runs."""


def _finish(parser: argparse.ArgumentParser) -> None:
    """Give every (sub-)parser ``--debug`` and the ``_prog`` default naming it in messages."""
    parser.set_defaults(_prog=parser.prog)
    if not any("--debug" in a.option_strings for a in parser._actions):
        parser.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                            help="show the traceback of a failure")
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):
                _finish(sub)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser with every registered sub-command.

    ``only``: import and describe just that command (the others are listed
    by name): a command's module may import heavy libraries (torch), and
    ``mapfilter evaluate`` need not pay for ``train-bsd``'s.
    """
    from mapfilter import __version__

    parser = CommandParser(prog="mapfilter", description="Localisation on 2-D maps from weak observations.")
    parser.add_argument("--version", action="version", version=f"mapfilter {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of a failure")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        if only is not None and command_name(name) != only:
            sub.add_parser(command_name(name))
            continue
        module = importlib.import_module(name)
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    _finish(parser)
    return parser


def _command_of(argv: Sequence[str]) -> str | None:
    """The sub-command an argument list names (the first word that is not an option), if a known one."""
    names = {command_name(m) for m in COMMAND_MODULES}
    word = next((a for a in argv if not a.startswith("-")), None)
    return word if word in names else None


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
def _signals_raise_safely() -> Iterator[None]:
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


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mapfilter`` console script; returns the exit code (also for argument errors,
    ``--help`` and ``--version``)."""
    from evaluation.outputs import OutputPlan

    argv = list(sys.argv[1:] if argv is None else argv)
    prog, debug = "mapfilter", "--debug" in argv
    with _signals_raise_safely():
        try:
            try:
                args = build_parser(_command_of(argv)).parse_args(argv)
            except SystemExit as exc:  # argparse: --help, --version, or one error line already printed
                return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else EXIT_BAD_INPUT)
            prog, debug = args._prog, bool(getattr(args, "debug", False))
            with OutputPlan() as plan:
                plan.declare_args(args)  # every output checked before the command starts
                code = int(args._run(args) or 0)
                if code != EXIT_OK:
                    plan.abort()
            return code
        except SystemExit:  # a command that exits on purpose (its outputs are discarded)
            raise
        except BaseException as exc:  # noqa: BLE001 - the one exit path: every failure ends here
            return report_failure(prog, exc, debug)


if __name__ == "__main__":
    raise SystemExit(main())
