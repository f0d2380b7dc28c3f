"""Free parameters of a sensor model: what a calibration may fit, and the model rebuilt with other values.

Every model (observation or transition) answers three questions, so a
calibration fits any of them the same way, ours and a user's alike
(:mod:`evaluation.calibration.through_filter`):

* :func:`free_parameters` — which of its constructor arguments may be fitted,
  their valid range and the range to search. A model declares them in a
  ``FREE_PARAMETERS`` class attribute (or overrides ``free_parameters()``);
  a model that declares nothing has them *discovered*: a constructor argument
  named ``temperature`` or ``scale`` kept as an attribute of the same name
  (searched over a factor of 100 either side of its value).
* :func:`parameter_values` — their current values (the attributes).
* :func:`rebuilt` — the same model with other values, through its
  constructor, its other arguments read from the attributes of the same names
  (the scikit-learn convention). A model whose constructor arguments are not
  attributes overrides ``with_parameters``.

A parameter may only *rescale* the log-likelihood: its state-dependent part
at value ``v`` is ``(v / v0) ** rescale_power`` times the one at ``v0`` (a
temperature: power 1; the embedding's distance scale: -1; a von Mises
compass' σ: -2, since κ = 1/σ²). A calibration then computes the
log-likelihoods once and rescales them at every trial value.

Examples
--------
>>> from observation_models.example_user_model import JunctionDetector
>>> class Scaled(JunctionDetector):
...     def __init__(self, hit_rate=0.9, false_alarm=0.1, temperature=1.0):
...         super().__init__(hit_rate, false_alarm)
...         self.temperature = temperature
>>> [p.name for p in free_parameters(Scaled())]
['temperature']
>>> rebuilt(Scaled(0.8), {"temperature": 0.5}).hit_rate
0.8
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass
from typing import Any

from maps.errors import DataError

#: constructor arguments fitted on any model that declares nothing
DISCOVERED = ("temperature", "scale")
#: a discovered parameter is searched over this factor either side of its value
DISCOVERED_SPAN = 100.0


@dataclass(frozen=True)
class FreeParameter:
    """One fittable constructor argument of a model.

    Attributes
    ----------
    name
        The constructor argument (and attribute) it sets.
    low, high
        The valid range, inclusive: a calibration file holding a value outside is refused.
    search
        The range a fit searches (within the valid one); None: the valid range.
    log
        Search in log space (positive scales, rates spanning decades).
    rescale_power
        When the value only rescales the log-likelihood's state-dependent part,
        its power (see the module docstring); None: the model is rebuilt and
        its log-likelihoods recomputed at each trial value.
    """

    name: str
    low: float
    high: float
    search: tuple[float, float] | None = None
    log: bool = True
    rescale_power: float | None = None

    def __post_init__(self) -> None:
        lo, hi = self.search_range
        if not (self.low <= lo < hi <= self.high) or (self.log and lo <= 0):
            raise ValueError(f"FreeParameter {self.name}: search {self.search} outside [{self.low}, {self.high}]")

    @property
    def search_range(self) -> tuple[float, float]:
        return self.search if self.search is not None else (self.low, self.high)

    def check(self, value: Any, where: str) -> float:
        """``value`` as a float in the valid range, else a :class:`DataError` naming ``where`` and the parameter."""
        try:
            v = float(value)
        except (TypeError, ValueError) as exc:
            raise DataError(f"{where}: {self.name}: expected a number, got {value!r}") from exc
        if not (math.isfinite(v) and self.low <= v <= self.high):
            raise DataError(f"{where}: {self.name} = {value!r}: expected a finite value in "
                            f"[{self.low:g}, {self.high:g}]")
        return v

    def factor(self, value: float, reference: float) -> float:
        """How much the log-likelihood's state-dependent part at ``value`` exceeds the one at ``reference``."""
        if self.rescale_power is None:
            raise ValueError(f"{self.name} does not only rescale the log-likelihood")
        return (value / reference) ** self.rescale_power


def discovered_parameters(model: Any) -> tuple[FreeParameter, ...]:
    """``temperature`` / ``scale`` constructor arguments kept as positive attributes (any model that declares nothing)."""
    try:
        params = inspect.signature(type(model)).parameters
    except (TypeError, ValueError):
        return ()
    out = []
    for name in DISCOVERED:
        v = getattr(model, name, None)
        if name in params and isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0:
            out.append(FreeParameter(name, 0.0, math.inf, search=(v / DISCOVERED_SPAN, v * DISCOVERED_SPAN)))
    return tuple(out)


def free_parameters(model: Any) -> tuple[FreeParameter, ...]:
    """The parameters a calibration may fit on ``model``: declared (``FREE_PARAMETERS``) or discovered."""
    own = getattr(model, "free_parameters", None)
    if callable(own):
        return tuple(own())
    declared = getattr(type(model), "FREE_PARAMETERS", None)
    return tuple(declared) if declared is not None else discovered_parameters(model)


def parameter_values(model: Any) -> dict[str, float]:
    """The current value of each free parameter of ``model``."""
    return {p.name: float(getattr(model, p.name)) for p in free_parameters(model)}


def rebuilt(model: Any, values: dict[str, Any]) -> Any:
    """``model`` rebuilt through its constructor with ``values`` for some of its free parameters.

    Raises
    ------
    DataError
        A name that is not a free parameter of the model, a value out of its
        range, or a constructor argument the model does not keep as an attribute.
    """
    what = type(model).__name__
    by_name = {p.name: p for p in free_parameters(model)}
    unknown = sorted(set(values) - set(by_name))
    if unknown:
        raise DataError(f"{what}: no free parameter {', '.join(map(repr, unknown))} "
                        f"(it has {', '.join(by_name) or 'none'})")
    checked = {k: by_name[k].check(v, what) for k, v in values.items()}
    own = getattr(model, "with_parameters", None)
    return own(**checked) if callable(own) else construct_like(model, checked)


def construct_like(model: Any, values: dict[str, Any]) -> Any:
    """``type(model)(...)`` with ``values`` and every other constructor argument read from the attribute of that name."""
    what = type(model).__name__
    kwargs: dict[str, Any] = {}
    for name, p in inspect.signature(type(model)).parameters.items():
        if p.kind in (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD):
            continue
        if name in values:
            kwargs[name] = values[name]
        elif hasattr(model, name):
            kwargs[name] = getattr(model, name)
        else:
            raise DataError(f"{what}: cannot be rebuilt with {sorted(values)}: its constructor argument {name!r} is "
                            "not an attribute of the same name; override with_parameters")
    return type(model)(**kwargs)
