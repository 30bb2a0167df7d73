"""The mavlink_bridge ROS node against fc_endpoint: topics in, MAVLink out, fc/status back."""

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.graph


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(domain: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1",
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return env


def test_bridge_node_arms_the_fc_from_topics_and_reports_the_failsafe(tmp_path):
    rclpy = pytest.importorskip("rclpy")
    from geometry_msgs.msg import Vector3Stamped
    from omni_msgs.msg import FlightComputerStatus

    domain = 150 + os.getpid() % 60
    port = free_udp_port()
    env = _env(domain)
    fc = subprocess.Popen([sys.executable, "-m", "omni_mavlink.fc_endpoint", "--url", f"udpin:127.0.0.1:{port}",
                           "--sim", "none"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    node_log = open(tmp_path / "bridge.log", "w")
    bridge = subprocess.Popen([sys.executable, "-m", "omni_mavlink.bridge_node", "--ros-args", "-r", "__ns:=/omni",
                               "-p", f"link.url:=udpout:127.0.0.1:{port}"], stdout=node_log,
                              stderr=subprocess.STDOUT, text=True, env=env)
    fc_lines: list[dict] = []
    threading.Thread(target=lambda: [fc_lines.append(json.loads(l)) for l in fc.stdout if l.startswith("{")],
                     daemon=True).start()
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    rclpy.init()
    node = rclpy.create_node("test_driver", namespace="/omni")
    statuses: list = []
    node.create_subscription(FlightComputerStatus, "fc/status", statuses.append, 10)
    pub_f = node.create_publisher(Vector3Stamped, "cmd/thrust", 10)
    pub_w = node.create_publisher(Vector3Stamped, "cmd/angular_velocity", 10)

    def send():
        now = node.get_clock().now().to_msg()
        for pub, v in ((pub_f, (0.5, -0.25, 8.75)), (pub_w, (0.0, 0.0, 0.3))):
            m = Vector3Stamped()
            m.header.stamp = now
            m.vector.x, m.vector.y, m.vector.z = v
            pub.publish(m)

    def spin_for(seconds, sending):
        end = time.monotonic() + seconds
        next_send = time.monotonic()
        while time.monotonic() < end:
            if sending and time.monotonic() >= next_send:
                send()
                next_send += 0.02
            rclpy.spin_once(node, timeout_sec=0.005)

    def operator(action: str) -> str:
        """``omni fc ACTION`` (the std_srvs/Trigger service of the bridge) while the commands keep coming."""
        cli = subprocess.Popen([sys.executable, "-m", "omni_bringup.cli", "fc", action, "--timeout", "20"],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        end = time.monotonic() + 40.0
        while cli.poll() is None and time.monotonic() < end:
            spin_for(0.1, True)
        out = cli.communicate(timeout=5)[0]
        assert cli.returncode == 0, out
        return out

    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not (statuses and statuses[-1].connected):
            spin_for(0.2, True)
        assert statuses, "no fc/status from the bridge node"
        spin_for(1.5, True)
        # Nothing is requested until the operator asks (no auto_offboard with a flight computer URL).
        assert not statuses[-1].armed and statuses[-1].mode != "OFFBOARD" and not statuses[-1].engaged
        assert "accepted" in operator("offboard")
        assert "accepted" in operator("arm")
        deadline = time.monotonic() + 3.0  # armed shows with the FC's next 1 Hz heartbeat
        while time.monotonic() < deadline and not statuses[-1].armed:
            spin_for(0.1, True)
        st = statuses[-1]
        assert st.connected and st.armed and st.mode == "OFFBOARD", (st.mode, st.armed, st.bridge_state, st.bridge_reason,
                                                                      [d for d in fc_lines if "event" in d][-5:])
        assert st.bridge_state == "active" and st.engaged and st.autopilot == "MAV_AUTOPILOT_PX4"
        assert st.battery_voltage_v > 0 and st.frames_received > 0 and st.frames_bad == 0
        assert 0.0 < st.timesync_rtt_s < 0.5 and st.setpoints_sent > 50 and st.link_bytes_per_s > 0
        spin_for(0.6, True)
        fc_status = next(d["status"] for d in reversed(fc_lines) if "status" in d)
        assert np.allclose(fc_status["setpoint_thrust_N"], [0.5, -0.25, 8.75], atol=1e-3)
        # Commands stop: the FC holds, the node reports it on fc/status.
        t_cut = time.monotonic()
        while time.monotonic() - t_cut < 3.0 and statuses[-1].mode != "AUTO.LOITER":
            spin_for(0.05, False)
        assert statuses[-1].mode == "AUTO.LOITER"
        assert time.monotonic() - t_cut < 0.2 + 0.5 + 1.0 + 0.3  # + one 1 Hz heartbeat period
        assert "failsafe" in statuses[-1].last_status_text
        # The bridge reports the release and, with commands flowing again, asks nothing for 3 s (the
        # full 10 s window is tests/protocol/test_fc_peer.py's).
        spin_for(0.3, False)
        st = statuses[-1]
        assert st.bridge_state == "released" and "operator" in st.bridge_reason and not st.engaged, st
        n_events = len(fc_lines)
        spin_for(3.0, True)
        assert statuses[-1].mode != "OFFBOARD" and statuses[-1].bridge_state == "released"
        assert not any("OFFBOARD requested" in str(d.get("event", "")) for d in fc_lines[n_events:])
        # The operator takes control back (by now the failsafe may have landed and disarmed the FC: then
        # OFFBOARD without ARM is "streaming", armed it is "active").
        n_status = len(statuses)
        assert "accepted" in operator("offboard")
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not any(x.mode == "OFFBOARD" for x in statuses[n_status:]):
            spin_for(0.1, True)
        st = next(x for x in statuses[n_status:] if x.mode == "OFFBOARD")
        assert st.engaged and st.bridge_state == ("active" if st.armed else "streaming"), st
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        for p in (bridge, fc):
            p.terminate()
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
        node_log.close()


def test_bridge_node_bad_url_and_missing_key_exit_2_naming_them(tmp_path):
    env = _env(199)
    for arg, text in (("link.url:=udpout:127.0.0.1:0", "port 0 outside 1..65535"),
                      (f"link.signing_key_file:={tmp_path}/none.key", "signing key file not found")):
        r = subprocess.run([sys.executable, "-m", "omni_mavlink.bridge_node", "--ros-args", "-p", arg],
                           capture_output=True, text=True, env=env, timeout=60)
        assert r.returncode == 2 and text in r.stderr, r.stderr
