"""The rate_loop node's input callbacks, in process (lockstep, fed directly, on simulated time).

Lockstep commands are paired by stamp (25 extra cmd/thrust used to shift every later command by one
tick each: RMSE 8.98 m); a dropped gyro sample holds the last good rate for input.gyro_hold_ticks
ticks, then safe hold (a NaN used to become a zero rate: 0.48 m); frame ids are checked.
"""

from __future__ import annotations

import numpy as np
import pytest
import rclpy

from omni_ros import convert, topics

HORIZON_S = 0.039          # the commands' stamps: tick time + prediction horizon
PERIOD_S = topics.OFFBOARD_PERIOD_S
RATE_PERIOD_S = topics.RATE_LOOP_PERIOD_S
GYRO_HOLD_TICKS = 4


@pytest.fixture
def node():
    from omni_allocator.node import RateLoopNode
    from omni_bringup.graph import free_domain_id

    rclpy.init(args=["test", "--ros-args", "-p", "time_mode:=lockstep", "-p", "use_sim_time:=true",
                     "-p", f"input.gyro_hold_ticks:={GYRO_HOLD_TICKS}"], domain_id=free_domain_id())
    n = RateLoopNode()
    try:
        yield n
    finally:
        n.destroy_node()
        rclpy.try_shutdown()


def _sensors(node, t, omega=(0.0, 0.0, 0.0)):
    n = node.vehicle.rotor_count
    node._on_imu(convert.imu_msg(t, list(omega)))
    node._on_rotor_state(convert.rotor_state_msg(t, [600.0] * n, [1.7] * n, [False] * n))


def _command(node, j, thrust, omega=(0.0, 0.0, 0.0), stamp=None):
    s = j * PERIOD_S + HORIZON_S if stamp is None else stamp
    node._on_command(convert.vector3_msg(s, thrust), "thrust")
    node._on_command(convert.vector3_msg(s, list(omega)), "omega")


def test_extra_commands_never_take_a_tick_and_are_counted(node):
    hover = node.vehicle.hover_thrust_N
    _command(node, 0, [0.0, 0.0, hover])
    # 25 extra cmd/thrust (a climb at 30 N) between the real ones: by count they were the next 25 commands.
    for k in range(25):
        node._on_command(convert.vector3_msg(HORIZON_S + 0.0005 * (k + 1), [0.0, 0.0, 30.0]), "thrust")
    for j in range(1, 6):
        _command(node, j, [0.0, 0.0, hover + 0.01 * j])
    assert [p[0] for p in node._pairer.paired] == [convert.stamp_ns(j * PERIOD_S + HORIZON_S) for j in range(6)]
    assert all(p[1][2] < 10.0 for p in node._pairer.paired)
    assert node.inputs.total == 25 and node.onboard.status.rejected_inputs == 25
    assert "unpaired" in node.onboard.status.reason
    # The ticks apply the real commands in order: at 0.1 s the command of offboard tick 5 acts.
    steps = int(round(0.1 / RATE_PERIOD_S))
    for k in range(steps + 1):
        _sensors(node, k * RATE_PERIOD_S)
    assert node._last_tick_ns == convert.stamp_ns(steps * RATE_PERIOD_S)
    assert node.onboard._thrust_cmd[2] == pytest.approx(hover + 0.05)


def test_a_dropped_gyro_sample_holds_the_last_rate_then_safe_hold(node):
    _command(node, 0, [0.0, 0.0, node.vehicle.hover_thrust_N])
    good = (0.05, -0.02, 0.01)
    _sensors(node, 0.0, good)
    k = 1
    for _ in range(GYRO_HOLD_TICKS):
        _sensors(node, k * RATE_PERIOD_S, (float("nan"), 0.0, 0.0))
        k += 1
        assert not node.onboard.status.safe_hold
        assert np.allclose(node._gyro.last_good, good)
    _sensors(node, k * RATE_PERIOD_S, (float("inf"), 0.0, 0.0))
    assert node.onboard.status.safe_hold and node.onboard.status.reason.startswith("imu:")
    assert np.all(np.isfinite(node._last_msgs[0][1].speed_cmd_rad_s))
    _sensors(node, (k + 1) * RATE_PERIOD_S, good)
    assert not node.onboard.status.safe_hold
    assert node.inputs.total == GYRO_HOLD_TICKS + 1


def test_wrong_frame_and_future_stamps_are_dropped_with_their_reason(node):
    _command(node, 0, [0.0, 0.0, node.vehicle.hover_thrust_N])
    _sensors(node, 0.0)
    msg = convert.vector3_msg(PERIOD_S + HORIZON_S, [0.0, 0.0, 30.0], frame="world")
    node._on_command(msg, "thrust")
    assert node.inputs.counter.by_reason == {"cmd/thrust: frame_id 'world', expected 'base_link'": 1}
    imu = convert.imu_msg(0.002, [0.0, 0.0, 0.0])
    imu.header.frame_id = "imu_link"
    node._on_imu(imu)
    assert node.inputs.total == 2 and "imu: frame_id 'imu_link'" in node.inputs.counter.summary()


def test_an_implausible_rotor_speed_is_rejected_and_never_reaches_the_loop(node):
    """1e30 rad/s on rotor/state (finite, so past the non-finite check) drove eq. 68's gyroscopic term
    (31 cm in the fuzzer's hover); beyond input.max_rotor_speed_ratio x the speed at f_max it is
    refused by name and the tick runs on no measured speeds rather than on it."""
    n = node.vehicle.rotor_count
    _command(node, 0, [0.0, 0.0, node.vehicle.hover_thrust_N])
    _sensors(node, 0.0)
    at_f_max = float(node.vehicle.thrust_to_speed(np.array([node.vehicle.rotor.f_max_N]))[0])
    node._on_imu(convert.imu_msg(RATE_PERIOD_S, [0.0, 0.0, 0.0]))
    node._on_rotor_state(convert.rotor_state_msg(RATE_PERIOD_S, [600.0] * (n - 1) + [1e30], [1.7] * n,
                                                 [False] * n))
    (reason,) = node.inputs.counter.by_reason
    assert reason.startswith("rotor/state: speed 1e+30 rad/s beyond") and f"{2 * at_f_max:.4g}" in reason
    # A fast but possible speed (the battery limit, 1.16 x the speed at f_max) is taken.
    node._on_imu(convert.imu_msg(2 * RATE_PERIOD_S, [0.0, 0.0, 0.0]))
    node._on_rotor_state(convert.rotor_state_msg(2 * RATE_PERIOD_S, [1.16 * at_f_max] * n, [1.7] * n, [False] * n))
    assert node.inputs.total == 1
    result = node.onboard.last_result
    assert result is not None and np.all(np.isfinite(result.rotor_speed))
    assert np.max(np.abs(result.rotor_speed)) <= 1.2 * at_f_max


def test_rejected_inputs_are_reported_on_diagnostics_by_reason(node):
    """The counts a node logs (throttled) are also its /diagnostics status: OK with none, WARN after,
    one key per stream and reason."""
    from diagnostic_msgs.msg import DiagnosticStatus

    status = node.inputs.diagnostics.status()
    assert status.level == DiagnosticStatus.OK and status.name.endswith("rate_loop: inputs")
    _command(node, 0, [0.0, 0.0, node.vehicle.hover_thrust_N])
    node._on_command(convert.vector3_msg(PERIOD_S + HORIZON_S, [0.0, 0.0, 30.0], frame="world"), "thrust")
    node._on_command(convert.vector3_msg(2 * PERIOD_S + HORIZON_S, [0.0, 0.0, 30.0], frame="world"), "thrust")
    status = node.inputs.diagnostics.status()
    values = {kv.key: kv.value for kv in status.values}
    assert status.level == DiagnosticStatus.WARN and status.message == "2 inputs rejected"
    assert values == {"rejected_total": "2", "cmd/thrust: frame_id 'world', expected 'base_link'": "2"}
