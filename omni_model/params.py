"""Typed, frozen parameter sets with units, and their validation.

Every parameter set in the stack is a frozen dataclass whose fields carry a
:func:`spec` in their metadata: a description, a unit and an allowed range.
The same metadata serves three readers: ``__post_init__`` validation here, the
ROS nodes (which turn it into ``ParameterDescriptor`` s, so a parameter is
declared once, in the core), and the documentation.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import numpy as np


class ParameterError(ValueError):
    """A parameter is missing, of the wrong type or outside its allowed range."""


def spec(
    description: str,
    unit: str = "",
    minimum: float | None = None,
    maximum: float | None = None,
    *,
    exclusive_minimum: bool = False,
    default: Any = dataclasses.MISSING,
    length: int | None = None,
) -> Any:
    """A dataclass field with its description, unit and allowed range.

    ``minimum``/``maximum`` bound every element of a vector field; ``length``
    fixes the length of a vector field.
    """
    metadata = {
        "description": description,
        "unit": unit,
        "minimum": minimum,
        "maximum": maximum,
        "exclusive_minimum": exclusive_minimum,
        "length": length,
    }
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=metadata)
    if isinstance(default, (list, tuple, np.ndarray)):
        value = tuple(default)
        return dataclasses.field(default=value, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def range_text(meta: Mapping[str, Any]) -> str:
    """The allowed range of a field as text, e.g. ``(0, inf) s``."""
    lo = meta.get("minimum")
    hi = meta.get("maximum")
    left = "(" if (lo is None or meta.get("exclusive_minimum")) else "["
    lo_text = "-inf" if lo is None else f"{lo:g}"
    hi_text = "inf" if hi is None else f"{hi:g}"
    right = ")" if hi is None else "]"
    unit = meta.get("unit") or ""
    return f"{left}{lo_text}, {hi_text}{right}{(' ' + unit) if unit else ''}"


def check_value(name: str, value: Any, meta: Mapping[str, Any]) -> None:
    """Raise :class:`ParameterError` if ``value`` breaks the field's spec."""
    if isinstance(value, bool):
        return
    if isinstance(value, str):
        return
    values = np.atleast_1d(np.asarray(value, dtype=float)) if _is_numeric(value) else None
    if values is None:
        return
    length = meta.get("length")
    if length is not None and values.size != length:
        raise ParameterError(f"{name}: expected {length} values, got {values.size}")
    lo = meta.get("minimum")
    hi = meta.get("maximum")
    for element in values.ravel():
        if not math.isfinite(element):
            raise ParameterError(f"{name} = {value!r} is not finite; allowed range {range_text(meta)}")
        too_low = lo is not None and (element <= lo if meta.get("exclusive_minimum") else element < lo)
        too_high = hi is not None and element > hi
        if too_low or too_high:
            raise ParameterError(f"{name} = {value!r} is outside the allowed range {range_text(meta)}")


def _is_numeric(value: Any) -> bool:
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


def validate(instance: Any, prefix: str = "") -> None:
    """Validate every field of a dataclass instance against its spec."""
    for field in dataclasses.fields(instance):
        if not field.metadata:
            continue
        check_value(prefix + field.name, getattr(instance, field.name), field.metadata)


def field_specs(cls: type) -> dict[str, Mapping[str, Any]]:
    """Field name -> spec metadata of a parameter dataclass."""
    return {f.name: f.metadata for f in dataclasses.fields(cls) if f.metadata}


def from_mapping(cls: type, values: Mapping[str, Any], where: str = "") -> Any:
    """Build a parameter dataclass from a mapping, naming missing or unknown keys.

    Unknown keys are refused: a typo in a YAML file must not be silently ignored.
    """
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ParameterError(
            f"{where}unknown parameter(s) {', '.join(unknown)}; valid: {', '.join(sorted(names))}"
        )
    missing = [
        f.name
        for f in dataclasses.fields(cls)
        if f.name not in values
        and f.default is dataclasses.MISSING
        and f.default_factory is dataclasses.MISSING  # type: ignore[misc]
    ]
    if missing:
        raise ParameterError(f"{where}missing parameter(s) {', '.join(missing)}")
    types = {f.name: str(f.type) for f in dataclasses.fields(cls)}
    kwargs = {key: of_declared_kind(f"{where}{key}", value, types[key]) for key, value in values.items()}
    try:
        return cls(**kwargs)
    except ParameterError as error:
        raise ParameterError(f"{where}{error}") from None


def of_declared_kind(name: str, value: Any, type_text: str) -> Any:
    """``value`` as the field's declared kind (float, int, bool, str, tuple of floats), or ParameterError.

    A YAML file can hold anything: ``mass_kg: heavy`` or ``f_max_N: [6.25, 7]`` must be refused here,
    naming the key, not fail later inside a law with a TypeError.
    """
    def is_number(v: Any) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    if type_text == "float":
        if not is_number(value):
            raise ParameterError(f"{name} = {value!r} is not a number")
        return float(value)
    if type_text == "int":
        if not isinstance(value, int) or isinstance(value, bool):
            raise ParameterError(f"{name} = {value!r} is not an integer")
        return value
    if type_text == "bool":
        if not isinstance(value, bool):
            raise ParameterError(f"{name} = {value!r} is not true or false")
        return value
    if type_text == "str":
        if not isinstance(value, str):
            raise ParameterError(f"{name} = {value!r} is not a string")
        return value
    if type_text.startswith("tuple[float"):
        if not isinstance(value, (list, tuple)) or not all(is_number(v) for v in value):
            raise ParameterError(f"{name} = {value!r} is not a list of numbers")
        return tuple(float(v) for v in value)
    return tuple(value) if isinstance(value, list) else value


def as_flat_dict(instance: Any) -> dict[str, Any]:
    """A parameter dataclass as ``{name: value}`` with tuples turned into lists."""
    out = {}
    for field in dataclasses.fields(instance):
        value = getattr(instance, field.name)
        out[field.name] = list(value) if isinstance(value, tuple) else value
    return out
