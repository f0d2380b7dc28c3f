"""Sensor models by name, so a user's model is selected without editing the project.

A *spec* names one observation or transition model:

* a registered name, optionally with JSON keyword arguments:
  ``bsd``, ``bsd:{"q": 0.9}``, ``compass:{"sigma_deg": 15}``, ``turns:{"mode": "lr"}``;
* ``module:Class`` or ``module:Class:{json kwargs}``, e.g.
  ``mysensors.wifi:WifiModel:{"rssi_sigma": 4}`` — any importable class;
* a name a package registers as a Python entry point, group
  ``mapfilter.observation_models`` (``mapfilter.transition_models`` for
  transition models); the project's own models are registered the same way
  in ``pyproject.toml``.

A model that cannot be imported (whatever its module raises: an
``ImportError``, a ``SyntaxError``, an exception at import time), a class that
does not implement the protocol, keyword arguments of the wrong type (checked
against the constructor's annotations) or a constructor that raises is one
:class:`~maps.errors.DataError` line naming the spec: a plug-in's failure is
bad input, not a bug of mapfilter. :func:`warnings_named_once` collects what
the models warn while they run and shows each warning once, naming the model.
"""

from __future__ import annotations

import contextlib
import importlib
import inspect
import json
import os
import sys
import types
import typing
import warnings
from collections.abc import Iterator, Sequence
from importlib import metadata
from typing import Any, TextIO

from maps.errors import DataError
from observation_models.base import ObservationModel, TransitionModel

GROUPS = {ObservationModel: "mapfilter.observation_models", TransitionModel: "mapfilter.transition_models"}
KIND_NAMES = {ObservationModel: "observation model", TransitionModel: "transition model"}
REQUIRED = ("log_likelihood", "simulate")


def registered(protocol: type) -> dict[str, str]:
    """Entry-point name → ``module:Class`` of the installed models of ``protocol``."""
    try:
        eps = metadata.entry_points(group=GROUPS[protocol])
    except Exception:  # noqa: BLE001 - a broken installation must not hide the other ways to name a model
        return {}
    return {ep.name: ep.value for ep in eps}


def _split(spec: str, names: dict[str, str]) -> tuple[str, str, dict[str, Any]]:
    """(module, class, kwargs) of a spec."""
    text = spec.strip()
    head, sep, rest = text.partition(":")
    if head in names:
        target, kw_text = names[head], rest if sep else ""
    else:
        mod, sep2, tail = text.partition(":")
        if not sep2 or not mod or not tail:
            known = ", ".join(sorted(names)) or "none installed"
            raise DataError(f"model {spec!r}: expected a registered name ({known}) or module:Class[:json-kwargs]")
        cls, sep3, kw_text = tail.partition(":")
        target = f"{mod}:{cls}"
        kw_text = kw_text if sep3 else ""
    module, _, cls_name = target.partition(":")
    kwargs: dict[str, Any] = {}
    if kw_text:
        try:
            kwargs = json.loads(kw_text)
        except json.JSONDecodeError as exc:
            raise DataError(f"model {spec[:80]!r}: keyword arguments {kw_text[:60]!r} are not valid JSON "
                            f"({exc.msg})") from exc
        except (RecursionError, ValueError) as exc:  # nested too deeply, an integer of more than 4300 digits
            raise DataError(f"model {spec[:80]!r}: keyword arguments are not JSON this parser can read "
                            f"({type(exc).__name__})") from None
        if not isinstance(kwargs, dict):
            raise DataError(f"model {spec!r}: keyword arguments must be a JSON object, got {kw_text!r}")
    return module, cls_name, kwargs


def load_model(spec: str, protocol: type, defaults: dict[str, Any] | None = None) -> Any:
    """The model a spec names, built with its keyword arguments (``defaults`` fill the ones it accepts).

    Raises
    ------
    DataError
        The module or class cannot be imported, it is not a model of ``protocol``,
        the keyword arguments do not fit, or the constructor refuses them.
    """
    kind = KIND_NAMES[protocol]
    module_name, cls_name, kwargs = _split(spec, registered(protocol))
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001 - a plug-in's module may raise anything while it is imported
        raise DataError(f"cannot import module {module_name!r} for spec {spec!r}: {_exc_text(exc)}") from exc
    try:
        cls = getattr(module, cls_name, None)
    except Exception as exc:  # noqa: BLE001 - a module's __getattr__ may raise
        raise DataError(f"{kind} {spec!r}: cannot read {cls_name!r} from module {module_name!r}: "
                        f"{_exc_text(exc)}") from exc
    if cls is None:
        raise DataError(f"{kind} {spec!r}: module {module_name!r} has no {cls_name!r}")
    if not (inspect.isclass(cls) and issubclass(cls, protocol)):
        what = cls.__name__ if inspect.isclass(cls) else type(cls).__name__
        missing = [m for m in REQUIRED if not callable(getattr(cls, m, None))]
        hint = f" (missing {', '.join(missing)})" if missing else ""
        raise DataError(f"{kind} {spec!r}: {what} is not a {protocol.__module__}.{protocol.__name__}{hint}; "
                        f"subclass it and implement {' and '.join(REQUIRED)}")
    abstract = sorted(getattr(cls, "__abstractmethods__", ()))
    if abstract:
        raise DataError(f"{kind} {spec!r}: {cls.__name__} does not implement {', '.join(abstract)}")
    try:
        params = inspect.signature(cls).parameters
    except (TypeError, ValueError) as exc:
        raise DataError(f"{kind} {spec!r}: cannot read the arguments of {cls.__name__} ({exc})") from exc
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    for key, value in (defaults or {}).items():
        if key not in kwargs and (takes_any or key in params):
            kwargs[key] = value
    unknown = [k for k in kwargs if not takes_any and k not in params]
    if unknown:
        raise DataError(f"{kind} {spec!r}: {cls.__name__} takes no argument {', '.join(map(repr, unknown))} "
                        f"(it takes {', '.join(params) or 'none'})")
    _check_argument_types(cls, kwargs, f"{kind} {spec!r}")
    try:
        with warnings_named_once(f"{kind} {spec!r}"):
            return cls(**kwargs)
    except DataError as exc:
        raise DataError(f"{kind} {spec!r}: {exc}") from exc
    except Exception as exc:  # noqa: BLE001 - a user's constructor may refuse its arguments with anything
        raise DataError(f"{kind} {spec!r}: {cls.__name__} refused its arguments: {_exc_text(exc)}") from exc


def _exc_text(exc: BaseException) -> str:
    """``Type: message`` of an exception, on one line."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


#: the JSON values each simple annotation accepts (bool is no number here, though Python says it is)
_JSON_TYPES: dict[Any, tuple[type, ...]] = {float: (float, int), int: (int,), str: (str,), bool: (bool,),
                                           list: (list,), dict: (dict,)}
_JSON_NAMES: dict[type, str] = {float: "a number", int: "an integer", str: "text", bool: "true or false",
                                list: "a list", dict: "an object", type(None): "null"}


def _accepted(hint: Any) -> tuple[type, ...] | None:
    """The JSON value types an annotation accepts (None: an annotation this check does not read)."""
    if hint in _JSON_TYPES:
        return _JSON_TYPES[hint]
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (list, tuple, Sequence):
        return (list,)
    if origin is dict:
        return (dict,)
    if origin in (typing.Union, types.UnionType) and args:
        parts = [(type(None),) if a is type(None) else _accepted(a) for a in args]
        if any(p is None for p in parts):
            return None
        return tuple(t for p in parts for t in p)  # type: ignore[union-attr]
    return None


def _check_argument_types(cls: type, kwargs: dict[str, Any], where: str) -> None:
    """Refuse a JSON keyword argument whose type the constructor's annotation rules out (``"q": "high"``)."""
    try:
        hints = typing.get_type_hints(cls.__init__)
    except Exception:  # noqa: BLE001 - unresolvable annotations: the constructor checks its own arguments
        return
    for key, value in kwargs.items():
        accepted = _accepted(hints.get(key))
        if accepted is None:
            continue
        if isinstance(value, bool) and bool not in accepted:
            ok = False
        else:
            ok = isinstance(value, accepted)
        if not ok:
            names = " or ".join(dict.fromkeys(_JSON_NAMES[t] for t in accepted
                                              if t in _JSON_NAMES and not (t is int and float in accepted)))
            raise DataError(f"{where}: {key}: expected {names}, got {json.dumps(value)[:40]}")


@contextlib.contextmanager
def warnings_named_once(what: str, models: Sequence[Any] = (), stream: TextIO | None = None) -> Iterator[None]:
    """Show each distinct warning raised inside the block once, naming the model it came from.

    A warning whose source file is a model's own module is named by that
    model's class (numpy's floating-point warnings point at the line that
    computed: a user's ``log_likelihood``); any other by its file and line.
    One line per distinct warning on ``stream`` (stderr), at its first
    occurrence: ``<what>: warning: JunctionDetector: RuntimeWarning: invalid
    value encountered in log (shown once)``.
    """
    out = stream if stream is not None else sys.stderr
    files = {}
    for m in models:
        with contextlib.suppress(TypeError, OSError):
            src = inspect.getsourcefile(type(m))
            if src:
                files[os.path.realpath(src)] = type(m).__name__
    seen: set[tuple[str, str, int, str]] = set()

    def show(message: Warning | str, category: type[Warning], filename: str, lineno: int,
             file: TextIO | None = None, line: str | None = None) -> None:
        key = (category.__name__, filename, lineno, str(message))
        if key in seen:
            return
        seen.add(key)
        origin = files.get(os.path.realpath(filename), f"{filename}:{lineno}")
        text = " ".join(str(message).split())
        print(f"{what}: warning: {origin}: {category.__name__}: {text} (shown once)", file=out, flush=True)

    with warnings.catch_warnings():
        warnings.simplefilter("always")  # every occurrence reaches show(), which prints each distinct one once
        warnings.showwarning = show  # type: ignore[assignment]
        yield


def load_models(specs: list[str] | tuple[str, ...] | None, protocol: type,
                defaults: dict[str, Any] | None = None) -> list[Any]:
    """:func:`load_model` of every spec."""
    return [load_model(s, protocol, defaults) for s in (specs or [])]
