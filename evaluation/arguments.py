"""Argument types for the command line and for method options: every value is checked when it is parsed.

Each type is a callable ``text -> value`` that raises
:class:`argparse.ArgumentTypeError` with ``expected <what>, got <text>``; used as
``type=`` of an argparse option, argparse prints
``mapfilter <command>: error: argument --alpha: expected a number in [0.5, 1], got '2'``
and exits with code 2 before the command starts. The same callables parse the
``--option KEY=VALUE`` values of methods (:func:`evaluation.routes.methods.parse_method_options`).

Path types mark their value for the output plan (:mod:`evaluation.outputs`):
``existing_file`` / ``existing_dir`` / ``existing_path`` / ``input_stream`` are
inputs (outputs may not overwrite them), ``output_file`` / ``output_figure`` /
``output_dir`` / ``cache_dir`` / ``output_stream`` are outputs, checked
(writable, no folder where a file is expected, not over an input, ...) before
any work. Every option that takes a value has one of these types, or a type
that says it is no path (``text``, ``model_spec``, the number types, choices):
``tests/test_outputs_cover_every_option.py`` walks the parsers and fails for an
option that could name a file unseen by the plan.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from typing import Any

from evaluation.exits import EXIT_BAD_INPUT
from evaluation.outputs import CacheFolder, InputPath, OutputFigure, OutputFile, OutputFolder, OutputStream


class CommandParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line, ``<prog>: error: <message>``, with exit code 2: the
    ``mapfilter`` commands' and every ``python -m`` script's (no usage block before the line)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


class ArgType:
    """A parsing function with a human description of what it accepts (``.expected``)."""

    #: the :mod:`evaluation.outputs` marker class of a path type's values, None for a value that is no path
    path_kind: type | None = None

    def __init__(self, parse: Callable[[str], Any], expected: str, name: str, path_kind: type | None = None) -> None:
        self._parse = parse
        self.expected = expected
        self.path_kind = path_kind
        self.__name__ = name  # argparse names the type in its fallback message

    def __call__(self, text: str) -> Any:
        try:
            return self._parse(text)
        except (ValueError, TypeError, OverflowError) as exc:
            raise argparse.ArgumentTypeError(f"expected {self.expected}, got {text!r}") from exc

    def __repr__(self) -> str:
        return f"<argument type: {self.expected}>"


def _interval(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    if lo is not None and hi is not None:
        return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {hi:g}"
    return ""


def float_in(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, hi_open: bool = False,
             what: str | None = None) -> ArgType:
    """A finite float in the interval given (``None``: unbounded); NaN and ±inf are refused."""

    def parse(text: str) -> float:
        value = float(text)
        if not math.isfinite(value):
            raise ValueError("not finite")
        if lo is not None and (value < lo or (lo_open and value == lo)):
            raise ValueError("below the range")
        if hi is not None and (value > hi or (hi_open and value == hi)):
            raise ValueError("above the range")
        return value

    span = _interval(lo, hi, lo_open, hi_open)
    expected = what or (f"a number in {span}" if lo is not None and hi is not None
                        else f"a number {span}" if span else "a finite number")
    return ArgType(parse, expected, "float")


def int_in(lo: int | None = None, hi: int | None = None, what: str | None = None) -> ArgType:
    """An integer in ``[lo, hi]`` (``None``: unbounded)."""

    def parse(text: str) -> int:
        value = int(str(text).strip())
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise ValueError("out of range")
        return value

    span = _interval(lo, hi, False, False)
    expected = what or (f"an integer in {span}" if lo is not None and hi is not None
                        else f"an integer {span}" if span else "an integer")
    return ArgType(parse, expected, "int")


finite_float = float_in()
positive_float = float_in(0.0, None, lo_open=True, what="a positive number")
non_negative_float = float_in(0.0, None, what="a number >= 0")
probability = float_in(0.0, 1.0, what="a probability in [0, 1]")
open_probability = float_in(0.0, 1.0, lo_open=True, hi_open=True, what="a probability in (0, 1)")
classifier_accuracy = float_in(0.5, 1.0, what="a classifier accuracy in [0.5, 1]")
turn_threshold = float_in(0.0, 180.0, lo_open=True, hi_open=True, what="degrees in (0, 180)")
integer = int_in()
positive_int = int_in(1, what="a positive integer")
non_negative_int = int_in(0, what="an integer >= 0")
seed = int_in(0, 2**63 - 1, what="a seed: an integer >= 0")

_TRUE = frozenset(("1", "true", "yes", "on"))
_FALSE = frozenset(("0", "false", "no", "off"))


def _boolean(text: str) -> bool:
    low = str(text).strip().lower()
    if low in _TRUE:
        return True
    if low in _FALSE:
        return False
    raise ValueError(text)


boolean = ArgType(_boolean, "true or false (also yes/no, 1/0, on/off)", "bool")


def one_of(*choices: str) -> ArgType:
    """One of the given words."""

    def parse(text: str) -> str:
        if text not in choices:
            raise ValueError(text)
        return text

    return ArgType(parse, f"one of {', '.join(choices)}", "choice")


# ----------------------------------------------------------------------------- paths
def _existing(text: str, want_dir: bool | None) -> InputPath:
    if not text:
        raise ValueError("empty")
    if not os.path.exists(text):
        raise argparse.ArgumentTypeError(f"{text}: not found")
    if want_dir is True and not os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text}: is a file; expected a folder")
    if want_dir is False and os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text}: is a folder; expected a file")
    if not os.access(text, os.R_OK | (os.X_OK if os.path.isdir(text) else 0)):
        raise argparse.ArgumentTypeError(f"{text}: not readable (permission denied)")
    return InputPath(text)


existing_file = ArgType(lambda t: _existing(t, False), "an existing file", "file", InputPath)
existing_dir = ArgType(lambda t: _existing(t, True), "an existing folder", "folder", InputPath)
existing_path = ArgType(lambda t: _existing(t, None), "an existing file or folder", "path", InputPath)
#: a file read as a stream, or ``-`` for standard input
input_stream = ArgType(lambda t: t if t == "-" else _existing(t, False), "an existing file, or - for standard input",
                       "input", InputPath)


def _nonempty(cls: type) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        if not text.strip():
            raise ValueError("empty")
        return cls(text)

    return parse


output_file = ArgType(_nonempty(OutputFile), "a file name to write", "output file", OutputFile)
output_figure = ArgType(_nonempty(OutputFigure), "an image file name to write (.png, .pdf, .svg ...)", "figure",
                        OutputFigure)
output_dir = ArgType(_nonempty(OutputFolder), "a folder to write into", "output folder", OutputFolder)
cache_dir = ArgType(_nonempty(CacheFolder), "a cache folder", "cache folder", CacheFolder)
#: a file written line by line as the command runs, or ``-`` for standard output
output_stream = ArgType(lambda t: t if t == "-" else _nonempty(OutputStream)(t),
                        "a file name to write, or - for standard output", "output stream", OutputStream)


def _text(text: str) -> str:
    if not text.strip():
        raise ValueError("empty")
    return text


#: free text that names no file or folder (an address, a name, a comma-separated list, KEY=VALUE)
text = ArgType(_text, "a non-empty value", "text")
#: a model spec: a registered name or module:Class[:json-kwargs] (loaded by evaluation.sensors, not a path)
model_spec = ArgType(_text, "a model: a registered name or module:Class[:json-kwargs]", "model")


def not_a_path(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """Mark an argparse type function whose values are checked and name no file (e.g. a method name)."""
    parse.path_kind = None  # type: ignore[attr-defined]
    return parse


def deprecated_alias(new_flag: str) -> type[argparse.Action]:
    """An ``action=`` for an old flag name: stores like ``new_flag`` and says once, on stderr, to use that.

    >>> p = argparse.ArgumentParser()
    >>> _ = p.add_argument("--calibrate-on", dest="calibrate_on")
    >>> _ = p.add_argument("--calibration", dest="calibrate_on", action=deprecated_alias("--calibrate-on"))
    """

    class DeprecatedAlias(argparse.Action):
        def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                     option_string: str | None = None) -> None:
            import sys

            print(f"{parser.prog}: note: {option_string} is deprecated; use {new_flag}", file=sys.stderr)
            setattr(namespace, self.dest, values)

    return DeprecatedAlias


def _setting_type(tp: Any, meta: Any, where: str) -> ArgType:
    """The argparse ``type=`` of a declared setting: its field's type, then its check."""
    from maps.errors import DataError
    from maps.fields import parse_text

    def parse(text: str) -> Any:
        try:
            value = parse_text(text, tp, where)
        except DataError as exc:
            raise ValueError(str(exc)) from exc
        if meta.check is not None and value is not None and not meta.check(value):
            raise ValueError(text)
        return value

    return ArgType(parse, meta.expected or "a value", where.lstrip("-").replace("-", "_"))


def add_setting_arguments(p: argparse.ArgumentParser | Any, cls: type, defaults: Any, exclude: tuple[str, ...] = (),
                          prefix: str = "") -> None:
    """Add one flag per declared field of the settings class ``cls`` (:mod:`maps.fields`), nested ones too.

    The flags store into ``<prefix><field>`` only when given (``argparse.SUPPRESS``),
    so :func:`settings_from_args` applies exactly what the user typed on top of
    any base (the defaults, or a ``--design`` file). ``defaults`` is shown in the help.
    """
    from maps.fields import declared, field_type, is_settings

    for f, meta in declared(cls):
        if f.name in exclude:
            continue
        default = getattr(defaults, f.name)
        if is_settings(default):
            add_setting_arguments(p, type(default), default, prefix=f"{prefix}{f.name}.")
            continue
        tp = field_type(cls, f.name)
        shown = ",".join(default) if isinstance(default, tuple) else default
        helptext = f"{meta.help} (default {shown if shown not in ('', None) else 'none'})"
        kwargs: dict[str, Any] = {"dest": f"{prefix}{f.name}", "default": argparse.SUPPRESS, "help": helptext}
        if tp is bool:
            p.add_argument(meta.flag, action=argparse.BooleanOptionalAction, **kwargs)
        else:
            if meta.choices is not None:
                kwargs["choices"] = meta.choices
            p.add_argument(meta.flag, type=_setting_type(tp, meta, meta.flag), metavar=meta.metavar, **kwargs)


def settings_from_args(args: argparse.Namespace, base: Any, prefix: str = "") -> tuple[Any, dict[str, Any]]:
    """``base`` with every flag of :func:`add_setting_arguments` that was given; and {dotted key: value} given."""
    import dataclasses

    from maps.fields import check_settings, declared, is_settings

    changes: dict[str, Any] = {}
    given: dict[str, Any] = {}
    for f, _ in declared(base):
        value = getattr(base, f.name)
        if is_settings(value):
            inner, inner_given = settings_from_args(args, value, f"{prefix}{f.name}.")
            if inner_given:
                changes[f.name] = inner
                given.update(inner_given)
        elif hasattr(args, f"{prefix}{f.name}"):
            changes[f.name] = getattr(args, f"{prefix}{f.name}")
            given[f"{prefix}{f.name}"] = changes[f.name]
    out = dataclasses.replace(base, **changes) if changes else base
    if not prefix:
        check_settings(out)
    return out, given
