"""omni_model.input_guard: the ROS-free input hygiene every node's callbacks go through.

Each test is one of the hostile inputs measured on the live graph, reduced to the core that now
refuses it: a future stamp that blocked a stream, /clock overflow, commands paired by count, a
staleness clock refreshed by another input, implausible positions, a dropped gyro sample read
as a zero rate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from omni_allocator.allocation import AllocatorParams, ControlAllocator
from omni_allocator.rate import OnboardRateLoop, RateLoopParams
from omni_model.input_guard import (ClockGate, CommandPairer, GyroHold, InputGuardParams, InputWatchdog,
                                    PlausibilityGate, RejectionCounter, StampGate)
from omni_model import load_vehicle, params_file
from omni_model.params import ParameterError

NS = 1_000_000_000
IMU_PERIOD_NS = 2_000_000        # 500 Hz
OFFBOARD_PERIOD_NS = 20_000_000  # 50 Hz
HORIZON_NS = 39_000_000          # the commands' stamps: tick time + prediction horizon


def _vehicle():
    return load_vehicle(params_file("vehicle.yaml"))


def _stream(gate, stamps, now_of=lambda s: s):
    """Offer ``stamps`` in order; returns the stamps accepted (in the order handed back)."""
    out = []
    for s in stamps:
        out += [a for a, _ in gate.offer(s, s, now_of(s))]
    return out


# -- StampGate ---------------------------------------------------------------------------------------
def test_a_future_stamp_beyond_the_bound_is_dropped_and_the_stream_goes_on():
    gate = StampGate(max_future_s=0.25, max_age_s=1.0)
    real = [i * IMU_PERIOD_NS for i in range(1, 50)]
    accepted = []
    for k, s in enumerate(real):
        if k == 10:  # one message stamped 5 s ahead (the realtime imu that blocked the loop for >= 4.5 s)
            assert gate.offer(s + 5 * NS, None, s) == []
            assert "ahead of the clock" in gate.last_reason
        accepted += [a for a, _ in gate.offer(s, s, s)]
    assert accepted == real


def test_an_outlier_within_the_bound_blocks_the_stream_for_one_message_only():
    """A stamp 0.2 s ahead (inside max_future_s) is accepted; the next real sample is older and held,
    the one after that shows the outlier was the odd one: both are handed back, newest last."""
    gate = StampGate(max_future_s=0.25, resync_count=2)
    for s in (1, 2, 3):
        assert gate.offer(s * IMU_PERIOD_NS, None, s * IMU_PERIOD_NS)
    outlier = 3 * IMU_PERIOD_NS + int(0.2 * NS)
    assert gate.offer(outlier, None, 3 * IMU_PERIOD_NS)
    assert gate.offer(4 * IMU_PERIOD_NS, 4, 4 * IMU_PERIOD_NS) == []
    assert gate.last_reason.startswith("out of order")
    back = gate.offer(5 * IMU_PERIOD_NS, 5, 5 * IMU_PERIOD_NS)
    assert gate.resynced and [s for s, _ in back] == [4 * IMU_PERIOD_NS, 5 * IMU_PERIOD_NS]
    assert gate.last_ns == 5 * IMU_PERIOD_NS
    assert gate.offer(6 * IMU_PERIOD_NS, 6, 6 * IMU_PERIOD_NS)  # and on in order


def test_one_old_message_does_not_move_the_stream_back():
    gate = StampGate(max_future_s=0.25, resync_count=2)
    stamps = [i * IMU_PERIOD_NS for i in range(10, 20)]
    accepted = []
    for k, s in enumerate(stamps):
        accepted += [a for a, _ in gate.offer(s, s, s)]
        if k == 4:
            assert gate.offer(IMU_PERIOD_NS, None, s) == []  # a replayed old sample
    assert accepted == stamps and gate.resyncs == 0


def test_duplicates_and_stale_stamps_are_dropped_with_their_reason():
    gate = StampGate(max_future_s=0.25, max_age_s=1.0)
    assert gate.offer(2 * NS, None, 2 * NS)
    assert gate.offer(2 * NS, None, 2 * NS) == [] and gate.last_reason == "duplicate stamp"
    assert gate.offer(int(0.5 * NS), None, 2 * NS) == [] and "old" in gate.last_reason


def test_clock_checks_wait_for_the_first_clock_reading():
    """Simulated time before the first /clock reads 0: only the order is checked."""
    gate = StampGate(max_future_s=0.25, max_age_s=1.0)
    assert gate.offer(10 * NS, None, 0)


# -- ClockGate -----------------------------------------------------------------------------------------
def test_clock_overflow_backwards_and_jumps_are_refused_and_the_clock_goes_on():
    gate = ClockGate(max_jump_s=1.0)
    assert gate.offer(0, 0) == 0
    assert gate.offer(0, 10_000_000) == 10_000_000
    assert gate.offer(-2147483648, 0) is None and "overflow" in gate.last_reason  # sec beyond int32, wrapped
    assert gate.offer(0, 2_000_000_000) is None and "overflow" in gate.last_reason
    assert gate.offer(1000, 0) is None and "forward" in gate.last_reason
    assert gate.offer(0, 5_000_000) is None and "backwards" in gate.last_reason
    assert gate.offer(0, 20_000_000) == 20_000_000
    assert gate.refused == 4


def test_a_clock_that_really_restarted_is_followed_after_a_consistent_run():
    gate = ClockGate(max_jump_s=1.0, resync_count=10)
    for k in range(100):
        gate.offer(50, k * 10_000_000)
    accepted = [gate.offer(0, k * 10_000_000) for k in range(12)]
    assert accepted[:9] == [None] * 9 and accepted[9] == 90_000_000 and accepted[11] == 110_000_000


# -- CommandPairer ------------------------------------------------------------------------------------
def _command_stamps(n):
    return [j * OFFBOARD_PERIOD_NS + HORIZON_NS for j in range(n)]


def test_commands_are_paired_by_stamp_whatever_the_interleaving():
    stamps = _command_stamps(20)
    a, b = CommandPairer(), CommandPairer()
    for s in stamps:
        a.add("thrust", s, ("f", s))
        a.add("omega", s, ("w", s))
    for s in stamps:  # every thrust first, then every rate
        b.add("thrust", s, ("f", s))
    for s in stamps:
        b.add("omega", s, ("w", s))
    assert a.paired == b.paired and [p[0] for p in a.paired] == stamps
    assert all(f == ("f", s) and w == ("w", s) for s, f, w in a.paired)


def test_extra_commands_are_dropped_not_counted_as_ticks():
    """25 extra cmd/thrust messages (RMSE 8.98 m when the loop paired by count): none becomes a tick."""
    stamps = _command_stamps(40)
    pairer = CommandPairer()
    dropped = []
    for k, s in enumerate(stamps):
        pairer.add("thrust", s, "real")
        if k < 25:
            off_grid = s + 7_000_000
            why = pairer.add("thrust", off_grid, "extra")
            assert why is None  # held until the rate stream shows it has no partner
            dup = pairer.add("thrust", s, "duplicate")
            assert dup == "duplicate stamp"
            dropped.append(dup)
        pairer.add("omega", s, "real")
        dropped += pairer.take_dropped()
    assert [p[0] for p in pairer.paired] == stamps
    assert all(f == "real" for _, f, _ in pairer.paired)
    assert sum("unpaired" in d for d in dropped) == 25 and len(dropped) == 50


def test_a_command_for_a_stamp_already_decided_is_late():
    pairer = CommandPairer()
    for s in _command_stamps(3):
        pairer.add("thrust", s, 1)
        pairer.add("omega", s, 2)
    assert "late" in pairer.add("thrust", _command_stamps(1)[0], 3)
    assert len(pairer.paired) == 3


# -- InputWatchdog ---------------------------------------------------------------------------------------
def test_each_input_has_its_own_staleness_clock():
    dog = InputWatchdog({"cmd/thrust": 0.25, "cmd/angular_velocity": 0.25})
    dog.feed("cmd/thrust", 1.0)
    for k in range(30):  # the attitude controller keeps talking, the position controller stopped
        dog.feed("cmd/angular_velocity", 1.0 + 0.02 * k)
    assert dog.stale(1.26) == ["cmd/thrust"]
    assert "cmd/thrust stale" in dog.reason(1.26) and "angular" not in dog.reason(1.26)
    with pytest.raises(KeyError, match="unknown input"):
        dog.feed("imu", 1.0)


# -- PlausibilityGate ------------------------------------------------------------------------------------
def test_positions_outside_the_flight_volume_or_jumping_are_rejected():
    gate = PlausibilityGate(InputGuardParams())
    assert gate.check(0.0, (0.0, 0.0, 1.0)) is None
    assert "flight volume" in gate.check(0.005, (1e30, 0.0, 1.0))
    assert "not finite" in gate.check(0.005, (math.nan, 0.0, 1.0))
    assert "jumps" in gate.check(0.010, (3.0, 0.0, 1.0))
    assert gate.check(0.015, (0.01, 0.0, 1.0)) is None  # the real stream goes on


def test_a_position_that_really_moved_is_followed_after_a_consistent_run():
    gate = PlausibilityGate(InputGuardParams(resync_count=3))
    assert gate.check(0.0, (0.0, 0.0, 1.0)) is None
    results = [gate.check(0.005 * k, (5.0, 0.0, 1.0)) for k in range(1, 5)]
    assert results[0] and results[1] and results[2] is None and results[3] is None


def test_flight_volume_corners_must_be_ordered():
    with pytest.raises(ValueError, match="flight_volume_min_m"):
        InputGuardParams(flight_volume_min_m=(0.0, 0.0, 5.0), flight_volume_max_m=(1.0, 1.0, 1.0))
    with pytest.raises(ParameterError, match="gyro_hold_ticks"):
        InputGuardParams(gyro_hold_ticks=-1)


# -- GyroHold + OnboardRateLoop.hold ---------------------------------------------------------------------
def test_a_dropped_gyro_sample_holds_the_last_good_rate_then_asks_for_safe_hold():
    hold = GyroHold(max_ticks=3)
    good = np.array([0.1, -0.2, 0.3])
    assert hold.sample(good)[0] is good
    for _ in range(3):
        omega, why = hold.sample(np.array([math.nan, 0.0, 0.0]))
        assert omega is good and why == ""
    omega, why = hold.sample(None)
    assert omega is None and "4 gyro samples dropped" in why
    assert hold.sample(good) == (good, "")


def test_onboard_loop_holds_safe_with_the_reason_given_and_leaves_it():
    vehicle = _vehicle()
    loop = OnboardRateLoop(vehicle, ControlAllocator(vehicle), params=RateLoopParams())
    n = vehicle.rotor_count
    loop.set_command(0.0, np.array([0.0, 0.0, vehicle.hover_thrust_N]), np.array([0.5, 0.0, 0.0]))
    speeds = np.full(n, 600.0)
    loop.step(0.002, np.zeros(3), speeds, 0.002)
    assert not loop.status.safe_hold
    loop.hold("imu: 6 gyro samples dropped in a row")
    loop.step(0.004, np.zeros(3), speeds, 0.002)
    assert loop.status.safe_hold and loop.status.reason.startswith("imu:")
    # In safe hold the rate command is zero: the eq. 68 torque of the 0.5 rad/s command is gone (what is
    # left is the rotor-momentum lead, a few mN m).
    commanded = vehicle.body.inertia_diag_kg_m2[0] * 0.5 / loop.rate_controller.gains.tau_omega_s
    assert abs(loop.last_wrench_cmd[3]) < 0.1 * commanded
    loop.hold("")
    loop.step(0.006, np.zeros(3), speeds, 0.002)
    assert not loop.status.safe_hold


def test_the_command_is_as_old_as_its_older_part():
    """Realtime rate_loop: each cmd/angular_velocity used to restart the one clock with the last thrust."""
    vehicle = _vehicle()
    loop = OnboardRateLoop(vehicle, ControlAllocator(vehicle), params=RateLoopParams(command_timeout_s=0.25))
    speeds = np.full(vehicle.rotor_count, 600.0)
    thrust = np.array([0.0, 0.0, vehicle.hover_thrust_N])
    t_thrust = 1.0
    for k in range(20):
        t = 1.0 + 0.02 * k
        loop.set_command(min(t_thrust, t), thrust, np.zeros(3),
                         stale_reason="cmd/thrust stale: none for longer than command_timeout_s")
        loop.step(t + 0.001, np.zeros(3), speeds, 0.002)
    assert loop.status.safe_hold and loop.status.reason.startswith("cmd/thrust stale")


def test_rejection_counter_names_stream_and_reason():
    c = RejectionCounter()
    c.add("imu", "non-finite angular velocity")
    c.add("imu", "non-finite angular velocity")
    c.add("mocap/pose", "duplicate stamp")
    assert c.total == 3 and "imu: non-finite angular velocity x2" in c.summary()


def test_a_clock_that_advanced_while_the_node_was_stopped_is_followed():
    """A node SIGSTOPped for 2 s misses 2 s of /clock: the next reading is a legit forward jump."""
    gate = ClockGate(max_jump_s=1.0, max_rate=10.0)
    assert gate.offer(1, 0, wall_ns=0) == NS
    assert gate.offer(3, 0, wall_ns=2 * NS) == 3 * NS           # 2 s later on the wall
    assert gate.offer(1000, 0, wall_ns=2 * NS + 10_000_000) is None  # 997 s in 10 ms: refused
