"""Tuned gains written to, and read from, a params file (``params/control.yaml`` layout): the
cascaded law's, and seed 003's (``geometric.*`` of position_controller and rate_loop).

``omni campaign tune`` writes its result as the ``position_controller``, ``attitude_controller``
and ``rate_loop`` sections of a params file, which ``omni sim --params`` (omni_harness.node_params)
and ``omni launch --params`` read; :func:`gains_from_params` reads it back the runner's way.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from omni_allocator.rate import RateGains
from omni_attitude_ctrl.attitude import AttitudeGains
from omni_model.params import ParameterError, as_flat_dict, field_specs, from_mapping
from omni_position_ctrl.position import PositionGains

# node -> (SimConfig field, gains class): the cascaded law's gains
NODES: dict[str, tuple[str, type]] = {
    "position_controller": ("position_gains", PositionGains),
    "attitude_controller": ("attitude_gains", AttitudeGains),
    "rate_loop": ("rate_gains", RateGains),
}
# Seed 003's gains: one GeometricGains, declared by both nodes that run its law, as geometric.*
GEOMETRIC_NODES = ("position_controller", "rate_loop")


def check_cascade(attitude: AttitudeGains, rate: RateGains) -> None:
    """The cascade's time-scale separation against the rate loop actually flown (AttitudeGains checks
    it against Table IV's tau_omega): k_att,p = 2/tau_att + 2/tau_att,i <= 1/tau_omega."""
    k_p = attitude.pi()[0]
    if k_p > 1.0 / rate.tau_omega_s:
        raise ParameterError(f"k_att,p = 2/tau_att_s + 2/tau_att_i_s = {k_p:.4g} 1/s exceeds 1/tau_omega_s = "
                             f"{1.0 / rate.tau_omega_s:.4g} 1/s (tau_omega_s = {rate.tau_omega_s:g} s): the attitude "
                             f"loop must stay slower than the angular-velocity loop it commands")


def gains_from_params(path: str | Path) -> dict[str, Any]:
    """SimConfig fields (``position_gains``, ``attitude_gains``, ``rate_gains``) -> the gains the runner
    flies with ``path`` as its one params file (omni_harness.node_params reads it, as ``omni sim --params``)."""
    from omni_harness import node_params
    from omni_harness.runner import SimConfig

    chosen = node_params.runner_values(node_params.params_file_values([str(path)]), False, f"{path}:")
    config = node_params.with_values(SimConfig(), chosen, as_defaults=False)
    gains = {field: getattr(config, field) for field, _ in NODES.values()}
    check_cascade(gains["attitude_gains"], gains["rate_gains"])
    return gains


def write_gains(path: str | Path, gains: dict[str, Any], header: str = "") -> None:
    """A params file of the gains (``position_gains`` ... -> dataclass), one unit comment a line."""
    lines = [f"# {line}" for line in header.splitlines()] if header else []

    def entries(value: Any, indent: str) -> list[str]:
        specs = field_specs(type(value))
        out = []
        for name, item in as_flat_dict(value).items():
            meta = specs.get(name, {})
            text = str(item).lower() if isinstance(item, bool) else repr(item)
            unit = meta.get("unit") or "-"
            description = str(meta.get("description", "")).split(";")[0]
            out.append(f"{indent}{name}: {text}".ljust(34) + f" # {unit}, {description}")
        return out

    geometric = gains.get("geometric_gains")
    for node in dict.fromkeys([*NODES, *GEOMETRIC_NODES]):
        config_field = NODES[node][0] if node in NODES else None
        value = gains.get(config_field) if config_field else None
        if value is None and (geometric is None or node not in GEOMETRIC_NODES):
            continue
        lines += [f"/**/{node}:", "  ros__parameters:"]
        if value is not None:
            lines += entries(value, "    ")
        if geometric is not None and node in GEOMETRIC_NODES:
            lines += ["    geometric:"] + entries(geometric, "      ")
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def as_mappings(gains: dict[str, Any]) -> dict[str, dict]:
    """The gains as plain mappings (what a Campaign carries to the workers)."""
    return {k: dataclasses.asdict(v) for k, v in gains.items()}


def from_mappings(data: dict[str, dict]) -> dict[str, Any]:
    from omni_model.geometric_law import GeometricGains

    classes = {config_field: cls for config_field, cls in NODES.values()}
    classes["geometric_gains"] = GeometricGains
    return {k: from_mapping(classes[k], v, f"{k}: ") for k, v in data.items()}
