"""omni_mavlink cores: dialect on the wire, frames, signing, bad frames, bridge/FC state machines."""

import math

import numpy as np
import pytest

from omni_mavlink import dialect, frames
from omni_mavlink import protocol as P
from omni_mavlink.bridge import ACTIVE, RELEASED, LINK_LOST, REFUSED, STREAMING, BridgeParams, OffboardBridge
from omni_harness.vehicle_side import flight_computer
from omni_mavlink.endpoint import DESCEND, HOLD, OFFBOARD, EndpointParams
from omni_mavlink.link import LinkError, load_signing_key, parse_url, setup_signing
from omni_model.rotation import quat_to_matrix, random_quaternion
from omni_model.state import RigidBodyState

MOD = dialect.load()


def test_dialect_matches_upstream_crc_and_carries_thrust_body():
    from pymavlink.dialects.v20 import common

    # Same CRC_EXTRA as the messages in pymavlink's common (ESC_STATUS is missing there: upstream value 10).
    for msg_id, cls in MOD.mavlink_map.items():
        if msg_id in common.mavlink_map:
            assert cls.crc_extra == common.mavlink_map[msg_id].crc_extra, cls.msgname
    assert MOD.mavlink_map[291].crc_extra == 10
    assert "thrust_body" not in common.MAVLink_set_attitude_target_message.fieldnames
    mav = dialect.new_mavlink(1, 191)
    msg = MOD.MAVLink_set_attitude_target_message(5, 1, 1, 32 | 128, [1, 0, 0, 0], 0.1, 0.2, 0.3, 0.4,
                                                  [0.25, -0.5, 0.75])
    data = msg.pack(mav)
    assert data[0] == 0xFD  # MAVLink 2 frame
    assert data[1] == 51  # 39 base bytes + 12 of thrust_body (none of them zero, so no truncation)
    rx = dialect.new_mavlink(1, 1).parse_buffer(data)[0]
    assert list(rx.thrust_body) == [0.25, -0.5, 0.75]
    # The stock pymavlink dialect decodes the same frame (extension ignored): wire compatible.
    old = common.MAVLink(None, 1, 1)
    legacy = old.parse_buffer(data)[0]
    assert legacy.get_type() == "SET_ATTITUDE_TARGET" and abs(legacy.thrust - 0.4) < 1e-6


def test_frame_conversions():
    rng = np.random.default_rng(3)
    t_ne = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1.0]])
    t_fb = np.diag([1.0, -1.0, -1.0])
    assert np.allclose(frames.enu_to_ned([1, 2, 3]), [2, 1, -3])
    assert np.allclose(frames.flu_to_frd([1, 2, 3]), [1, -2, -3])
    for _ in range(20):
        q = random_quaternion(rng)
        qn = frames.quat_enu_flu_to_ned_frd(q)
        assert np.allclose(quat_to_matrix(qn), t_ne @ quat_to_matrix(q) @ t_fb, atol=1e-12)
        # A body vector rotated to world agrees in both conventions.
        v = rng.normal(size=3)
        assert np.allclose(frames.enu_to_ned(quat_to_matrix(q) @ v), quat_to_matrix(qn) @ frames.flu_to_frd(v))
    # Level hover thrust (up in FLU) is -z in FRD; normalisation saturates and says so.
    tb, sat = frames.normalise_thrust(frames.flu_to_frd([0, 0, 8.75]), 28.87)
    assert np.allclose(tb, [0, 0, -8.75 / 28.87]) and not sat
    tb, sat = frames.normalise_thrust([40.0, 0, 0], 28.87)
    assert tb[0] == 1.0 and sat
    with pytest.raises(ValueError, match="thrust_scale_N"):
        frames.normalise_thrust([1, 0, 0], 0.0)


def test_default_thrust_scale_is_the_largest_single_axis_force():
    from omni_model import default_vehicle_file, load_vehicle

    v = load_vehicle(default_vehicle_file())
    scale = frames.default_thrust_scale(v)
    # Cube octorotor: each normal has |n . e_k| = 1/sqrt(3) on every axis (seed 000 Fig. 2): 8 f_max / sqrt 3.
    assert scale == pytest.approx(8 * v.rotor.f_max_N / math.sqrt(3), rel=1e-6)
    assert scale > v.body.mass_kg * v.body.gravity_m_s2  # hover is representable


def _pair(bp=None, ep=None):
    # auto_offboard: the simulation's start-up intent (OFFBOARD + ARM once), as the sim launcher sets it.
    br = OffboardBridge(bp or BridgeParams(auto_offboard=True), MOD)
    fc = flight_computer(ep or EndpointParams(), MOD, 0.892)
    return br, fc, dialect.new_mavlink(1, 191), dialect.new_mavlink(1, 1)


def _xfer(msgs, src, dst):
    out = []
    for m in msgs:
        out += dst.parse_buffer(m.pack(src)) or []
    return out


COMMANDS_SEEN: list[tuple[float, int]] = []  # (t, MAV_CMD) of every COMMAND_LONG the FC received in _fly


def _fly(br, fc, mb, mf, t0, t1, cmd=True, fc_link=True, state=None, dt=0.01):
    state = state or RigidBodyState(position_m=np.array([0.0, 0.0, 1.0]))
    t = t0
    while t < t1 - 1e-9:
        if cmd:
            br.set_rates_thrust(t, [0.0, 0.0, 8.75], [0.1, -0.2, 0.3])
        for m in _xfer(br.tick(t), mb, mf):
            if m.get_type() == "COMMAND_LONG":
                COMMANDS_SEEN.append((t, int(m.command)))
            fc.handle(m, t)
        fc.command(t, state)
        out = fc.outgoing(t, state)
        if fc_link:
            for m in _xfer(out, mf, mb):
                br.handle(m, t)
        t += dt
    return t


def test_offboard_sequence_arms_and_delivers_commands_in_the_fc_frame():
    br, fc, mb, mf = _pair()
    _fly(br, fc, mb, mf, 0.0, 2.0)
    assert br.state == ACTIVE and fc.mode == OFFBOARD and fc.armed
    c = fc.command(2.0, RigidBodyState())
    assert np.allclose(c.thrust_body_N, [0, 0, 8.75], atol=1e-5)
    assert np.allclose(c.omega_cmd_rad_s, [0.1, -0.2, 0.3], atol=1e-6)
    assert br.counters["setpoints_sent"] >= 95


def test_refused_arm_is_reported_with_the_reason():
    br, fc, mb, mf = _pair(ep=EndpointParams(refuse_arm_reason="preflight: IMU not calibrated"))
    _fly(br, fc, mb, mf, 0.0, 2.0)
    assert br.state == REFUSED and not fc.armed
    assert "MAV_CMD_COMPONENT_ARM_DISARM" in br.reason and "DENIED" in br.reason
    assert "IMU not calibrated" in br.reason
    assert br.counters["commands_refused"] == 1  # not retried before refusal_retry_s


def test_unacknowledged_command_is_retransmitted_then_reported():
    br, fc, mb, mf = _pair(bp=BridgeParams(ack_timeout_s=0.1, command_retries=2, auto_offboard=True))
    # Only heartbeats come back: the FC's ACKs are lost.
    t = 0.0
    sent = []
    while t < 2.0:
        br.set_rates_thrust(t, [0, 0, 8.75], [0, 0, 0])
        for m in br.tick(t):
            if m.get_type() == "COMMAND_LONG" and m.command == 176:  # DO_SET_MODE (not the telemetry requests)
                sent.append((t, m.confirmation))
        if t == 0.0 or int(t * 100) % 50 == 0:
            br.handle(_xfer([fc.heartbeat()], mf, mb)[0], t)
        t = round(t + 0.01, 6)
    assert [c for _, c in sent] == [0, 1, 2]
    assert br.state == REFUSED and "no COMMAND_ACK for MAV_CMD_DO_SET_MODE after 3 attempts" in br.reason


def test_fc_heartbeat_loss_stops_streaming_and_reconnection_resumes():
    br, fc, mb, mf = _pair()
    t = _fly(br, fc, mb, mf, 0.0, 2.0)
    assert br.state == ACTIVE
    # FC -> bridge direction dies for 4 s: no heartbeat reaches the bridge.
    sp_before = br.counters["setpoints_sent"]
    t = _fly(br, fc, mb, mf, t, t + 3.0, fc_link=False)
    assert br.state == LINK_LOST and not br.fc.connected
    assert "link lost" in br.reason and "HEARTBEAT" in br.reason
    sp_lost = br.counters["setpoints_sent"]
    t = _fly(br, fc, mb, mf, t, t + 1.0, fc_link=False)
    assert br.counters["setpoints_sent"] == sp_lost  # nothing streamed while lost
    assert sp_lost - sp_before <= int(2.5 * 50) + 2  # streamed only until the heartbeat timeout
    # The FC failed safe meanwhile (no setpoints) and the link returns: the bridge reports that the FC
    # left OFFBOARD and requests nothing until the operator asks.
    assert fc.mode in (HOLD, DESCEND)
    t_back = t
    t = _fly(br, fc, mb, mf, t, t + 3.0)
    assert br.state == RELEASED and "left OFFBOARD" in br.reason
    # Only the telemetry rates are asked again (SET_MESSAGE_INTERVAL, 511): no mode, no arming.
    assert {c for tc, c in COMMANDS_SEEN if tc >= t_back} <= {511}
    req = br.request(t, "offboard")
    t = _fly(br, fc, mb, mf, t, t + 1.0)
    assert req.done and req.ok, req.message
    assert br.state == ACTIVE and fc.mode == OFFBOARD and br.counters["link_losses"] == 1


def test_commands_cut_put_the_fc_in_hold_then_descend_within_the_timeouts():
    bp, ep = BridgeParams(auto_offboard=True), EndpointParams()
    br, fc, mb, mf = _pair(bp, ep)
    t = _fly(br, fc, mb, mf, 0.0, 2.0)
    cut = t
    states = []
    hold_thrust = []
    while t < cut + ep.hold_s + 1.5:
        t = _fly(br, fc, mb, mf, t, t + 0.01, cmd=False)
        states.append((t, fc.mode))
        if fc.mode == HOLD:
            hold_thrust.append(fc.command(t, RigidBodyState(position_m=np.array([0, 0, 1.0]))))
    t_hold = next(tt for tt, m in states if m == HOLD)
    t_desc = next(tt for tt, m in states if m == DESCEND)
    assert t_hold - cut <= bp.input_timeout_s + ep.setpoint_timeout_s + 0.03
    assert t_desc - t_hold == pytest.approx(ep.hold_s, abs=0.03)
    # The hold command carries the weight (motors on, thrust ~ m g up), it does not cut the motors.
    c = hold_thrust[len(hold_thrust) // 2]
    assert c.motors_on and c.thrust_body_N[2] == pytest.approx(0.892 * 9.81, rel=0.3)
    assert any("failsafe" in text for _, _, text in br.drain_events())


def test_signing_rejects_unsigned_and_wrongly_signed_frames(tmp_path):
    key = tmp_path / "key"
    key.write_text("ab" * 32)
    k = load_signing_key(key)
    assert k == bytes.fromhex("ab" * 32)
    rx = dialect.new_mavlink(1, 1)
    setup_signing(rx, k)
    signer = dialect.new_mavlink(1, 191)
    setup_signing(signer, k)
    intruder = dialect.new_mavlink(1, 191)
    other = dialect.new_mavlink(1, 191)
    setup_signing(other, bytes(32))
    sat = MOD.MAVLink_set_attitude_target_message(1, 1, 1, 160, [1, 0, 0, 0], 0, 0, 0, 0, [0, 0, -0.9])
    good = rx.parse_buffer(sat.pack(signer))
    assert good[0].get_type() == "SET_ATTITUDE_TARGET"
    for src in (intruder, other):
        out = rx.parse_buffer(sat.pack(src))
        assert out[0].get_type() == "BAD_DATA" and "signature" in out[0].reason.lower()
    with pytest.raises(LinkError, match="signing key file not found: .*missing.key"):
        load_signing_key(tmp_path / "missing.key")


@pytest.mark.parametrize("url, text", [
    ("udpout:127.0.0.1:70000", "port 70000 outside 1..65535"),
    ("udpin:127.0.0.1:abc", "port 'abc' is not an integer"),
    ("tcp:127.0.0.1:5760", "unknown scheme"),
    ("serial:/dev/ttyUSB0:fast", "baud rate 'fast'"),
    ("", "empty link URL"),
])
def test_bad_urls_are_named(url, text):
    with pytest.raises(LinkError, match=text):
        parse_url(url)


def test_malformed_and_unknown_frames_are_counted_and_ignored():
    from omni_mavlink.link import Link

    link = Link("udpin:127.0.0.1:0", 1, 1)
    try:
        mav = dialect.new_mavlink(1, 191)
        good = MOD.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(mav)
        corrupt = bytearray(good)
        corrupt[-1] ^= 0xFF  # CRC broken
        from pymavlink.dialects.v20 import common

        unknown = common.MAVLink_system_time_message(1, 2).pack(common.MAVLink(None, 1, 191))
        msgs = link.decode(b"\x00\x01garbage" + bytes(corrupt) + unknown + good)
        assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
        assert link.frames_bad >= 2 and link.frames_unknown == 1 and link.frames_received == 1
    finally:
        link.close()


def test_px4_attitude_profile_sends_the_attitude_and_the_fc_closes_the_attitude_loop():
    from omni_model.rotation import quat_from_axis_angle

    br, fc, mb, mf = _pair(bp=BridgeParams(profile="px4_attitude_thrust_body", auto_offboard=True))
    q_ref = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.5)  # yaw 0.5 rad, ENU/FLU
    br.set_attitude_setpoint(q_ref)
    sent = []
    t = 0.0
    while t < 2.0:
        br.set_rates_thrust(t, [0.0, 0.0, 8.75], [9.0, 9.0, 9.0])  # rates must be ignored in this profile
        for m in br.tick(t):
            if m.get_type() == "SET_ATTITUDE_TARGET":
                sent.append(m)
            for rx in _xfer([m], mb, mf):
                fc.handle(rx, t)
        fc.command(t, RigidBodyState())
        for rx in _xfer(fc.outgoing(t, RigidBodyState()), mf, mb):
            br.handle(rx, t)
        t = round(t + 0.01, 6)
    m = sent[-1]
    assert m.type_mask == 32 | 1 | 2 | 4  # THRUST_BODY_SET | body rates ignored
    assert np.allclose(m.q, frames.quat_enu_flu_to_ned_frd(q_ref), atol=1e-6)
    assert fc.armed and fc.mode == OFFBOARD
    c = fc.command(t, RigidBodyState())
    # Level vehicle, reference yawed +0.5 rad about up: the onboard attitude loop (eq. 65) turns it left.
    assert c.omega_cmd_rad_s[2] > 0.5 and abs(c.omega_cmd_rad_s[0]) < 1e-6 and abs(c.omega_cmd_rad_s[1]) < 1e-6
    assert np.allclose(c.thrust_body_N, [0, 0, 8.75], atol=1e-5)
