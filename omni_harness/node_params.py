"""The graph's node parameters applied to the ROS-free runner: one params file for both.

``omni launch|fly`` hand params files and ``-p NODE.PARAM=VALUE`` to the nodes; ``omni sim``
takes the same and maps each value onto the core dataclass the runner builds from it, by the
same names the nodes declare (their ``parameter_layout()``):

    position_controller  tau_pos_s ...   -> SimConfig.position_gains   (PositionGains)
                         geometric.*     -> SimConfig.geometric_gains  (GeometricGains)
    attitude_controller  tau_att_s ...   -> SimConfig.attitude_gains   (AttitudeGains)
    rate_loop            tau_omega_s ... -> SimConfig.rate_gains       (RateGains)
                         command_timeout_s ... -> SimConfig.rate_loop_params (RateLoopParams)
                         allocator.epsilon, .hysteresis_s, .power_constraint -> SimConfig.allocator_*
                         geometric.*     -> SimConfig.geometric_gains
    plant                plant.*         -> SimConfig.plant_overrides  (PlantParams)

The runner's layers, lowest first: the dataclass defaults (the values of params/control.yaml and
sim.yaml), the vehicle file's own node sections (its per-vehicle defaults, ``/**/plant`` in
params/hexarotor_lee.yaml), the ``--params`` files in order, the ``-p`` overrides.  What only a
ROS node has (input guards, deadlines, QoS, the mocap bridge, the trajectory node's timing) is
left out of a file without a word -- a params file is shared with the graph -- but refused as a
``-p`` override of ``omni sim``, which would otherwise change nothing.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from omni_allocator.allocation import AllocatorParams
from omni_model.geometric_law import GeometricGains
from omni_allocator.rate import RateGains, RateLoopParams
from omni_attitude_ctrl.attitude import AttitudeGains
from omni_model.params import ParameterError, check_value, of_declared_kind
from omni_model.params_yaml import load_document, node_specific_values, node_values
from omni_position_ctrl.position import PositionGains
from omni_sim.plant import PlantParams

# node -> [(parameter prefix, dataclass, SimConfig field)], as the nodes declare them.
RUNNER_GROUPS: dict[str, list[tuple[str, type, str]]] = {
    "position_controller": [("geometric.", GeometricGains, "geometric_gains"), ("", PositionGains, "position_gains")],
    "attitude_controller": [("", AttitudeGains, "attitude_gains")],
    "rate_loop": [("geometric.", GeometricGains, "geometric_gains"), ("allocator.", AllocatorParams, "allocator"),
                  ("", RateGains, "rate_gains"), ("", RateLoopParams, "rate_loop_params")],
    "plant": [("plant.", PlantParams, "plant_overrides")],
}
# The allocator fields the runner takes (SimConfig.allocator_<name>); the efficacies come from the
# profile, and saturation stays the paper's.
RUNNER_ALLOCATOR_FIELDS = ("epsilon", "hysteresis_s", "power_constraint")


def _field_of(node: str, name: str) -> tuple[type, str, dataclasses.Field] | None:
    for prefix, cls, target in RUNNER_GROUPS.get(node, []):
        if not name.startswith(prefix):
            continue
        short = name[len(prefix):]
        for f in dataclasses.fields(cls):
            if f.name == short and f.metadata:
                if cls is AllocatorParams and short not in RUNNER_ALLOCATOR_FIELDS:
                    return None
                return cls, target, f
    return None


def runner_values(values: dict[str, dict[str, Any]], strict: bool, where: str) -> dict[str, dict[str, Any]]:
    """{SimConfig field: {dataclass field: value}} of per-node flat ``values``, checked by type and range.

    ``strict``: a name the runner does not use is an error (a ``-p`` override), else it is skipped.
    """
    out: dict[str, dict[str, Any]] = {}
    for node, flat in values.items():
        for name, value in flat.items():
            if name.startswith("vehicle."):
                if strict:
                    raise ValueError(f"{where} {node}.{name}: the vehicle comes from --vehicle FILE in omni sim")
                continue
            found = _field_of(node, name)
            if found is None:
                if strict:
                    used = sorted(f"{node}.{p}{f.name}" for p, cls, _ in RUNNER_GROUPS.get(node, [])
                                  for f in dataclasses.fields(cls) if f.metadata
                                  and (cls is not AllocatorParams or f.name in RUNNER_ALLOCATOR_FIELDS))
                    hint = (f"; omni sim uses {', '.join(used)}" if used else
                            f"; omni sim (the ROS-free runner) has no {node} node parameters")
                    raise ValueError(f"{where} {node}.{name}={value!r}: not a parameter omni sim flies with{hint}")
                continue
            cls, target, f = found
            try:
                checked = of_declared_kind(f"{node}.{name}", value, str(f.type))
                check_value(f"{node}.{name}", checked, f.metadata)
            except ParameterError as error:
                raise ValueError(f"{where} {error}") from None
            out.setdefault(target, {})[f.name] = checked
    return out


def params_file_values(paths: list[str | Path]) -> dict[str, dict[str, Any]]:
    """{node: flat values} the runner's nodes get from ``paths`` (later files winning)."""
    documents = [(p, load_document(p)) for p in paths]
    return {node: node_values(documents, node) for node in RUNNER_GROUPS}


def vehicle_defaults(vehicle_path: str | Path) -> dict[str, dict[str, Any]]:
    """{node: flat values} of a vehicle file's sections for single nodes (its per-vehicle defaults)."""
    document = load_document(vehicle_path, "vehicle file")
    return {node: node_specific_values(document, node, vehicle_path) for node in RUNNER_GROUPS}


def _default_of(cls: type, name: str) -> Any:
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def with_values(config: Any, chosen: dict[str, dict[str, Any]], as_defaults: bool) -> Any:
    """``config`` (a SimConfig) with ``chosen`` ({SimConfig field: {name: value}}) applied.

    ``as_defaults`` (a vehicle file's own values): only where the config leaves a field at its
    class default (an unset SimConfig.geometric_gains counts as GeometricGains()), so that values
    given explicitly win.  Else the values win.  ParameterError if a group fails its checks.
    """
    from omni_harness.runner import SimConfig

    changes: dict[str, Any] = {}
    for target, fields in chosen.items():
        if target == "plant_overrides":
            given = config.plant_overrides
            changes[target] = {**fields, **given} if as_defaults else {**given, **fields}
            continue
        if target == "allocator":
            for name, value in fields.items():
                key = f"allocator_{name}"
                if not as_defaults or getattr(config, key) == _default_of(SimConfig, key):
                    changes[key] = value
            continue
        current = getattr(config, target)
        if current is None:  # geometric_gains: None = the defaults
            current = GeometricGains()
        cls = type(current)
        if as_defaults:
            fields = {k: v for k, v in fields.items() if getattr(current, k) == _default_of(cls, k)}
        changes[target] = dataclasses.replace(current, **fields)
    return dataclasses.replace(config, **changes)
