"""The shipped params files apply to a node started alone under a namespace, as ``ros2 run`` does it.

rcl matches a bare section key (``rate_loop:``) only in the root namespace; the files key their
sections ``/**/<node>`` so that ``omni run omni_allocator rate_loop --ros-args -r __ns:=/omni
--params-file params/control.yaml`` applies them.  The values are read back over the node's
parameter service from another process, as ``ros2 param get`` would.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from child_process import interrupt_and_wait
import yaml

from omni_model.params_yaml import load_document, node_key_matches, node_section

REPO = Path(__file__).resolve().parents[2]
PARAMS = REPO / "params"
OMNI = REPO / ".venv" / "bin" / "omni"


def _flatten(prefix: str, mapping: dict) -> dict:
    out = {}
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(f"{name}.", value))
        else:
            out[name] = value
    return out


@pytest.mark.parametrize("name", sorted(p.name for p in PARAMS.glob("*.yaml")))
def test_every_section_of_the_shipped_params_files_applies_in_any_namespace(name):
    for key in load_document(PARAMS / name):
        assert key == "/**" or str(key).startswith("/**/"), f"{name}: section {key!r} applies only in the root namespace"


def test_node_section_merges_what_rcl_would_apply_to_the_node(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump({
        "/**": {"ros__parameters": {"vehicle": {"name": "v", "body": {"mass_kg": 1.0}}}},
        "/**/plant": {"ros__parameters": {"vehicle": {"body": {"mass_kg": 2.0}}, "plant": {"a": 1}}},
        "/**/rate_loop": {"ros__parameters": {"tau_omega_s": 0.05}},
        "/omni/plant": {"ros__parameters": {"plant": {"b": 2}}},
    }))
    section = node_section(load_document(path), "plant", path)
    assert section == {"vehicle": {"name": "v", "body": {"mass_kg": 2.0}}, "plant": {"a": 1, "b": 2}}
    assert node_key_matches("plant", "plant") and not node_key_matches("/**/plant_2", "plant")
    with pytest.raises(ValueError, match="no section for node 'trajectory'"):
        node_section({"/**/plant": {"ros__parameters": {}}}, "trajectory", path)


@pytest.mark.graph
def test_namespaced_omni_run_applies_the_params_file_read_back_over_the_parameter_service(tmp_path):
    from omni_allocator.rate import RateGains
    from omni_bringup.graph import free_domain_id
    from omni_bringup.param_client import ParamClient

    domain = free_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    # The shipped file with one value off its built-in default, so that reading it back proves the
    # file applied (the shipped values are the dataclass defaults, Table IV).
    document = load_document(PARAMS / "control.yaml")
    tau_omega_s = 0.0517
    assert tau_omega_s != RateGains().tau_omega_s
    document["/**/rate_loop"]["ros__parameters"]["tau_omega_s"] = tau_omega_s
    control = tmp_path / "control.yaml"
    control.write_text(yaml.safe_dump(document, sort_keys=False))
    expected = _flatten("", node_section(load_document(control), "rate_loop", control))
    files = [PARAMS / "vehicle.yaml", control]
    command = [str(OMNI), "run", "omni_allocator", "rate_loop", "--ros-args", "-r", "__ns:=/test_ns"]
    for f in files:
        command += ["--params-file", str(f)]
    node = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        with ParamClient(namespace="/test_ns", domain_id=domain, timeout_s=10.0) as client:
            assert client.wait_for_node("rate_loop", timeout_s=60.0), "rate_loop did not come up under /test_ns"
            names = [n for n in expected if n != "law"]  # law is a read-only choice, checked below
            got = client.get("rate_loop", names + ["law"])
    finally:
        output = interrupt_and_wait(node)
    assert node.returncode == 0, output
    for key in names:
        want = expected[key]
        assert (list(got[key]) if isinstance(want, list) else got[key]) == want, key
    assert got["law"] == expected["law"]
    assert got["tau_omega_s"] == tau_omega_s


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
