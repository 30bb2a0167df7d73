"""OptiTrack through the real motioncapture wheel (its NatNet client) against our NatNet test server.

The server runs in a child process (natnet_test_server.ServerProcess: the wheel's connect keeps the
GIL while it waits for the server) and sends unicast on 127.0.0.1 to a free data port; it keeps
what it sent (send time, motion time) so every pose the client reports is checked against the truth.
"""

import math
import random
import socket
import time

import numpy as np
import pytest

from omni_mocap_bridge.clients import MocapError, make_source
from omni_bringup.test_servers.natnet import (Motion, NatNetConfig, ServerProcess, body_pose, frame_of_data,
                                                  model_def, server_info, BodySample)
from omni_model.rotation import matrix_to_quat, rotation_angle

pytest.importorskip("motioncapture")

BODIES = ("other", "omni")  # the target is not the first body and has streaming id 20, not 1


def _free_udp_port() -> int:
    """A UDP port free now, below Linux's ephemeral range (32768-60999): a port drawn from that range
    was taken again by another socket before the client bound it ("bind: Address already in use")."""
    for port in random.sample(range(20000, 32000), 200):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                continue
            return port
    raise RuntimeError("no free UDP port in 20000-32000")


def _match(frames, sent, motion, index, window_s=(0.5, 0.2)):
    """Per valid frame: (position error m, attitude error rad, receive - send s) of the best sent frame.

    The client keeps only the newest datagram when several are queued, so a frame is matched to the
    sent frame (among those stamped up to ``window_s`` = (before, after) its receipt: the server process
    may stamp late) whose pose is closest.
    """
    send_t = np.array([s.send_time_s for s in sent])
    out = []
    for f in frames:
        # A wide window by default (0.5 s before, 0.2 s after receipt): a loaded machine can stall the
        # reader or the stamping server process for 0.1-0.25 s; within 0.7 s of the 4 s circle the
        # closest sent pose is still unique, and the delay is asserted separately.
        lo, hi = np.searchsorted(send_t, [f.receive_time_s - window_s[0], f.receive_time_s + window_s[1]])
        best = None
        for s in sent[lo:hi]:
            if not s.tracked:
                continue
            p, r = body_pose(motion, index, s.motion_time_s)
            e = float(np.linalg.norm(f.position_m - p))
            if best is None or e < best[0]:
                best = (e, rotation_angle(f.quaternion, matrix_to_quat(r)), f.receive_time_s - s.send_time_s)
        assert best is not None, f"no sent frame before receipt at {f.receive_time_s}"
        out.append(best)
    return np.array(out)


def test_optitrack_y_up_at_200hz_survives_a_half_second_dropout():
    motion = Motion(radius_m=1.0, period_s=4.0, height_m=1.0, tilt_rad=0.2)
    config = NatNetConfig(BODIES, 200.0, motion, natnet_version=(3, 1), up_axis="y", data_port=_free_udp_port(),
                          dropouts=((1.0, 1.5),))
    with ServerProcess(config) as server:
        src = make_source("optitrack", {"body": "omni", "port": server.command_port, "up_axis": "y"})
        try:
            t_start = time.monotonic()
            frames = []
            while time.monotonic() - t_start < 2.5:
                frame = src.read(timeout_s=0.05)
                if frame is not None:
                    frames.append(frame)
            sent = server.snapshot()
        finally:
            src.close()  # while the server still streams: the reader thread returns after its next frame
    assert not server.errors
    valid = [f for f in frames if f.valid]
    invalid = [f for f in frames if not f.valid]
    # ~200 Hz for 2.5 s, ~0.5 s of it with the body untracked (absent from the wheel's rigidBodies).
    # The wheel reads only the newest of the datagrams queued when it is late, so a busy machine
    # loses frames (~180 of 200 per second with load 13 on 2 cores), never delivers extra ones.
    assert 350 <= len(frames) <= 510
    assert 70 <= len(invalid) <= 105
    dt = np.diff([f.receive_time_s for f in valid])
    assert np.median(dt) == pytest.approx(0.005, abs=0.0007)
    # One dropout, contiguous, ~0.5 s, and tracking resumed after it.
    flags = np.array([f.valid for f in frames])
    assert np.count_nonzero(np.diff(flags.astype(int)) != 0) == 2 and flags[0] and flags[-1]
    t_invalid = [f.receive_time_s for f in invalid]
    assert t_invalid[-1] - t_invalid[0] == pytest.approx(0.5, abs=0.05)
    assert sum(f.receive_time_s > t_invalid[-1] for f in valid) > 150
    # Poses: y-up metres -> z-up, float32 precision; the body of the name, not the first in the stream.
    errors = _match(valid, sent, motion, BODIES.index("omni"))
    assert errors[:, 0].max() < 1e-5 and errors[:, 1].max() < 1e-5
    assert np.median(errors[:, 2]) < 0.003
    # Not the other body: its pose (0.37 s further along the path) is ~0.5 m away (a narrow window:
    # over a wide one the other body's path passes near ours).
    other = _match(valid[:50], sent, motion, BODIES.index("other"), window_s=(0.1, 0.02))
    assert other[:, 0].min() > 0.3


@pytest.mark.parametrize("version, up_axis, units, host", [((3, 0), "y", "m", "127.0.0.1"),
                                                           ((4, 0), "z", "m", "localhost"),
                                                           ((4, 1), "y", "mm", "127.0.0.1")])
def test_optitrack_natnet_versions_axes_and_units(version, up_axis, units, host):
    motion = Motion()
    config = NatNetConfig(BODIES, 200.0, motion, natnet_version=version, up_axis=up_axis, units=units,
                          data_port=_free_udp_port())
    with ServerProcess(config) as server:
        src = make_source("optitrack", {"body": "omni", "host": host, "port": server.command_port,
                                        "up_axis": up_axis, "units": units})
        try:
            time.sleep(0.5)
            frames = src.read_all()
            sent = server.snapshot()
        finally:
            src.close()
    assert len(frames) >= 70 and all(f.valid for f in frames) and not server.errors
    errors = _match(frames, sent, motion, BODIES.index("omni"))
    assert errors[:, 0].max() < (1e-4 if units == "mm" else 1e-5) and errors[:, 1].max() < 1e-5


def test_optitrack_silence_dropout_resumes():
    config = NatNetConfig(("omni",), 200.0, data_port=_free_udp_port(), dropouts=((0.3, 0.8),),
                          dropout_mode="silence")
    with ServerProcess(config) as server:
        src = make_source("optitrack", {"body": "omni", "port": server.command_port, "up_axis": "y"})
        try:
            time.sleep(1.1)
            frames = src.read_all()
        finally:
            src.close()
    gaps = np.diff([f.receive_time_s for f in frames])
    assert gaps.max() == pytest.approx(0.5, abs=0.06)  # nothing at all for 0.5 s, then frames again
    assert all(f.valid for f in frames) and sum(g < 0.02 for g in gaps) > 90


def test_optitrack_missing_body_and_silent_server_are_named():
    with ServerProcess(NatNetConfig(("drone_a", "drone_b"), data_port=_free_udp_port())) as server:
        with pytest.raises(MocapError, match=r"rigid body 'omni' is not in the stream of "
                                             rf"optitrack://127.0.0.1:{server.command_port}; bodies: drone_a, drone_b"):
            make_source("optitrack", {"body": "omni", "port": server.command_port, "timeout_s": 0.5})
    # Nothing on the port (refused at once) and a port that swallows NAT_CONNECT (timeout): both named,
    # neither reaches the wheel's connect, which would wait forever holding the GIL.
    port = _free_udp_port()
    t = time.monotonic()
    with pytest.raises(MocapError, match=rf"no NatNet server answers at 127.0.0.1:{port}.*refused"):
        make_source("optitrack", {"body": "omni", "port": port, "timeout_s": 1.0})
    assert time.monotonic() - t < 0.5
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as mute:
        mute.bind(("127.0.0.1", 0))
        port = mute.getsockname()[1]
        t = time.monotonic()
        with pytest.raises(MocapError, match=rf"no NatNet server answers at 127.0.0.1:{port}.*within 0.4 s"):
            make_source("optitrack", {"body": "omni", "port": port, "timeout_s": 0.4})
        assert 0.35 < time.monotonic() - t < 1.5


def test_wheel_adds_the_model_offset_to_the_streamed_position():
    """A quirk of the wheel (1.1), kept visible: it reports position + the model's parent offset.

    Motive sends a zero offset for a body without a parent, so this only bites with a non-zero one.
    """
    motion = Motion()
    config = NatNetConfig(("omni",), 200.0, motion, up_axis="z", data_port=_free_udp_port(),
                          offsets=((0.1, -0.2, 0.3),))
    with ServerProcess(config) as server:
        src = make_source("optitrack", {"body": "omni", "port": server.command_port})
        try:
            time.sleep(0.3)
            frames = src.read_all()
            sent = server.snapshot()
        finally:
            src.close()
    shifted = [type(f)(f.body, f.capture_time_s, f.receive_time_s, f.position_m - [0.1, -0.2, 0.3], f.quaternion,
                       f.valid) for f in frames]
    errors = _match(shifted, sent, motion, 0)
    assert len(frames) > 40 and errors[:, 0].max() < 1e-5


def test_packet_layouts_have_the_natnet_sizes():
    # NAT_SERVERINFO (>= 3.0): 4 header + 256 name + 4 + 4 + 8 clock + 2 port + 1 flag + 4 group.
    info = server_info((3, 1), 1511, False, "239.255.42.99", 10_000_000)
    assert len(info) == 283 and info[:4] == bytes([1, 0, 23, 1]) and info[264:268] == bytes([3, 1, 0, 0])
    # A rigid body in a 3.1 frame is 38 bytes (id, 7 floats, error, int16 params); 4.1 adds byte counts.
    sample = BodySample(20, "omni", np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 0.0, 1.0]), True)
    f31 = frame_of_data((3, 1), 7, [sample], 1.0, 1, 2, 3)
    f41 = frame_of_data((4, 1), 7, [sample], 1.0, 1, 2, 3)
    header, count = 4, 4
    markerset = count + len(b"omni\0") + 4 + 4 * 12
    labeled = count + 4 * (4 + 12 + 4 + 2 + 4)
    tail = 8 + 8 + 24 + 2 + 4  # timecode, timestamp, 3 high-res stamps, params, end of data
    expected_31 = header + 4 + markerset + count + (count + 38) + count + labeled + count + count + tail
    assert len(f31) == expected_31
    assert len(f41) == expected_31 + 8 * 4 + 4 + 8  # 8 byte counts, the asset count, the precision stamp
    assert int.from_bytes(f31[2:4], "little") == len(f31) - 4
    # 4.0 model: markers' names follow; 4.1 also prefixes each dataset with its size.
    assert len(model_def((4, 1), ("omni",))) - len(model_def((4, 0), ("omni",))) == 2 * 4
    assert math.isclose(np.frombuffer(f31[4 + 4 + markerset + count + count + 4:][:12], "<f4")[2], 3.0)


def test_optitrack_multicast_on_loopback_needs_the_interface():
    """Motive's multicast (group 239.255.42.99) kept on lo (TTL 0): received when mocap.interface_ip names lo.

    With the default 0.0.0.0 the wheel joins the group on the interface of the route to it (here not
    lo), which is what a client on a dedicated mocap network card would also run into.
    """
    motion = Motion()
    config = NatNetConfig(BODIES, 200.0, motion, natnet_version=(4, 1), data_port=_free_udp_port(), multicast=True,
                          multicast_interface="127.0.0.1")
    with ServerProcess(config) as server:
        src = make_source("optitrack", {"body": "omni", "port": server.command_port, "up_axis": "y",
                                        "interface_ip": "127.0.0.1"})
        try:
            time.sleep(0.5)
            frames = src.read_all()
            sent = server.snapshot()
        finally:
            src.close()
    assert len(frames) >= 70 and all(f.valid for f in frames) and not server.errors
    errors = _match(frames, sent, motion, BODIES.index("omni"))
    assert errors[:, 0].max() < 1e-5 and errors[:, 1].max() < 1e-5


def test_close_returns_at_once_when_the_server_is_gone():
    server = ServerProcess(NatNetConfig(("omni",), data_port=_free_udp_port()))
    src = make_source("optitrack", {"body": "omni", "port": server.command_port})
    time.sleep(0.1)
    server.stop()  # Motive gone: the wheel's waitForNextFrame would block for ever
    time.sleep(0.1)
    t = time.monotonic()
    src.close()
    assert time.monotonic() - t < 0.5 and not src._thread.is_alive()


@pytest.mark.graph
def test_mocap_bridge_node_with_the_optitrack_source_publishes_odometry():
    """mocap_bridge (source optitrack, mocap.up_axis y) -> the wheel's NatNet client -> state/odometry."""
    pytest.importorskip("rclpy")
    from mocap_node_probe import odometry_from_mocap_node

    motion = Motion(radius_m=1.0, period_s=4.0, height_m=1.0, tilt_rad=0.2)
    with ServerProcess(NatNetConfig(BODIES, 200.0, motion, data_port=_free_udp_port())) as server:
        got, _ = odometry_from_mocap_node(["source:=optitrack", "time_mode:=realtime",
                                           f"mocap.port:={server.command_port}",
                                           "mocap.up_axis:='y'",  # quoted: YAML reads a bare y as true
                                           "mocap.body:=omni"])
    # On the circle at 1 m height (z up after the y-up conversion), within the observer's lag.
    for msg in got[-20:]:
        p = msg.pose.pose.position
        assert math.hypot(p.x, p.y) == pytest.approx(1.0, abs=0.05) and p.z == pytest.approx(1.0, abs=0.02)
