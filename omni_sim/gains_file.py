"""The cascaded law's gains read from, and written to, a params file (``params/control.yaml`` layout).

``omni sim --params FILE`` flies with the gains of FILE's ``position_controller``,
``attitude_controller`` and ``rate_loop`` sections (sections keyed as rcl matches them:
``/**``, ``/**/node``, full names); ``omni campaign tune`` writes such a file, which ``omni
launch --params`` gives to the nodes.  Only the gain fields are taken (PositionGains,
AttitudeGains, RateGains); a key that is neither a gain nor a parameter the node declares in the
shipped ``params/control.yaml`` is refused (a typo must not fly the defaults silently).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from omni_allocator.rate import RateGains
from omni_attitude_ctrl.attitude import AttitudeGains
from omni_model.params import ParameterError, as_flat_dict, field_specs, from_mapping
from omni_position_ctrl.position import PositionGains

# node -> (SimConfig field, gains class)
NODES: dict[str, tuple[str, type]] = {
    "position_controller": ("position_gains", PositionGains),
    "attitude_controller": ("attitude_gains", AttitudeGains),
    "rate_loop": ("rate_gains", RateGains),
}


def check_cascade(attitude: AttitudeGains, rate: RateGains) -> None:
    """The cascade's time-scale separation against the rate loop actually flown (AttitudeGains checks
    it against Table IV's tau_omega): k_att,p = 2/tau_att + 2/tau_att,i <= 1/tau_omega."""
    k_p = attitude.pi()[0]
    if k_p > 1.0 / rate.tau_omega_s:
        raise ParameterError(f"k_att,p = 2/tau_att_s + 2/tau_att_i_s = {k_p:.4g} 1/s exceeds 1/tau_omega_s = "
                             f"{1.0 / rate.tau_omega_s:.4g} 1/s (tau_omega_s = {rate.tau_omega_s:g} s): the attitude "
                             f"loop must stay slower than the angular-velocity loop it commands")


def _declared_keys(node: str) -> set[str]:
    from omni_model import params_file
    from omni_model.params_yaml import load_document, node_section

    return set(node_section(load_document(params_file("control.yaml")), node))


def gains_from_params(path: str | Path) -> dict[str, Any]:
    """SimConfig fields (``position_gains``, ...) -> gains, for each node section ``path`` has."""
    from omni_model.params_yaml import load_document, node_key_matches, node_section

    document = load_document(path)
    out: dict[str, Any] = {}
    for node, (config_field, cls) in NODES.items():
        if not any(node_key_matches(key, node) for key in document):
            continue
        section = node_section(document, node, path)
        fields = set(field_specs(cls))
        unknown = sorted(set(section) - fields - _declared_keys(node))
        if unknown:
            raise ParameterError(f"{path}: {node}: unknown parameter(s) {', '.join(unknown)}; gains: "
                                 f"{', '.join(sorted(fields))}")
        out[config_field] = from_mapping(cls, {k: v for k, v in section.items() if k in fields}, f"{path}: {node}: ")
    if not out:
        raise ParameterError(f"{path}: no section for {', '.join(NODES)}")
    check_cascade(out.get("attitude_gains", AttitudeGains()), out.get("rate_gains", RateGains()))
    return out


def write_gains(path: str | Path, gains: dict[str, Any], header: str = "") -> None:
    """A params file of the gains (``position_gains`` ... -> dataclass), one unit comment a line."""
    lines = [f"# {line}" for line in header.splitlines()] if header else []
    for node, (config_field, cls) in NODES.items():
        value = gains.get(config_field)
        if value is None:
            continue
        specs = field_specs(cls)
        lines += [f"/**/{node}:", "  ros__parameters:"]
        for name, item in as_flat_dict(value).items():
            meta = specs.get(name, {})
            text = str(item).lower() if isinstance(item, bool) else repr(item)
            unit = meta.get("unit") or "-"
            description = str(meta.get("description", "")).split(";")[0]
            lines.append(f"    {name}: {text}".ljust(34) + f" # {unit}, {description}")
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def as_mappings(gains: dict[str, Any]) -> dict[str, dict]:
    """The gains as plain mappings (what a Campaign carries to the workers)."""
    return {k: dataclasses.asdict(v) for k, v in gains.items()}


def from_mappings(data: dict[str, dict]) -> dict[str, Any]:
    classes = {config_field: cls for config_field, cls in NODES.values()}
    return {k: from_mapping(classes[k], v, f"{k}: ") for k, v in data.items()}
