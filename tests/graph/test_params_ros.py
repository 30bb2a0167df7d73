"""Declared ROS parameters from the cores' spec metadata (omni_ros.ros_params) and the msg boundary.

In-process rclpy nodes (fast) for descriptors and refused changes; node processes for the
start-up failures (a bad params file must stop the node with file, key and range).
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from omni_ros import convert  # noqa: E402
from omni_ros.ros_params import NodeParameters  # noqa: E402
from omni_model.params import ParameterError  # noqa: E402
from omni_position_ctrl.position import PositionGains  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
TABLE_IV_TAU_POS_S = 0.325


@pytest.fixture
def node_factory():
    made = []

    def make(params_file: str | None = None, name: str = "position_controller"):
        context = Context()
        args = ["test"] + (["--ros-args", "--params-file", params_file] if params_file else [])
        rclpy.init(args=args, context=context, domain_id=99)
        node = Node(name, context=context)
        made.append((node, context))
        return node

    yield make
    for node, context in made:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_descriptor_has_description_unit_and_range(node_factory):
    node = node_factory()
    params = NodeParameters(node)
    gains = params.declare("gains", PositionGains)
    assert gains.tau_pos_s == TABLE_IV_TAU_POS_S
    d = node.describe_parameter("tau_pos_s")
    assert "tau_pos" in d.description and "[s]" in d.description
    # The floor is 5 periods of the 50 Hz loop that runs the law (no shorter time constant is stable).
    assert d.floating_point_range[0].from_value == 0.1 and d.floating_point_range[0].to_value == 100.0
    assert "[0.1, 100] s" in d.additional_constraints


def test_refused_change_names_value_and_range_and_keeps_the_old_value(node_factory):
    node = node_factory()
    params = NodeParameters(node)
    seen = []
    params.declare("gains", PositionGains, on_change=seen.append)
    # Below the floor: refused (by rclpy's descriptor range already), naming the value and the range.
    result = node.set_parameters([Parameter("tau_pos_s", value=0.0)])[0]
    assert not result.successful
    assert "tau_pos_s" in result.reason and "0.0" in result.reason and "0.1" in result.reason
    assert node.get_parameter("tau_pos_s").value == TABLE_IV_TAU_POS_S
    assert params.value("gains").tau_pos_s == TABLE_IV_TAU_POS_S and not seen
    negative = node.set_parameters([Parameter("tau_pos_s", value=-0.1)])[0]
    assert not negative.successful and "-0.1" in negative.reason
    wrong_type = node.set_parameters([Parameter("tau_pos_s", value="fast")])[0]
    assert not wrong_type.successful
    ok = node.set_parameters([Parameter("tau_pos_s", value=0.5)])[0]
    assert ok.successful
    assert seen and seen[-1].tau_pos_s == 0.5 and params.value("gains").tau_pos_s == 0.5


def test_vehicle_parameters_are_read_only(node_factory):
    node = node_factory()
    vehicle = NodeParameters(node).declare_vehicle()
    assert vehicle.mass_kg == pytest.approx(0.892)  # Table I
    result = node.set_parameters([Parameter("vehicle.body.mass_kg", value=2.0)])[0]
    assert not result.successful and node.get_parameter("vehicle.body.mass_kg").value == pytest.approx(0.892)


def test_an_integer_in_a_params_file_is_taken_for_a_double(node_factory, tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**/position_controller:\n  ros__parameters:\n    tau_pos_s: 1\n")
    node = node_factory(str(f))
    gains = NodeParameters(node).declare("gains", PositionGains)
    assert gains.tau_pos_s == 1.0 and isinstance(node.get_parameter("tau_pos_s").value, float)


def test_bad_value_in_a_params_file_raises_with_key_and_range(node_factory, tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**/position_controller:\n  ros__parameters:\n    tau_pos_s: -1.0\n")
    node = node_factory(str(f))
    with pytest.raises(ParameterError, match=r"tau_pos_s = -1.0 is outside the allowed range \[0.1, 100\] s"):
        NodeParameters(node).declare("gains", PositionGains)


def _run_node(module: str, *ros_args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, "--ros-args", *ros_args], cwd=ROOT, capture_output=True,
                          text=True, timeout=60, env={**__import__("os").environ, "ROS_DOMAIN_ID": "99"})


def test_node_start_fails_on_a_bad_params_file_naming_file_key_and_range(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**/position_controller:\n  ros__parameters:\n    tau_pos_s: -1.0\n")
    r = _run_node("omni_position_ctrl.node", "--params-file", str(bad))
    assert r.returncode == 2, r.stderr
    assert "tau_pos_s = -1.0" in r.stderr and "[0.1, 100] s" in r.stderr and str(bad) in r.stderr
    typo = tmp_path / "typo.yaml"
    typo.write_text("/**/position_controller:\n  ros__parameters:\n    tau_pso_s: 0.3\n")
    r = _run_node("omni_position_ctrl.node", "--params-file", str(typo))
    assert r.returncode == 2 and "unknown parameter tau_pso_s" in r.stderr and "tau_pos_s" in r.stderr, r.stderr
    r = _run_node("omni_position_ctrl.node", "--params-file", str(tmp_path / "missing.yaml"))
    assert r.returncode == 2 and "missing.yaml does not exist" in r.stderr, r.stderr


def test_quaternion_crosses_the_boundary_in_ros_order():
    half = math.pi / 4  # 90 deg about world z: core (w, x, y, z) = (cos 45, 0, 0, sin 45)
    q = np.array([math.cos(half), 0.0, 0.0, math.sin(half)])
    msg = convert.pose_msg(1.25, [1.0, 2.0, 3.0], q)
    o = msg.pose.orientation
    assert (o.x, o.y, o.z, o.w) == pytest.approx((0.0, 0.0, math.sin(half), math.cos(half)))
    t, p, q_back = convert.pose_from_msg(msg)
    assert t == 1.25 and np.allclose(p, [1, 2, 3]) and np.allclose(q_back, q)
    assert convert.time_ns(msg.header.stamp) == 1_250_000_000


def test_non_finite_messages_are_refused_at_the_boundary():
    msg = convert.pose_msg(0.0, [0.0, float("nan"), 0.0], [1.0, 0.0, 0.0, 0.0])
    assert convert.pose_from_msg(msg) is None
    zero = convert.pose_msg(0.0, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    zero.pose.orientation.w = 0.0
    assert convert.pose_from_msg(zero) is None
    assert convert.vector3_from_msg(convert.vector3_msg(0.0, [0.0, float("inf"), 0.0])) is None
    cmd = convert.imu_msg(0.0, [float("nan"), 0.0, 0.0])
    assert convert.omega_from_imu(cmd) is None


def test_rate_loop_drops_non_finite_commands_and_holds_when_they_stop():
    """In-process rate_loop node, callbacks fed directly (lockstep): a NaN thrust never reaches a rotor."""
    from omni_allocator.node import RateLoopNode

    rclpy.init(args=["test", "--ros-args", "-p", "time_mode:=lockstep", "-p", "use_sim_time:=true",
               "-p", "command_timeout_s:=0.25"],
               domain_id=99)
    node = RateLoopNode()
    try:
        n = node.vehicle.rotor_count
        node._on_imu(convert.imu_msg(0.0, [0.0, 0.0, 0.0]))
        node._on_rotor_state(convert.rotor_state_msg(0.0, [600.0] * n, [1.7] * n, [False] * n))
        assert node._last_tick_ns is None  # waits for the offboard command due at t = 0
        node._on_command(convert.vector3_msg(0.0, [0.0, float("nan"), 8.75]), "thrust")
        node._on_command(convert.vector3_msg(0.0, [0.0, 0.0, 0.0]), "omega")
        assert node._last_tick_ns == 0 and node.inputs.total == 1
        assert node.onboard.status.rejected_inputs >= 1 and "thrust" in node.onboard.status.reason
        speeds = np.array(node._last_msgs[0][1].speed_cmd_rad_s)
        assert speeds.shape == (n,) and np.all(np.isfinite(speeds))
        assert not node.onboard.status.safe_hold
        # No command for longer than command_timeout_s: the loop holds and says so.
        node._tick(int(0.3e9), np.zeros(3), np.full(n, 600.0))
        assert node.onboard.status.safe_hold and "command_timeout_s" in node.onboard.status.reason
        assert np.all(np.isfinite(node._last_msgs[0][1].speed_cmd_rad_s))
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
