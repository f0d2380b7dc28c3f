"""Nothing a user gave is ever overwritten: generated from the parsers, for every command and every option.

The cases are not listed by hand: the tests walk every sub-command (the
experiments' too) and every option that takes a value. Each such option must
say what its value is (a type of :mod:`evaluation.arguments`: an input path,
an output path, or text that names no file), so a command added later — or an
output flag typed as a plain string — fails here until the plan knows it.
Then every output option is pointed at every input option of its command
(the same path, a symbolic link, a hard link), and at every other output
option: the plan must refuse each before the command starts. The ``python -m``
scripts (studies, benchmarks, converters) are walked the same way, and each
script is run with each output pointed at each of its inputs.
"""

from __future__ import annotations

import argparse
import itertools
import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_cli_reliability import _script_modules

from evaluation.arguments import ArgType, CommandParser
from evaluation.cli import build_parser
from evaluation.outputs import (
    CacheFolder,
    InputPath,
    OutputFigure,
    OutputFile,
    OutputFolder,
    OutputPlan,
    OutputStream,
)
from maps.errors import DataError

FILE_OUTPUTS = (OutputFile, OutputFigure, OutputStream)


class Untyped(Exception):
    """An option whose value the plan cannot classify."""


def leaf_parsers(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()
                 ) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """(sub-command words, parser) of every command that runs (the experiments' sub-commands too)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield prefix, parser
        return
    for action in subs:
        for name, sub in dict(action.choices).items():
            yield from leaf_parsers(sub, (*prefix, name))


def value_options(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """The options that take a value (not flags, help, version or sub-command selectors)."""
    return [a for a in parser._actions if a.option_strings and a.nargs != 0
            and not isinstance(a, (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction))]


def path_kind(action: argparse.Action) -> type | None:
    """The :mod:`evaluation.outputs` marker class of the option's values, None when they name no path."""
    t = action.type
    if isinstance(t, ArgType) or hasattr(t, "path_kind"):
        return t.path_kind  # type: ignore[union-attr]
    if t is None and action.choices is not None:
        return None  # one of a few words
    what = "free text" if t in (None, str) else repr(t)
    raise Untyped(f"{'/'.join(action.option_strings)} takes {what}: give it a "
                  "type of evaluation.arguments (existing_file, output_file, ... for a path; text or model_spec "
                  "for a value that names no file), so the output plan knows whether it reads or writes a path")


COMMANDS = list(leaf_parsers(build_parser()))
OPTIONS = [(words, a) for words, p in COMMANDS for a in value_options(p)]


def _id(words: tuple[str, ...], action: argparse.Action) -> str:
    return " ".join(words) + " " + action.option_strings[0]


@pytest.mark.parametrize("words, action", OPTIONS, ids=[_id(w, a) for w, a in OPTIONS])
def test_every_option_says_whether_it_names_a_path(words: tuple[str, ...], action: argparse.Action) -> None:
    path_kind(action)  # raises Untyped with what to do


def test_the_walk_sees_every_command_and_catches_an_untyped_output() -> None:
    names = {" ".join(w) for w, _ in COMMANDS}
    assert {"demo", "evaluate", "build-map", "trial", "localise", "experiment all", "experiment compare"} <= names
    outputs = [(w, a) for w, a in OPTIONS if path_kind(a) in (*FILE_OUTPUTS, OutputFolder)]
    assert len(outputs) >= 25, outputs  # the plan sees the outputs of every command
    p = argparse.ArgumentParser()
    p.add_argument("--report", help="write the report here")  # a new output flag, typed as a plain string
    with pytest.raises(Untyped, match="--report takes free text"):
        path_kind(value_options(p)[0])


# ----------------------------------------------------------------------------- argument lists from the parsers
def _make_input(action: argparse.Action, folder: Path) -> Path:
    """A path the input option accepts: a folder for existing_dir, else a file."""
    folder.mkdir(parents=True, exist_ok=True)
    if action.type is not None and getattr(action.type, "expected", "").endswith("folder"):
        return folder
    path = folder / "input.png"  # a suffix every output accepts: the check under test is the overwrite
    path.write_text("input\n")
    return path


def _filler(action: argparse.Action, root: Path) -> str:
    """A value a required option accepts that is not under test."""
    kind = path_kind(action)
    if kind is InputPath:
        return str(_make_input(action, root / f"in-{action.dest}"))
    if kind in (*FILE_OUTPUTS, OutputFolder, CacheFolder):
        return str(root / f"out-{action.dest}")
    for candidate in ([*action.choices] if action.choices else []) + ["bsd", "1", "0.8"]:
        try:
            action.type(candidate) if action.type is not None else None  # type: ignore[misc]
        except (ValueError, TypeError, argparse.ArgumentTypeError):
            continue
        return str(candidate)
    raise AssertionError(f"no filler value for {action.option_strings}")


def _values(action: argparse.Action, value: str) -> list[str]:
    n = action.nargs
    return [value] * (n if isinstance(n, int) else 1)


def argv_for(words: tuple[str, ...], parser: argparse.ArgumentParser, given: dict[argparse.Action, str],
             root: Path) -> list[str]:
    """``mapfilter WORDS ...`` with ``given`` and a value for every other required option (or group)."""
    chosen = dict(given)
    for group in parser._mutually_exclusive_groups:
        if group.required and not any(a in chosen for a in group._group_actions):
            first = group._group_actions[0]
            chosen[first] = _filler(first, root)
    for a in value_options(parser):
        if a.required and a not in chosen:
            chosen[a] = _filler(a, root)
    argv = list(words)
    for a, v in chosen.items():
        argv += [a.option_strings[0], *_values(a, v)]
    return argv


def _declare(argv: list[str]) -> None:
    """Parse as ``mapfilter`` does and declare the arguments to a plan (what happens before ``run``)."""
    args = build_parser(argv[0]).parse_args(argv)
    with OutputPlan() as plan:
        plan.declare_args(args)


def _conflicts(words: tuple[str, ...], parser: argparse.ArgumentParser, a: argparse.Action, b: argparse.Action
               ) -> bool:
    """Whether argparse would refuse ``a`` and ``b`` together (one mutually exclusive group)."""
    return any(a in g._group_actions and b in g._group_actions for g in parser._mutually_exclusive_groups)


PAIRS = [(w, p, o, i) for w, p in COMMANDS for o in value_options(p) for i in value_options(p)
         if path_kind(o) in (*FILE_OUTPUTS, OutputFolder) and path_kind(i) is InputPath and not _conflicts(w, p, o, i)]


@pytest.mark.parametrize("words, parser, out, inp", PAIRS,
                         ids=[f"{' '.join(w)} {o.option_strings[0]} over {i.option_strings[0]}" for w, _, o, i in PAIRS])
def test_an_output_over_an_input_is_refused(tmp_path: Path, words: tuple[str, ...], parser: argparse.ArgumentParser,
                                            out: argparse.Action, inp: argparse.Action) -> None:
    source = _make_input(inp, tmp_path / "given")
    before = source.read_bytes() if source.is_file() else None
    with pytest.raises(DataError) as same:
        _declare(argv_for(words, parser, {inp: str(source), out: str(source)}, tmp_path))
    kinds_match = source.is_dir() == (path_kind(out) is OutputFolder)
    assert ("would overwrite the input" in str(same.value)) or not kinds_match, str(same.value)
    if source.is_file():  # the same file under another name: a symbolic link and a hard link
        for name, make in (("symlink", os.symlink), ("hardlink", os.link)):
            other = tmp_path / f"{name}.png"
            make(source, other)
            with pytest.raises(DataError, match="would overwrite the input|is a file; expected a folder"):
                _declare(argv_for(words, parser, {inp: str(source), out: str(other)}, tmp_path))
        assert source.read_bytes() == before
    else:  # an existing file inside an input folder is the user's too
        (source / "kept.png").write_text("mine")
        if path_kind(out) in FILE_OUTPUTS:
            with pytest.raises(DataError, match="would overwrite a file of the input"):
                _declare(argv_for(words, parser, {inp: str(source), out: str(source / "kept.png")}, tmp_path))
        assert (source / "kept.png").read_text() == "mine"


OUT_PAIRS = [(w, p, a, b) for w, p in COMMANDS for a, b in itertools.combinations(value_options(p), 2)
             if path_kind(a) in FILE_OUTPUTS and path_kind(b) in FILE_OUTPUTS]


@pytest.mark.parametrize("words, parser, a, b", OUT_PAIRS,
                         ids=[f"{' '.join(w)} {a.option_strings[0]} and {b.option_strings[0]}"
                              for w, _, a, b in OUT_PAIRS])
def test_two_outputs_naming_one_file_are_refused(tmp_path: Path, words: tuple[str, ...],
                                                 parser: argparse.ArgumentParser, a: argparse.Action,
                                                 b: argparse.Action) -> None:
    target = tmp_path / "same.png"
    with pytest.raises(DataError, match="both name"):
        _declare(argv_for(words, parser, {a: str(target), b: str(target)}, tmp_path))
    target.write_text("")
    os.link(target, tmp_path / "other.png")
    with pytest.raises(DataError, match="both name|would overwrite"):
        _declare(argv_for(words, parser, {a: str(target), b: str(tmp_path / "other.png")}, tmp_path))


# ----------------------------------------------------------------------------- the python -m scripts
class _Parsed(Exception):
    """Raised instead of parsing: carries a script's parser, so that walking the scripts runs none of them."""


def script_parsers() -> list[tuple[str, tuple[str, ...], argparse.ArgumentParser]]:
    """(module, sub-command words, parser) of every ``python -m`` script module (and of its sub-commands)."""
    import importlib
    from unittest import mock

    def parse_args(self: CommandParser, *_: object, **__: object) -> None:
        raise _Parsed(self)

    out = []
    with mock.patch.object(CommandParser, "parse_args", parse_args):
        for module in _script_modules():
            main = importlib.import_module(module).main
            try:
                getattr(main, "__wrapped__", main)([])  # the script's own main, not its exit-code wrapper
            except _Parsed as parsed:
                out += [(module, words, p) for words, p in leaf_parsers(parsed.args[0])]
            else:
                raise AssertionError(f"{module}: main did not parse its arguments with a CommandParser")
    return out


def script_values(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """The options that take a value, and the positional arguments (a script's input is often one)."""
    return [*value_options(parser), *(a for a in parser._actions if not a.option_strings
                                      and not isinstance(a, argparse._SubParsersAction))]


def _name(action: argparse.Action) -> str:
    return action.option_strings[0] if action.option_strings else action.dest


SCRIPTS = script_parsers()
SCRIPT_OPTIONS = [(m, w, a) for m, w, p in SCRIPTS for a in script_values(p)]


@pytest.mark.parametrize("module, words, action", SCRIPT_OPTIONS,
                         ids=[" ".join((m, *w, _name(a))) for m, w, a in SCRIPT_OPTIONS])
def test_every_script_option_says_whether_it_names_a_path(module: str, words: tuple[str, ...],
                                                          action: argparse.Action) -> None:
    path_kind(action)  # raises Untyped with what to do


def test_the_walk_sees_every_script() -> None:
    modules = {m for m, _, _ in SCRIPTS}
    assert len(modules) >= 30 and {"evaluation.studies.bit_agreement", "evaluation.benchmarks.bench_scale",
                                   "evaluation.dense.sequence_files"} <= modules, modules
    assert ("evaluation.calibration.command", ("fit",)) in {(m, w) for m, w, _ in SCRIPTS}


def _accepts(action: argparse.Action, folder: bool) -> bool:
    """Whether an input option takes a folder (``folder``) or a file."""
    expected = getattr(action.type, "expected", "")
    return ("folder" in expected) if folder else ("file" in expected)


def _script_argv(parser: argparse.ArgumentParser, given: dict[argparse.Action, str], root: Path) -> list[str]:
    """``given``, a value for every other required option, and an input for every other (visible) input option:
    a script may check that inputs come together before its plan (``--dataset`` with ``--osm``)."""
    chosen = dict(given)
    for a in script_values(parser):
        excluded = any(a in g._group_actions and set(g._group_actions) & set(chosen)
                       for g in parser._mutually_exclusive_groups)  # by an option already chosen
        if a in chosen or excluded or a.help == argparse.SUPPRESS:
            continue
        if a.required or not a.option_strings or path_kind(a) is InputPath:
            chosen[a] = _filler(a, root)
    words = [v for a, v in chosen.items() if not a.option_strings for v in _values(a, v)]
    return words + [w for a, v in chosen.items() if a.option_strings for w in (a.option_strings[0], *_values(a, v))]


def _may_be(action: argparse.Action, kinds: tuple[type, ...]) -> bool:
    """Whether the option's values are of ``kinds``; an untyped option may be anything (its case fails)."""
    try:
        return path_kind(action) in kinds
    except Untyped:
        return True


def _reads_and_writes(parser: argparse.ArgumentParser) -> bool:
    """Whether the script has an output option and another option that is an input."""
    values = script_values(parser)
    return any(_may_be(o, (*FILE_OUTPUTS, OutputFolder)) and any(_may_be(i, (InputPath,)) for i in values if i is not o)
               for o in values)


SCRIPT_IO = [(m, w, p) for m, w, p in SCRIPTS if _reads_and_writes(p)]


@pytest.mark.parametrize("module, words, parser", SCRIPT_IO, ids=[" ".join((m, *w)) for m, w, _ in SCRIPT_IO])
def test_a_scripts_output_over_its_input_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str], module: str,
                                                    words: tuple[str, ...], parser: argparse.ArgumentParser) -> None:
    """``python -m <script> ... --json X`` where X is one of its inputs (each output over each input): one line,
    exit code 2, X unchanged."""
    import importlib

    main = importlib.import_module(module).main
    values = script_values(parser)
    pairs = [(o, i) for o in values for i in values if path_kind(o) in (*FILE_OUTPUTS, OutputFolder)
             and path_kind(i) is InputPath and i.help != argparse.SUPPRESS and not _conflicts(words, parser, o, i)]
    assert pairs
    for k, (out, inp) in enumerate(pairs):
        root = tmp_path / str(k)
        folder = path_kind(out) is OutputFolder
        if _accepts(inp, folder):  # an input of the output's kind: the refusal under test is the overwrite
            source = root / "given"
            source.mkdir(parents=True)
            if not folder:
                source = source / "input.png"
                source.write_text("input\n")
        else:
            source = _make_input(inp, root / "given")
        before = source.read_bytes() if source.is_file() else sorted(source.iterdir())
        capsys.readouterr()
        try:
            code = main([*words, *_script_argv(parser, {inp: str(source), out: str(source)}, root)])
        except SystemExit as exc:
            code = exc.code
        captured = capsys.readouterr()
        lines = (captured.out + captured.err).strip().splitlines()
        what = f"{_name(out)} over {_name(inp)}"
        assert code == 2 and len(lines) == 1, (what, code, lines)
        expected = ("would overwrite the input" if _accepts(inp, folder)
                    else "expected a folder" if folder else "expected a file name")
        assert expected in lines[0], (what, lines)
        assert (source.read_bytes() if source.is_file() else sorted(source.iterdir())) == before, what
