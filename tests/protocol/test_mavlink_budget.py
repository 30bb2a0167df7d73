"""Link budget: what the bridge's streams need against what a 57600-baud radio carries.

A 57600-baud serial radio carries 5760 B/s (8N1).  Frame sizes are MAVLink 2's: 10 header + payload
+ 2 CRC bytes (+ 13 signature bytes when signed).
"""

import subprocess
import sys

import numpy as np
import pytest

from omni_model.params import ParameterError
from omni_mavlink import budget, dialect
from omni_mavlink.bridge import BridgeParams, OffboardBridge
from omni_harness.vehicle_side import flight_computer
from omni_mavlink.endpoint import EndpointParams
from omni_model.state import RigidBodyState

MOD = dialect.load()
RADIO_BPS = 57600 / 10.0


def test_frame_sizes_are_mavlink2_header_payload_crc():
    # SET_ATTITUDE_TARGET: 39 B + thrust_body 12 B payload; ODOMETRY: 233 B with its extensions; HEARTBEAT 9 B.
    assert budget.frame_bytes(MOD, "MAVLink_set_attitude_target_message", False) == 51 + 12
    assert budget.frame_bytes(MOD, "MAVLink_set_attitude_target_message", True) == 51 + 12 + 13
    assert budget.frame_bytes(MOD, "MAVLink_heartbeat_message", False) == 9 + 12
    assert 240 <= budget.frame_bytes(MOD, "MAVLink_odometry_message", False) <= 250


def test_default_plan_on_57600_leaves_30_percent_spare_and_decimates_odometry():
    plan = budget.plan(BridgeParams(), MOD, RADIO_BPS, signed=False)
    assert plan.uplink_Bps <= 0.7 * RADIO_BPS and plan.downlink_Bps <= 0.7 * RADIO_BPS
    assert plan.setpoint_Bps == 50 * 63  # setpoints first, at the full rate
    assert 1.0 <= plan.odometry_rate_hz < 30.0 and any("ODOMETRY decimated" in n for n in plan.notes)
    assert plan.telemetry_rates_hz[147] == 1.0  # battery kept; the fast streams scaled down together
    assert plan.telemetry_rates_hz[31] < 50.0
    # Signed, the setpoints alone take 66 %: beyond the 65 % plan -- refused by number.
    with pytest.raises(ParameterError, match="3800 B/s"):
        budget.plan(BridgeParams(), MOD, RADIO_BPS, signed=True)
    # ... at 46 Hz they fit, and ODOMETRY (0.3 Hz would be left) is switched off rather than trickled.
    signed = budget.plan(BridgeParams(setpoint_rate_hz=46.0), MOD, RADIO_BPS, signed=True)
    assert signed.odometry_rate_hz == 0.0 and signed.uplink_Bps <= 0.7 * RADIO_BPS
    # Not limited (UDP on a LAN): everything as asked.
    free = budget.plan(BridgeParams(), MOD, 0.0, signed=False)
    assert free.odometry_rate_hz == 30.0 and free.telemetry_rates_hz[31] == 50.0 and not free.notes


def test_a_configuration_that_cannot_fit_is_refused_naming_the_numbers():
    with pytest.raises(ParameterError) as err:
        OffboardBridge(BridgeParams(setpoint_rate_hz=100.0), MOD, capacity_Bps=RADIO_BPS)
    text = str(err.value)
    for number in ("100 Hz x 63 B", "6300 B/s", "65 %", "5760 B/s", "3744 B/s", "at most 57.4 Hz"):
        assert number in text, text


def test_the_scheduler_keeps_the_uplink_inside_the_budget_with_every_setpoint_sent():
    """Core over 20 s of simulated time: 50 Hz command pairs, 200 Hz poses, a 57600-baud budget."""
    br = OffboardBridge(BridgeParams(auto_offboard=True), MOD, capacity_Bps=RADIO_BPS)
    fc = flight_computer(EndpointParams(), MOD, 0.892)
    mb, mf = dialect.new_mavlink(1, 191), dialect.new_mavlink(1, 1)
    state = RigidBodyState(position_m=np.array([0.0, 0.0, 1.0]))
    sent_bytes = {}
    setpoints_after_start = 0
    t, dt, commands = 0.0, 0.005, 0
    while t < 20.0:
        k = int(round(t / dt))
        if k % 4 == 0:
            br.set_rates_thrust(t, [0.0, 0.0, 8.75], [0.0, 0.0, 0.1])
            commands += 1
        br.set_pose(t, t - 0.01, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])
        for m in br.tick(t):
            data = m.pack(mb)
            if t >= 2.0:  # after the start (connection, telemetry requests, OFFBOARD, ARM)
                sent_bytes[m.get_type()] = sent_bytes.get(m.get_type(), 0) + len(data)
                setpoints_after_start += m.get_type() == "SET_ATTITUDE_TARGET"
            for rx in mf.parse_buffer(data) or []:
                fc.handle(rx, t)
        fc.command(t, state)
        for m in fc.outgoing(t, state):
            for rx in mb.parse_buffer(m.pack(mf)) or []:
                br.handle(rx, t)
        t = round(t + dt, 6)
    total = sum(sent_bytes.values()) / 18.0
    assert total <= 0.7 * RADIO_BPS, sent_bytes
    assert br.counters["setpoints_sent"] >= commands - 2  # every command pair went out ...
    assert setpoints_after_start >= 50 * 18 - 2  # ... at the full 50 Hz
    odom_hz = br.counters["odometry_sent"] / 20.0
    assert 0.5 * br.plan.odometry_rate_hz <= odom_hz <= 1.1 * br.plan.odometry_rate_hz
    assert fc.armed  # the sim FC took its telemetry rates and flew


def test_the_node_refuses_to_start_with_streams_that_cannot_fit():
    r = subprocess.run([sys.executable, "-m", "omni_mavlink.bridge_node", "--ros-args",
                        "-p", "link.url:=udpout:127.0.0.1:14999", "-p", "link.bandwidth_Bps:=5760.0",
                        "-p", "mavlink.setpoint_rate_hz:=100.0"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "exceed 65 % of the link's 5760 B/s" in r.stderr, r.stderr
