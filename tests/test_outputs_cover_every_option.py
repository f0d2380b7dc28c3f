"""Nothing a user gave is ever overwritten: generated from the parsers, for every command and every option.

The cases are not listed by hand: the tests walk every sub-command (the
experiments' too) and every option that takes a value. Each such option must
say what its value is (a type of :mod:`evaluation.arguments`: an input path,
an output path, or text that names no file), so a command added later — or an
output flag typed as a plain string — fails here until the plan knows it.
Then every output option is pointed at every input option of its command
(the same path, a symbolic link, a hard link), and at every other output
option: the plan must refuse each before the command starts.
"""

from __future__ import annotations

import argparse
import itertools
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from evaluation.arguments import ArgType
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
