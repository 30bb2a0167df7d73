"""Peers not written here: MAVProxy routes our frames, MAVSDK (as the autopilot) decodes them.

bridge (omni_mavlink, udpout) -> MAVProxy (udpin master -> udpout) -> MAVSDK autopilot (udpin, 1/1):
MAVSDK must see the bridge's HEARTBEAT as component 191 (onboard computer) and decode its
SET_ATTITUDE_TARGET with the upstream ``thrust_body`` extension, values intact after FLU->FRD and
normalisation.
"""

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from omni_mavlink import frames
from omni_mavlink.bridge import BridgeParams
from omni_mavlink.bridge_io import BridgeIO

mavsdk = pytest.importorskip("mavsdk")
VENV_BIN = Path(sys.executable).parent
MAVPROXY = shutil.which("mavproxy.py", path=str(VENV_BIN)) or shutil.which("mavproxy.py")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py not installed (pip install --no-deps mavproxy pyserial)")
def test_mavsdk_autopilot_behind_mavproxy_decodes_heartbeat_and_thrust_body(tmp_path):
    from mavsdk import Configuration, Mavsdk
    from mavsdk.plugins.mavlink_direct import MavlinkDirect

    p_master, p_out = free_udp_port(), free_udp_port()
    # MAVSDK as the autopilot: system 1, component 1 (the bridge's target).
    sdk = Mavsdk(Configuration.create_manual(1, 1, True))
    assert int(sdk.add_any_connection(f"udpin://127.0.0.1:{p_out}")) == 0
    proxy = subprocess.Popen(
        [sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{p_master}", f"--out=udpout:127.0.0.1:{p_out}",
         "--daemon", "--non-interactive", "--no-state", f"--state-basedir={tmp_path}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)
    thrust_flu = np.array([1.5, -2.0, 8.75])
    omega_flu = np.array([0.1, 0.2, -0.3])
    scale = 28.8675
    io = BridgeIO(f"udpout:127.0.0.1:{p_master}", BridgeParams(thrust_scale_N=scale, auto_offboard=False))
    got: list = []
    md = None
    try:
        def feed(now):
            io.bridge.set_rates_thrust(now, thrust_flu, omega_flu)

        deadline = time.monotonic() + 15.0
        # MAVSDK discovers system 1 (our component 191) once heartbeats pass through MAVProxy.
        while time.monotonic() < deadline and not sdk.get_systems():
            io.run_for(0.2, each=feed)
        systems = sdk.get_systems()
        assert systems, "MAVSDK saw no system behind MAVProxy"
        system = systems[0]
        md = MavlinkDirect(system)
        md.subscribe_message("", lambda msg, _ud: got.append(msg))
        while time.monotonic() < deadline and not (
                {"HEARTBEAT", "SET_ATTITUDE_TARGET"} <= {m.message_name for m in got if m.component_id == 191}):
            io.run_for(0.2, each=feed)
        assert system.get_system_id() == 1 and 191 in system.component_ids()
        ours = [m for m in got if m.system_id == 1 and m.component_id == 191]
        hb = next(json.loads(m.fields_json) for m in ours if m.message_name == "HEARTBEAT")
        assert hb["type"] == 18 and hb["autopilot"] == 8  # MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID
        sat = [json.loads(m.fields_json) for m in ours if m.message_name == "SET_ATTITUDE_TARGET"]
        assert sat, "MAVSDK decoded no SET_ATTITUDE_TARGET"
        f = sat[-1]
        expected = frames.flu_to_frd(thrust_flu) / scale
        assert np.allclose(f["thrust_body"], expected, atol=1e-6)
        assert np.allclose([f["body_roll_rate"], f["body_pitch_rate"], f["body_yaw_rate"]],
                           frames.flu_to_frd(omega_flu), atol=1e-6)
        assert f["type_mask"] == 32 | 128  # THRUST_BODY_SET | ATTITUDE_IGNORE
        assert f["target_system"] == 1 and f["target_component"] == 1
        # And the bridge sees the autopilot's heartbeat coming back through MAVProxy.
        assert io.bridge.fc.connected
    finally:
        io.close()
        proxy.terminate()
        try:
            proxy.wait(5)
        except subprocess.TimeoutExpired:
            proxy.kill()
        if md is not None:
            md.destroy()
        sdk.destroy()


@pytest.mark.parametrize("armable", [True, False])
def test_mavsdk_action_server_takes_our_offboard_and_arm_or_refuses_it(armable):
    """MAVSDK as the autopilot (ActionServer): our DO_SET_MODE / ARM and its COMMAND_ACKs, both outcomes."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action_server import ActionServer, AllowableFlightModes, FlightMode

    port = free_udp_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    assert int(sdk.add_any_connection(f"udpin://127.0.0.1:{port}")) == 0
    server = ActionServer(sdk.server_component(0))
    arms, modes = [], []
    server.subscribe_arm_disarm(lambda *a: arms.append(a))
    server.subscribe_flight_mode_change(lambda *a: modes.append(a))
    server.set_armable(armable, armable)
    server.set_allowable_flight_modes(AllowableFlightModes(True, True, True, True, True, True, True))
    # MAVSDK's server heartbeat says MAV_AUTOPILOT_GENERIC but it takes PX4's custom modes: configured.
    io = BridgeIO(f"udpout:127.0.0.1:{port}", BridgeParams(auto_offboard=True, autopilot="px4"))
    try:
        io.wait_connected(5.0, each=lambda now: io.bridge.set_rates_thrust(now, [0, 0, 8.75], [0, 0, 0]))
        io.run_for(4.0, each=lambda now: io.bridge.set_rates_thrust(now, [0, 0, 8.75], [0, 0, 0]))
        assert any(m[1] == FlightMode.OFFBOARD for m in modes)  # MAVSDK decoded our DO_SET_MODE as OFFBOARD
        if armable:
            assert io.bridge.state == "active" and io.bridge.fc.armed
            assert arms and arms[0][1].arm
        else:
            assert io.bridge.state == "refused"
            assert "refused MAV_CMD_COMPONENT_ARM_DISARM" in io.bridge.reason
    finally:
        io.close()
        server.destroy()
        sdk.destroy()
