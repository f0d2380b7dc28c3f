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

A model that cannot be imported, or a class that does not implement the
protocol, is one :class:`~maps.errors.DataError` line naming it and what is
missing.
"""

from __future__ import annotations

import importlib
import inspect
import json
from importlib import metadata
from typing import Any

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
            raise DataError(f"model {spec!r}: keyword arguments {kw_text!r} are not valid JSON ({exc.msg})") from exc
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
    except ImportError as exc:
        raise DataError(f"{kind} {spec!r}: cannot import module {module_name!r} ({exc})") from exc
    cls = getattr(module, cls_name, None)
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
    params = inspect.signature(cls).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    for key, value in (defaults or {}).items():
        if key not in kwargs and (takes_any or key in params):
            kwargs[key] = value
    unknown = [k for k in kwargs if not takes_any and k not in params]
    if unknown:
        raise DataError(f"{kind} {spec!r}: {cls.__name__} takes no argument {', '.join(map(repr, unknown))} "
                        f"(it takes {', '.join(params) or 'none'})")
    try:
        return cls(**kwargs)
    except DataError as exc:
        raise DataError(f"{kind} {spec!r}: {exc}") from exc
    except TypeError as exc:
        raise DataError(f"{kind} {spec!r}: {exc}") from exc


def load_models(specs: list[str] | tuple[str, ...] | None, protocol: type,
                defaults: dict[str, Any] | None = None) -> list[Any]:
    """:func:`load_model` of every spec."""
    return [load_model(s, protocol, defaults) for s in (specs or [])]
