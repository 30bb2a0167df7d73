"""ROS parameters declared from the cores' parameter dataclasses (STYLE items 5-6).

A parameter set is declared once, in the core, as a frozen dataclass whose fields carry
:func:`omni_model.params.spec` metadata (description, unit, range).  :class:`NodeParameters`
turns every field into a declared ROS parameter with a ``ParameterDescriptor`` (description
with the unit, ``FloatingPointRange``/``IntegerRange``), builds the dataclass from the values
the params files gave, and validates every later change by constructing the new frozen
dataclass: a refused change returns ``SetParametersResult(successful=False, reason=...)``
naming the value and the allowed range, and the node keeps the old value.

Only declared parameters exist.  Because ``/**:`` sections of a params file reach every node,
a key that no node of the graph declares is a typo and fails the start
(:func:`graph_parameter_names`), instead of being silently ignored.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any, Callable, Mapping

from omni_model.params import ParameterError, as_flat_dict, range_text

INT64_MIN = -(2**63)
INT64_MAX = 2**63 - 1

# Parameters rclpy itself declares, and overrides that are not ours to check.
BUILTIN_PARAMETERS = ("use_sim_time", "start_type_description_service")
BUILTIN_PREFIXES = ("qos_overrides.",)


def _kind(cls: type, field: dataclasses.Field) -> str:
    """'double' | 'integer' | 'bool' | 'string' | 'double_array' | 'integer_array' | 'bool_array' | 'string_array'."""
    try:
        hint = typing.get_type_hints(cls).get(field.name, field.type)
    except Exception:  # noqa: BLE001 -- unresolved forward references: fall back to the text
        hint = field.type
    text = hint if isinstance(hint, str) else repr(hint)
    text = text.replace("typing.", "")
    if text.startswith(("tuple", "Tuple", "list", "List", "Sequence")):
        inner = text[text.find("[") + 1:] if "[" in text else "float"
        for name, kind in (("bool", "bool_array"), ("int", "integer_array"), ("str", "string_array")):
            if inner.startswith(name):
                return kind
        return "double_array"
    if hint is bool or text in ("bool", "<class 'bool'>"):
        return "bool"
    if hint is int or text in ("int", "<class 'int'>"):
        return "integer"
    if hint is str or text in ("str", "<class 'str'>"):
        return "string"
    return "double"


def _coerce(name: str, value: Any, kind: str) -> Any:
    """A params-file / service value converted to the field's type, or ParameterError."""
    def bad() -> ParameterError:
        return ParameterError(f"{name} = {value!r} has the wrong type ({type(value).__name__}); expected {kind}")

    if kind == "double":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad()
        return float(value)
    if kind == "integer":
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad()
        return int(value)
    if kind == "bool":
        if not isinstance(value, bool):
            raise bad()
        return value
    if kind == "string":
        if not isinstance(value, str):
            raise bad()
        return value
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise bad()
    items = list(value)
    element = kind.split("_")[0]
    return tuple(_coerce(f"{name}[{i}]", v, element) for i, v in enumerate(items))


def _parameter_type(kind: str) -> Any:
    from rclpy.parameter import Parameter

    return {
        "double": Parameter.Type.DOUBLE,
        "integer": Parameter.Type.INTEGER,
        "bool": Parameter.Type.BOOL,
        "string": Parameter.Type.STRING,
        "double_array": Parameter.Type.DOUBLE_ARRAY,
        "integer_array": Parameter.Type.INTEGER_ARRAY,
        "bool_array": Parameter.Type.BOOL_ARRAY,
        "string_array": Parameter.Type.STRING_ARRAY,
    }[kind]


def descriptor_for(name: str, meta: Mapping[str, Any], kind: str, read_only: bool = False) -> Any:
    """ParameterDescriptor with description (unit included), range and constraints text."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    unit = meta.get("unit") or ""
    description = str(meta.get("description", ""))
    if unit:
        description += f" [{unit}]"
    lo, hi = meta.get("minimum"), meta.get("maximum")
    descriptor = ParameterDescriptor(
        name=name,
        type=_parameter_type(kind).value,
        description=description,
        read_only=read_only,
    )
    if lo is not None or hi is not None:
        descriptor.additional_constraints = f"allowed range {range_text(meta)}"
        if kind == "double":
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(lo) if lo is not None else -math.inf,
                to_value=float(hi) if hi is not None else math.inf,
                step=0.0,
            )]
        elif kind == "integer":
            descriptor.integer_range = [IntegerRange(
                from_value=int(math.ceil(lo)) if lo is not None else INT64_MIN,
                to_value=int(math.floor(hi)) if hi is not None else INT64_MAX,
                step=0,
            )]
    if meta.get("length"):
        descriptor.additional_constraints += f"{'; ' if descriptor.additional_constraints else ''}" \
                                             f"{meta['length']} values"
    return descriptor


@dataclasses.dataclass
class _Group:
    prefix: str
    cls: type
    value: Any
    kinds: dict[str, str]
    on_change: Callable[[Any], None] | None
    build: Callable[[dict[str, Any]], Any]


class NodeParameters:
    """The declared parameters of one node, grouped by parameter dataclass."""

    def __init__(self, node: Any) -> None:
        self.node = node
        self._groups: dict[str, _Group] = {}
        self._owner: dict[str, tuple[str, str]] = {}  # parameter name -> (group key, field name)
        self._extra: dict[str, Callable[[Any], str | None]] = {}
        self._checks: list[tuple[tuple[str, ...], Callable[..., list[str]], frozenset[str]]] = []
        node.add_on_set_parameters_callback(self._on_set)

    # -- declaration --------------------------------------------------------------
    def _overrides(self) -> dict[str, Any]:
        return {name: p.value for name, p in getattr(self.node, "_parameter_overrides", {}).items()}

    def declare(
        self,
        key: str,
        cls: type,
        prefix: str = "",
        defaults: Mapping[str, Any] | Any | None = None,
        on_change: Callable[[Any], None] | None = None,
        read_only: bool = False,
        build: Callable[[dict[str, Any]], Any] | None = None,
    ) -> Any:
        """Declare every spec'd field of ``cls`` as ``prefix + field``; return the built dataclass.

        ``defaults`` (a mapping or an instance) replaces the dataclass defaults; a field with
        neither a default nor a value from a params file fails the start, naming the key.
        ``on_change(new_value)`` is called after a validated change.  ``build(values)`` replaces
        ``cls(**values)`` when the group builds something richer than the dataclass.
        """
        from rclpy.parameter import Parameter

        if dataclasses.is_dataclass(defaults):
            defaults = as_flat_dict(defaults)
        defaults = dict(defaults or {})
        overrides = self._overrides()
        fields = [f for f in dataclasses.fields(cls) if f.metadata]
        kinds: dict[str, str] = {}
        values: dict[str, Any] = {}
        for field in fields:
            name = prefix + field.name
            if name in self._owner:
                raise ParameterError(f"parameter {name} declared twice in node {self.node.get_name()}")
            kind = _kind(cls, field)
            kinds[field.name] = kind
            if name in overrides:
                values[field.name] = _coerce(name, overrides[name], kind)
            elif field.name in defaults:
                values[field.name] = _coerce(name, defaults[field.name], kind)
            elif field.default is not dataclasses.MISSING:
                values[field.name] = _coerce(name, field.default, kind)
            else:
                raise ParameterError(
                    f"missing parameter {name} ({field.metadata.get('description', '')}, "
                    f"allowed range {range_text(field.metadata)}): set it in a params file"
                )
        builder = build or (lambda v: cls(**v))
        try:
            value = builder(dict(values))
        except ParameterError:
            raise
        except (ValueError, ArithmeticError) as error:
            raise ParameterError(str(error)) from None
        for field in fields:
            name = prefix + field.name
            kind = kinds[field.name]
            v = values[field.name]
            if isinstance(v, tuple):
                v = list(v)
            # Replace a YAML int given for a double (1 instead of 1.0) so rclpy's typing accepts it.
            if hasattr(self.node, "_parameter_overrides") and name in self.node._parameter_overrides:
                self.node._parameter_overrides[name] = Parameter(name, _parameter_type(kind), v)
            self.node.declare_parameter(name, Parameter(name, _parameter_type(kind), v).value,
                                        descriptor_for(name, field.metadata, kind, read_only))
            self._owner[name] = (key, field.name)
        self._groups[key] = _Group(prefix, cls, value, kinds, on_change, builder)
        return value

    def declare_vehicle(self) -> Any:
        """The ``vehicle.*`` parameters (params/vehicle.yaml), read-only; returns the Vehicle.

        Defaults are the shipped vehicle file, so a node started without params files flies
        the cubic octorotor.  A vehicle is fixed for the life of a node: changing the mass in
        flight would silently invalidate the allocator's map.
        """
        from rclpy.parameter import Parameter

        from omni_model import default_vehicle_file, load_vehicle
        from omni_model.vehicle import SECTIONS, vehicle_from_parameters

        default = load_vehicle(default_vehicle_file()).to_parameters()
        overrides = self._overrides()
        flat: dict[str, Any] = {}
        for name in ("vehicle.name", "vehicle.geometry"):
            value = overrides.get(name, default[name])
            if not isinstance(value, str):
                raise ParameterError(f"{name} = {value!r} must be a string")
            flat[name] = value
        for section, cls in SECTIONS.items():
            for field in dataclasses.fields(cls):
                if not field.metadata:
                    continue
                name = f"vehicle.{section}.{field.name}"
                kind = _kind(cls, field)
                raw = overrides.get(name, default.get(name, field.default))
                flat[name] = _coerce(name, raw, kind)
        vehicle = vehicle_from_parameters({k: (list(v) if isinstance(v, tuple) else v) for k, v in flat.items()})
        from rcl_interfaces.msg import ParameterDescriptor

        for name in ("vehicle.name", "vehicle.geometry"):
            self.node.declare_parameter(name, flat[name], ParameterDescriptor(
                description="vehicle name" if name.endswith("name") else
                "rotor geometry: built-in name (eq. 11-12) or path to a geometry YAML", read_only=True))
            self._owner[name] = ("vehicle", name)
        for section, cls in SECTIONS.items():
            for field in dataclasses.fields(cls):
                if not field.metadata:
                    continue
                name = f"vehicle.{section}.{field.name}"
                kind = _kind(cls, field)
                v = flat[name]
                v = list(v) if isinstance(v, tuple) else v
                if name in getattr(self.node, "_parameter_overrides", {}):
                    self.node._parameter_overrides[name] = Parameter(name, _parameter_type(kind), v)
                self.node.declare_parameter(name, v, descriptor_for(name, field.metadata, kind, read_only=True))
                self._owner[name] = ("vehicle", name)
        return vehicle

    def declare_choice(self, name: str, default: str, choices: tuple[str, ...], description: str,
                       on_change: Callable[[str], None] | None = None, read_only: bool = False) -> str:
        """A string parameter restricted to ``choices`` (an unknown one lists the valid ones)."""
        from rcl_interfaces.msg import ParameterDescriptor

        overrides = self._overrides()
        value = overrides.get(name, default)
        if value not in choices:
            raise ParameterError(f"{name} = {value!r} is not one of {', '.join(choices)}")
        self.node.declare_parameter(name, value, ParameterDescriptor(
            description=description, additional_constraints=f"one of: {', '.join(choices)}", read_only=read_only))
        self._owner[name] = ("__choice__", name)

        def check(new: Any) -> str | None:
            if new not in choices:
                return f"{name} = {new!r} is not one of {', '.join(choices)}"
            if on_change is not None:
                on_change(new)
            return None

        self._extra[name] = check
        return value

    def value(self, key: str) -> Any:
        return self._groups[key].value

    def names(self) -> list[str]:
        return sorted(self._owner)

    # -- checks ---------------------------------------------------------------------
    def check_unknown_overrides(self) -> None:
        """Fail the start on a params-file key no node of the graph declares (a typo)."""
        known = graph_parameter_names()
        declared = set(self._owner)
        for name in sorted(self._overrides()):
            if name in declared or name in BUILTIN_PARAMETERS or name.startswith(BUILTIN_PREFIXES):
                continue
            if known is not None and name in known:
                continue  # another node's parameter, delivered by a /** section
            mine = sorted(n for n in declared if not n.startswith("vehicle."))
            raise ParameterError(
                f"unknown parameter {name} for node {self.node.get_name()}; "
                f"valid: {', '.join(mine) or '(none besides vehicle.*)'}"
            )

    # -- changes ----------------------------------------------------------------------
    def add_check(self, keys: tuple[str, ...], check: Callable[..., list[str]]) -> None:
        """A condition across groups: ``check(*values)`` (one value per key) returns what it violates.

        For what no single dataclass can see, e.g. the loop period against tau_omega or seed 003's
        eq. 12/21 with the vehicle's mass and inertia.  Each problem reads ``"<condition>: <why>"``.
        A change that breaks a condition the node started with met is refused naming it.  One the
        node started with already broken (seed 003's default gains do not meet eq. 21 on the cube)
        is logged at the start and blocks nothing (so the start values can always be restored).
        """
        problems = check(*(self._groups[k].value for k in keys))
        for problem in problems:
            self.node.get_logger().warning(f"stability condition not met at start: {problem}")
        self._checks.append((keys, check, frozenset(p.split(":")[0] for p in problems)))

    def _on_set(self, parameters: list[Any]) -> Any:
        """Every change is validated whole; any exception while doing so is a refusal, never a crash.

        rclpy calls this from the parameter service: an exception escaping here would end the
        node (a ZeroDivisionError from a gain formula did).  The node keeps its old values.
        """
        from rcl_interfaces.msg import SetParametersResult

        try:
            reason = self._apply(parameters)
        except Exception as error:  # noqa: BLE001 -- a refusal with its reason; the node flies on
            reason = _why(error)
        if reason is None:
            return SetParametersResult(successful=True)
        names = ", ".join(f"{p.name} = {_shown(p.value)}" for p in parameters)
        self.node.get_logger().warning(f"refused {names}: {reason}", throttle_duration_sec=0.2)
        if "keeping the old value" not in reason:
            reason += "; keeping the old value"
        return SetParametersResult(successful=False, reason=reason)

    def _apply(self, parameters: list[Any]) -> str | None:
        """Validate and apply a change; the refusal reason, or None once applied."""
        pending: dict[str, dict[str, Any]] = {}
        extra: list[tuple[str, Any]] = []
        for p in parameters:
            owner = self._owner.get(p.name)
            if owner is None:
                continue  # rclpy's own parameters (use_sim_time)
            key, field = owner
            if key == "vehicle":
                return f"{p.name} is read-only (fixed at start)"
            if key == "__choice__":
                extra.append((p.name, p.value))
                continue
            group = self._groups[key]
            try:
                pending.setdefault(key, {})[field] = _coerce(p.name, p.value, group.kinds[field])
            except ParameterError as error:
                return str(error)
        built: dict[str, Any] = {}
        for key, changes in pending.items():
            group = self._groups[key]
            values = {f.name: getattr(group.value, f.name) for f in dataclasses.fields(group.cls) if f.metadata}
            values.update(changes)
            try:
                built[key] = group.build(values)
            except Exception as error:  # noqa: BLE001 -- e.g. a gain formula dividing by a tiny time constant
                return _why(error)
        for keys, check, at_start in self._checks:
            if not any(k in built for k in keys):
                continue
            # Refused: a condition the node started with met and the change breaks (going back to the
            # start values is always possible).
            broken = [p for p in check(*(built.get(k, self._groups[k].value) for k in keys))
                      if p.split(":")[0] not in at_start]
            if broken:
                return "; ".join(broken)
        for name, value in extra:
            reason = self._extra[name](value)
            if reason:
                return reason
        applied: list[_Group] = []
        for key, value in built.items():
            group = self._groups[key]
            try:
                if group.on_change is not None:
                    group.on_change(value)
            except Exception as error:  # noqa: BLE001 -- undo what was applied, refuse
                for done in reversed(applied + [group]):
                    if done.on_change is not None:
                        try:
                            done.on_change(done.value)     # the value it had, accepted before
                        except Exception:  # noqa: BLE001 -- nothing more to undo with
                            pass
                return _why(error)
            applied.append(group)
        for key, value in built.items():
            group = self._groups[key]
            group.value = value
            self.node.get_logger().info(
                f"parameters changed: {', '.join(group.prefix + n + ' = ' + repr(v) for n, v in pending[key].items())}"
            )
        return None


def _why(error: BaseException) -> str:
    """A refusal's reason: the core's own ValueError text, or the exception's name with its text."""
    if isinstance(error, ValueError):
        return str(error)
    return f"{type(error).__name__}: {error}"


def _shown(value: Any) -> str:
    """A parameter value for a log line: long strings and arrays shortened."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


# -- the graph's parameter names (typo check) -----------------------------------------------
# Each node package registers its node modules' ``parameter_layout`` under this entry-point group
# (pyproject.toml), so the plumbing finds every node's parameters without importing its callers.
LAYOUT_ENTRY_POINTS = "omni_stack.parameter_layouts"
_GRAPH_NAMES: set[str] | None = None


def parameter_names(layout: list[tuple[str, type]]) -> set[str]:
    """Parameter names of a node's layout: [(prefix, dataclass), ...]."""
    return {prefix + f.name for prefix, cls in layout for f in dataclasses.fields(cls) if f.metadata}


def graph_parameter_names() -> set[str] | None:
    """Every parameter any node of the graph declares (each registered ``parameter_layout()``)."""
    global _GRAPH_NAMES
    if _GRAPH_NAMES is not None:
        return _GRAPH_NAMES
    from importlib.metadata import entry_points

    from omni_model.vehicle import SECTIONS

    names: set[str] = {"vehicle.name", "vehicle.geometry"}
    for section, cls in SECTIONS.items():
        names |= {f"vehicle.{section}.{f.name}" for f in dataclasses.fields(cls) if f.metadata}
    registered = entry_points(group=LAYOUT_ENTRY_POINTS)
    if not registered:
        return None  # not installed (a source tree on PYTHONPATH): no typo check across nodes
    for entry in registered:
        try:
            layout = entry.load()()
        except Exception:  # noqa: BLE001 -- a node module that does not import yet: no typo check for it
            return None
        names |= parameter_names(layout[0]) | set(layout[1])
    _GRAPH_NAMES = names
    return names
