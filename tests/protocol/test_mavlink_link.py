"""The link between processes: fc_endpoint, link_emulator, the bridge over UDP and a serial pty pair.

Endpoints run with ``--sim none`` (protocol only) to keep these tests light; the flight through the
link is in test_mavlink_flight.py.
"""

import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from omni_mavlink import dialect
from omni_mavlink.bridge import ACTIVE, LINK_LOST, REFUSED, RELEASED, BridgeParams
from omni_mavlink.bridge_io import BridgeIO, connect
from omni_mavlink.link import LinkError, load_signing_key

ROOT = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
THRUST = np.array([0.0, 0.0, 8.75])


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A child process whose JSON stdout lines are collected by a thread."""

    def __init__(self, *args: str) -> None:
        self.p = subprocess.Popen([sys.executable, "-m", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True, env=ENV, cwd=ROOT)
        self.lines: list[dict] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        for line in self.p.stdout:
            try:
                self.lines.append(json.loads(line))
            except ValueError:
                pass

    def events(self) -> list[str]:
        return [d["event"]["text"] if isinstance(d["event"], dict) else d["event"] for d in self.lines if "event" in d]

    def status(self) -> dict:
        return next((d["status"] for d in reversed(self.lines) if "status" in d), {})

    def wait_line(self, key: str, timeout_s: float = 10.0) -> dict:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for d in self.lines:
                if key in d:
                    return d
            if self.p.poll() is not None:
                raise AssertionError(f"process exited {self.p.returncode}: {self.p.stderr.read()}")
            time.sleep(0.02)
        raise AssertionError(f"no {key!r} line")

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(5)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()


def endpoint(port: int, *extra: str) -> Proc:
    proc = Proc("omni_mavlink.fc_endpoint", "--url", f"udpin:127.0.0.1:{port}", "--sim", "none", *extra)
    proc.wait_line("event")
    return proc


def feed(io):
    return lambda now: io.bridge.set_rates_thrust(now, THRUST, [0.0, 0.0, 0.2])


def operator(io, action: str, timeout_s: float = 15.0):
    """An operator's request (what the node's service does), polled until answered."""
    req = io.bridge.request(time.monotonic(), action)
    end = time.monotonic() + timeout_s
    while not req.done and time.monotonic() < end:
        io.run_for(0.05, each=feed(io))
    assert req.done, f"{action}: no answer within {timeout_s} s"
    return req


def test_offboard_through_the_link_emulator_with_the_papers_latency():
    fc_port, em_port = free_udp_port(), free_udp_port()
    fc = endpoint(fc_port)
    em = Proc("omni_mavlink.link_emulator", "--a", f"udpin:127.0.0.1:{em_port}", "--b",
              f"udpout:127.0.0.1:{fc_port}", "--latency", "0.039")
    em.wait_line("event")
    io = BridgeIO(f"udpout:127.0.0.1:{em_port}", BridgeParams(auto_offboard=True))
    try:
        io.wait_connected(5.0, each=feed(io))
        io.run_for(3.0, each=feed(io))
        assert io.bridge.state == ACTIVE and io.bridge.fc.mode == "OFFBOARD" and io.bridge.fc.armed
        # TIMESYNC round trip / 2 sees the emulated one-way latency.
        assert io.bridge.fc.link_latency_s == pytest.approx(0.039, abs=0.012)
        assert io.bridge.fc.battery_voltage_v > 0 and io.bridge.fc.attitude is not None
        io.run_for(0.6, each=feed(io))  # keep streaming while the FC's status line comes
        st = fc.status()
        assert st["armed"] and st["mode"] == "OFFBOARD"
        assert np.allclose(st["setpoint_thrust_N"], THRUST, atol=1e-3)
        assert st["frames_bad"] == 0
    finally:
        io.close()
        em.stop()
        fc.stop()


def test_commands_cut_safe_state_then_fc_loss_reported_then_reconnection_resumes():
    port = free_udp_port()
    fc = endpoint(port, "--heartbeat-rate", "4")
    io = BridgeIO(f"udpout:127.0.0.1:{port}", BridgeParams(heartbeat_timeout_s=1.0, auto_offboard=True))
    try:
        io.wait_connected(5.0, each=feed(io))
        io.run_for(2.0, each=feed(io))
        assert io.bridge.state == ACTIVE
        # 1. Offboard commands stop: the bridge stops streaming, the FC holds within the timeouts.
        t_cut = time.monotonic()
        t_hold = None
        while time.monotonic() - t_cut < 2.0 and t_hold is None:
            io.run_for(0.02)
            if io.bridge.fc.mode == "AUTO.LOITER":
                t_hold = time.monotonic()
        # input_timeout 0.2 s + FC setpoint timeout 0.5 s + up to one FC heartbeat period (0.25 s).
        assert t_hold is not None and t_hold - t_cut <= 0.2 + 0.5 + 0.25 + 0.3  # + scheduling on a busy machine
        assert any("failsafe" in e for e in fc.events())
        # 2. Commands resume: the FC left OFFBOARD (its failsafe), so the bridge asks nothing by itself
        #    (auto_offboard is a start-up intent only) until the operator does.
        io.run_for(1.5, each=feed(io))
        assert io.bridge.state == RELEASED and io.bridge.fc.mode != "OFFBOARD"
        assert operator(io, "offboard").ok
        io.run_for(0.5, each=feed(io))
        assert io.bridge.state == ACTIVE and io.bridge.fc.mode == "OFFBOARD"
        # 3. The FC dies: link loss reported, streaming stops.
        fc.stop()
        io.run_for(1.6, each=feed(io))
        assert io.bridge.state == LINK_LOST and "link lost" in io.bridge.reason
        n = io.bridge.counters["setpoints_sent"]
        io.run_for(0.5, each=feed(io))
        assert io.bridge.counters["setpoints_sent"] == n
        # 4. A new FC on the same port (disarmed, MANUAL): reconnection, reported as a release; the
        #    operator's OFFBOARD and ARM fly again.
        fc = endpoint(port, "--heartbeat-rate", "4")
        io.run_for(1.5, each=feed(io))
        assert io.bridge.fc.connected and io.bridge.state == RELEASED and not io.bridge.fc.armed
        assert operator(io, "offboard").ok and operator(io, "arm").ok
        io.run_for(0.5, each=feed(io))
        assert io.bridge.state == ACTIVE and io.bridge.fc.armed
        assert io.bridge.counters["link_losses"] == 1
    finally:
        io.close()
        fc.stop()


def test_with_signing_an_unsigned_set_attitude_target_has_no_effect(tmp_path):
    key_file = tmp_path / "link.key"
    key_file.write_bytes(os.urandom(32))
    port = free_udp_port()
    fc = endpoint(port, "--signing-key", str(key_file))
    io = BridgeIO(f"udpout:127.0.0.1:{port}", BridgeParams(auto_offboard=True), signing_key=load_signing_key(key_file))
    mod = dialect.load()
    intruder_mav = dialect.new_mavlink(1, 191)  # same ids as the bridge, but no key
    evil = mod.MAVLink_set_attitude_target_message(0, 1, 1, 32 | 128, [1, 0, 0, 0], 5.0, 5.0, 5.0, 1.0,
                                                   [1.0, 1.0, 1.0]).pack(intruder_mav)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        io.wait_connected(5.0, each=feed(io))
        io.run_for(2.5, each=feed(io))
        assert io.bridge.state == ACTIVE
        for _ in range(50):
            sock.sendto(evil, ("127.0.0.1", port))
            io.run_for(0.01, each=feed(io))
        io.run_for(0.6, each=feed(io))
        st = fc.status()
        assert st["frames_rejected_signature"] >= 50
        assert np.allclose(st["setpoint_thrust_N"], THRUST, atol=1e-3)  # still the signed command
        assert st["mode"] == "OFFBOARD" and st["armed"]
        assert io.bridge.state == ACTIVE  # the FC still answers the bridge, not the intruder
        # An unsigned bridge cannot even connect to the signed FC: clear error naming the URL.
        with pytest.raises(LinkError, match=f"no HEARTBEAT from flight computer .* at udpout:127.0.0.1:{port}"):
            connect(f"udpout:127.0.0.1:{port}", BridgeParams(), timeout_s=1.5)
    finally:
        sock.close()
        io.close()
        fc.stop()


def test_refused_arm_is_reported_naming_the_reason():
    port = free_udp_port()
    fc = endpoint(port, "--refuse-arm", "battery below 20 %")
    io = BridgeIO(f"udpout:127.0.0.1:{port}", BridgeParams(auto_offboard=True))
    try:
        io.wait_connected(5.0, each=feed(io))
        io.run_for(2.5, each=feed(io))
        assert io.bridge.state == REFUSED
        assert "refused MAV_CMD_COMPONENT_ARM_DISARM: MAV_RESULT_DENIED" in io.bridge.reason
        assert "battery below 20 %" in io.bridge.reason
    finally:
        io.close()
        fc.stop()


def test_bad_input_gives_clear_errors(tmp_path):
    # Nothing listening at the port: refused, named.
    port = free_udp_port()
    with pytest.raises(LinkError, match=rf"udpout:127.0.0.1:{port}.*(connection refused|no reply)"):
        connect(f"udpout:127.0.0.1:{port}", BridgeParams(), timeout_s=1.0)
    # Port in use.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        busy = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "omni_mavlink.fc_endpoint", "--url", f"udpin:127.0.0.1:{busy}",
                            "--sim", "none", "--duration", "1"], capture_output=True, text=True, env=ENV, cwd=ROOT,
                           timeout=60)
    assert r.returncode == 2 and f"port {busy} already in use" in r.stderr
    # Missing key file, bad port, missing serial device.
    for args, text in ((["--signing-key", str(tmp_path / "nope.key")], "signing key file not found"),
                       (["--url", "udpin:127.0.0.1:65536"], "port 65536 outside 1..65535"),
                       (["--url", "serial:/dev/ttyNOPE0:57600"], "cannot open serial device '/dev/ttyNOPE0'")):
        r = subprocess.run([sys.executable, "-m", "omni_mavlink.fc_endpoint", "--sim", "none", *args],
                           capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=60)
        assert r.returncode == 2 and text in r.stderr, r.stderr
    # Host not an address of this machine (binding): named, no traffic sent.
    with pytest.raises(LinkError, match="is not an address of this host"):
        BridgeIO("udpin:192.0.2.1:14550", BridgeParams())


@pytest.mark.skipif(shutil.which("socat") is None, reason="socat not installed (apt-get install socat)")
def test_serial_radio_over_a_socat_pty_pair_with_baud_limit(tmp_path):
    """bridge <-> pty pair <-> link_emulator (57600 baud) <-> UDP <-> fc_endpoint."""
    a, b = tmp_path / "bridge_tty", tmp_path / "radio_tty"
    socat = subprocess.Popen(["socat", f"pty,raw,echo=0,link={a}", f"pty,raw,echo=0,link={b}"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    fc_port = free_udp_port()
    fc = None
    em = None
    io = None
    try:
        for _ in range(100):
            if a.exists() and b.exists():
                break
            time.sleep(0.02)
        fc = endpoint(fc_port, "--heartbeat-rate", "2")
        em = Proc("omni_mavlink.link_emulator", "--a", f"serial:{b}:57600", "--b", f"udpout:127.0.0.1:{fc_port}",
                  "--baud", "57600", "--latency", "0.005")
        em.wait_line("event")
        # Keep the uplink within 57600 baud: no odometry, setpoints at 50 Hz (~3.2 kB/s).
        io = BridgeIO(f"serial:{a}:57600", BridgeParams(odometry_rate_hz=0.0, auto_offboard=True))
        io.wait_connected(5.0, each=feed(io))
        io.run_for(3.0, each=feed(io))
        assert io.bridge.state == ACTIVE and io.bridge.fc.armed
        assert io.link.frames_bad == 0
    finally:
        if io is not None:
            io.close()
        for p in (em, fc):
            if p is not None:
                p.stop()
        socat.terminate()
        socat.wait(5)
