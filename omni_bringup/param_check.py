"""Check a ``-p NODE.PARAM=VALUE`` override against what the node declares, before anything starts.

A node refuses a value of the wrong type at start-up, but rcl then keeps the params file's value
and the flight goes on without the override: ``-p position_controller.tau_pos_s=abc`` flew on
0.325 s.  So ``omni launch|fly`` check each override here first, from the same parameter
dataclasses (``parameter_layout()`` of each node module) the nodes declare from, and refuse
with one line naming the value, the type and the allowed range.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

from omni_model.params import ParameterError, of_declared_kind, check_value, range_text


def declared_fields(node_module: str) -> tuple[dict[str, dataclasses.Field], set[str]]:
    """{name: dataclass field} of a node module's parameter_layout(), and its other (choice) names."""
    layout, extra = importlib.import_module(node_module).parameter_layout()
    fields = {prefix + f.name: f for prefix, cls in layout for f in dataclasses.fields(cls) if f.metadata}
    return fields, set(extra)


def check_override(node: str, node_module: str, name: str, value: Any) -> Any:
    """``value`` as the declared parameter ``name`` of ``node`` takes it, or ValueError naming it."""
    if name.startswith("vehicle."):
        return value  # the vehicle's parameters are validated as one Vehicle at the node's start
    fields, extra = declared_fields(node_module)
    where = f"-p {node}.{name}={value!r}"
    if name in extra:
        if not isinstance(value, str):
            raise ValueError(f"{where}: {name} takes a name (string), got {type(value).__name__}")
        return value
    if name not in fields:
        close = sorted(n for n in fields if n.split(".")[-1] == name.split(".")[-1] or name in n)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ValueError(f"{where}: {node} has no parameter {name!r}{hint}")
    field = fields[name]
    try:
        checked = of_declared_kind(name, value, str(field.type))
        check_value(name, checked, field.metadata)
    except ParameterError as error:
        raise ValueError(f"{where}: {error}; {name} is a {field.type} in {range_text(field.metadata)}") from None
    return list(checked) if isinstance(checked, tuple) else checked
