"""mocap_bridge node: the real sources' ``mocap.*`` options are declared parameters of the node.

``omni run omni_mocap_bridge mocap_bridge --ros-args -p mocap.port:=...`` must start (the options
of omni_mocap_bridge.clients.SourceOptions, declared before the typo check), a misspelt
``mocap.*`` key must still fail the start naming the valid ones, and an out-of-range port must be
refused with its range.  In-process nodes on a private domain; no network traffic.
"""

from __future__ import annotations

import pytest

rclpy = pytest.importorskip("rclpy")
clients = pytest.importorskip("omni_mocap_bridge.clients")

from omni_mocap_bridge import node as bridge  # noqa: E402
from omni_model.params import ParameterError  # noqa: E402


def _start(*overrides: str):
    """A MocapBridgeNode with ``-p`` overrides on a fresh default context; (node, error)."""
    args = ["test", "--ros-args"]
    for item in overrides:
        args += ["-p", item]
    rclpy.init(args=args, domain_id=98)
    try:
        return bridge.MocapBridgeNode(), None
    except (ParameterError, ValueError) as error:
        rclpy.try_shutdown()
        return None, error


@pytest.fixture
def started():
    made = []

    def start(*overrides: str):
        node, error = _start(*overrides)
        if node is not None:
            made.append(node)
        return node, error

    yield start
    for node in made:
        node.destroy_node()
    if made:
        rclpy.try_shutdown()


def test_layout_lists_the_source_options():
    groups, choices = bridge.parameter_layout()
    assert ("mocap.", clients.SourceOptions) in groups
    assert "source" in choices


def test_mocap_port_and_host_are_accepted_with_the_topic_source(started):
    node, error = started("mocap.port:=4242", "mocap.host:=192.168.1.20", "mocap.body:=omni2")
    assert error is None, error
    assert node.source == "topic"
    assert node.get_parameter("mocap.port").value == 4242
    assert node.get_parameter("mocap.host").value == "192.168.1.20"
    assert node.source_options.port == 4242 and node.source_options.body == "omni2"
    # the descriptor carries the spec metadata like every other parameter
    assert "port" in node.describe_parameter("mocap.port").description


def test_a_misspelt_mocap_key_still_fails_the_start(started):
    node, error = started("mocap.prot:=4242")
    assert node is None
    assert "mocap.prot" in str(error) and "mocap.port" in str(error)


def test_an_out_of_range_port_fails_with_its_range(started):
    node, error = started("mocap.port:=70000")
    assert node is None
    assert "mocap.port" in str(error) and "65535" in str(error)
