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
import importlib
import sys
from collections.abc import Sequence

from evaluation.arguments import CommandParser
from evaluation.exits import (  # noqa: F401 - failure_line and _raising: tested through this module
    EXIT_BAD_INPUT,
    EXIT_OK,
    _raising,
    failure_line,
    report_failure,
    signals_raise_safely,
)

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


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mapfilter`` console script; returns the exit code (also for argument errors,
    ``--help`` and ``--version``)."""
    from evaluation.outputs import OutputPlan

    argv = list(sys.argv[1:] if argv is None else argv)
    prog, debug = "mapfilter", "--debug" in argv
    with signals_raise_safely():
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
