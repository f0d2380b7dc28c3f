"""Settings declared once: a dataclass field carries its flag, help, check and JSON form.

A settings class is a frozen dataclass whose fields are declared with
:func:`setting`::

    @dataclass(frozen=True)
    class Design:
        q: float = setting(0.75, "--q", "accuracy of the bits", check=lambda v: 0.5 < v < 1,
                           expected="an accuracy in (0.5, 1)")

and everything else comes from that one declaration:

* :func:`check_settings` — a :class:`~maps.errors.DataError` naming the flag on a bad value;
* :func:`settings_dict` / :func:`settings_from_dict` — the JSON form and back (unknown keys, wrong
  types and bad values are refused naming the file and the key);
* :func:`with_overrides` — ``KEY=VALUE`` overrides (dotted keys reach nested settings, ``map.spacing_m=4``),
  each value parsed by the field's own type;
* :func:`evaluation.arguments.add_setting_arguments` — the command-line flags.

A field may itself be a settings class (nested settings, e.g. a trial design's map definition).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from maps.errors import DataError

_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


@dataclass(frozen=True)
class Setting:
    """What a field declares: its command-line flag, help text, check and what the check expects."""

    flag: str
    help: str
    check: Callable[[Any], bool] | None = None
    expected: str = ""
    choices: tuple[str, ...] | None = None
    metavar: str | None = None


def setting(default: Any, flag: str, help: str, *, check: Callable[[Any], bool] | None = None, expected: str = "",
            choices: Sequence[str] | None = None, metavar: str | None = None) -> Any:
    """A dataclass field declared with its flag, help and check (see the module docstring)."""
    meta = Setting(flag=flag, help=help, check=check, expected=expected,
                   choices=None if choices is None else tuple(choices), metavar=metavar)
    if isinstance(default, (list, dict, set)):
        raise TypeError("setting(): use a tuple or a settings instance as a default, not a mutable value")
    if dataclasses.is_dataclass(default):
        return dataclasses.field(default_factory=lambda: default, metadata={"setting": meta})
    return dataclasses.field(default=default, metadata={"setting": meta})


def is_settings(obj: Any) -> bool:
    """True for a settings class or instance (a dataclass with at least one :func:`setting` field)."""
    return dataclasses.is_dataclass(obj) and any("setting" in f.metadata for f in dataclasses.fields(obj))


def declared(cls_or_obj: Any) -> Iterator[tuple[dataclasses.Field, Setting]]:
    """The declared fields of a settings class, with their declarations."""
    for f in dataclasses.fields(cls_or_obj):
        if "setting" in f.metadata:
            yield f, f.metadata["setting"]


def field_type(cls: type, name: str) -> Any:
    """The resolved type annotation of field ``name`` of ``cls``."""
    return typing.get_type_hints(cls)[name]


def _base(tp: Any) -> tuple[Any, bool]:
    """(the type without ``None``, whether ``None`` is allowed)."""
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return rest[0], True
    return tp, False


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """``value`` (from JSON) as type ``tp``, or :class:`DataError` naming ``where``."""
    base, nullable = _base(tp)
    if value is None:
        if nullable:
            return None
        raise DataError(f"{where}: expected a value, got null")
    if base is bool:
        if isinstance(value, bool):
            return value
        raise DataError(f"{where}: expected true or false, got {value!r}")
    if base is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
        raise DataError(f"{where}: expected a finite number, got {value!r}")
    if base is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return int(value)
        raise DataError(f"{where}: expected an integer, got {value!r}")
    if base is str:
        if isinstance(value, str):
            return value
        raise DataError(f"{where}: expected a string, got {value!r}")
    if typing.get_origin(base) is tuple:
        if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
            return tuple(value)
        raise DataError(f"{where}: expected a list of strings, got {value!r}")
    if is_settings(base):
        if not isinstance(value, Mapping):
            raise DataError(f"{where}: expected an object of {base.__name__} settings, got {value!r}")
        return settings_from_dict(base, value, where)
    raise TypeError(f"{where}: settings of type {tp!r} are not supported")


def parse_text(text: str, tp: Any, where: str) -> Any:
    """A command-line or ``KEY=VALUE`` text as type ``tp`` (``none`` for an optional value)."""
    base, nullable = _base(tp)
    t = text.strip()
    if nullable and t.lower() in ("none", "null", ""):
        return None
    try:
        if base is bool:
            if t.lower() in _TRUE:
                return True
            if t.lower() in _FALSE:
                return False
            raise ValueError(text)
        if base is float:
            v = float(t)
            if not math.isfinite(v):
                raise ValueError(text)
            return v
        if base is int:
            return int(t)
        if base is str:
            return t
        if typing.get_origin(base) is tuple:
            return tuple(p.strip() for p in t.split(",") if p.strip())
    except ValueError:
        kind = {bool: "true or false", float: "a finite number", int: "an integer"}.get(base, "a value")
        raise DataError(f"{where}: expected {kind}, got {text!r}") from None
    raise DataError(f"{where}: cannot be set from text (a {getattr(base, '__name__', base)} setting)")


def check_settings(obj: Any) -> None:
    """Raise :class:`DataError` naming the flag of the first field whose value its check refuses (nested too)."""
    for f, meta in declared(obj):
        value = getattr(obj, f.name)
        if is_settings(value):
            check_settings(value)
            continue
        if meta.choices is not None and value not in meta.choices:
            raise DataError(f"{meta.flag} {value!r}: expected one of {', '.join(meta.choices)}")
        if isinstance(value, float) and not math.isfinite(value):
            raise DataError(f"{meta.flag} {value}: expected {meta.expected or 'a finite number'}")
        if meta.check is not None and value is not None and not meta.check(value):
            raise DataError(f"{meta.flag} {value}: expected {meta.expected}")


def settings_dict(obj: Any) -> dict[str, Any]:
    """The JSON form: {field: value}, tuples as lists, nested settings as objects."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if is_settings(value):
            value = settings_dict(value)
        elif isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


def settings_from_dict(cls: type, data: Mapping[str, Any], origin: str, base: Any = None) -> Any:
    """An instance of ``cls`` from its JSON form (missing keys keep ``base``'s values, or the defaults).

    Raises
    ------
    DataError
        Naming ``origin`` and the key: an unknown key, a value of the wrong type, a value its check refuses.
    """
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise DataError(f"{origin}: unknown setting {unknown[0]!r}; expected some of {', '.join(sorted(names))}")
    start = cls() if base is None else base
    changes = {}
    for key, value in data.items():
        tp = field_type(cls, key)
        inner = getattr(start, key)
        if is_settings(inner) and isinstance(value, Mapping):
            changes[key] = settings_from_dict(type(inner), value, f"{origin}: {key}", inner)
        else:
            changes[key] = _coerce(value, tp, f"{origin}: {key}")
    obj = dataclasses.replace(start, **changes)
    try:
        check_settings(obj)
    except DataError as exc:
        raise DataError(f"{origin}: {exc}") from None
    return obj


def with_overrides(obj: Any, assignments: Sequence[str], origin: str = "--set") -> tuple[Any, dict[str, Any]]:
    """``obj`` with ``KEY=VALUE`` assignments applied (dotted keys for nested settings), and {key: value} applied.

    Raises
    ------
    DataError
        Naming the assignment: no ``=``, an unknown key, a value its field's type or check refuses.
    """
    applied: dict[str, Any] = {}
    for text in assignments:
        key, sep, value = text.partition("=")
        key = key.strip()
        if not sep or not key:
            raise DataError(f"{origin} {text!r}: expected KEY=VALUE")
        obj = _assign(obj, key.split("."), value, f"{origin} {key}")
        applied[key] = _get(obj, key.split("."))
    try:
        check_settings(obj)
    except DataError as exc:
        raise DataError(f"{origin}: {exc}") from None
    return obj, applied


def _get(obj: Any, path: list[str]) -> Any:
    for p in path:
        obj = getattr(obj, p)
    return list(obj) if isinstance(obj, tuple) else obj


def _assign(obj: Any, path: list[str], text: str, where: str) -> Any:
    names = [f.name for f in dataclasses.fields(obj)]
    if path[0] not in names:
        raise DataError(f"{where}: unknown setting; expected one of {', '.join(names)}")
    inner = getattr(obj, path[0])
    if len(path) > 1:
        if not is_settings(inner):
            raise DataError(f"{where}: {path[0]} has no settings inside")
        return dataclasses.replace(obj, **{path[0]: _assign(inner, path[1:], text, where)})
    if is_settings(inner):
        raise DataError(f"{where}: a group of settings; set one of its keys ({path[0]}.KEY=VALUE)")
    return dataclasses.replace(obj, **{path[0]: parse_text(text, field_type(type(obj), path[0]), where)})


def changed(obj: Any, other: Any, prefix: str = "") -> dict[str, Any]:
    """{dotted key: value in ``obj``} for every setting that differs from ``other``."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        a, b = getattr(obj, f.name), getattr(other, f.name)
        if is_settings(a) and is_settings(b):
            out.update(changed(a, b, f"{prefix}{f.name}."))
        elif a != b:
            out[f"{prefix}{f.name}"] = list(a) if isinstance(a, tuple) else a
    return out
