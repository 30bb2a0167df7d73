"""Qualisys through the real motioncapture wheel (Qualisys' C++ SDK inside) against our QTM RT test server.

The server runs in a child process (qtm_test_server.ServerProcess: the wheel's connect keeps the GIL
while it waits for QTM's replies) and logs the commands it receives and the frames it sends (send
time, motion time), so the protocol the SDK speaks is asserted and every pose is checked against the
truth.  What the wheel (1.1) does, measured here: TCP to ``port`` + 1 of its config, ``Version 1.19``,
``GetState``, ``GetParameters 6D`` (the pre-1.21 XML layout), ``StreamFrames AllFrames UDP:6734
6DEuler`` (QTM streams to the client's UDP port 6734), ``QTMVersion``; poses from the 6DEuler
component (degrees, R = Rx Ry Rz), millimetres divided by 1000, untracked (NaN) bodies left out.
"""

import math
import socket
import threading
import time

import numpy as np
import pytest

from omni_mocap_bridge.clients import QUALISYS_UDP_PORT, MocapError, MotionCaptureLibSource, SourceOptions, make_source
from omni_bringup.test_servers.qtm import Motion, ServerConfig, ServerProcess
from omni_model.rotation import matrix_to_quat, quat_to_matrix, rotation_angle

pytest.importorskip("motioncapture")

BODIES = ("other", "omni")  # the target is not the first body


@pytest.fixture(autouse=True)
def _udp_port_free():
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("0.0.0.0", QUALISYS_UDP_PORT))
    except OSError:
        pytest.skip(f"UDP {QUALISYS_UDP_PORT} in use on this host (another Qualisys client)")


def _errors(frames, sent, motion):
    """Per valid frame: (position error m, attitude error rad, receive - send s) against the best sent frame.

    Frames come as UDP datagrams and the SDK hands over the next one queued, so a frame is matched to the
    sent frame (stamped up to 0.5 s before, or 0.2 s after -- the server process may stamp late -- its
    receipt) whose position is closest.
    """
    send_t = np.array([s.send_time_s for s in sent])
    out = []
    for f in frames:
        # A wide window (0.5 s before, 0.2 s after receipt): a loaded machine can stall the reader or
        # the stamping server process for 0.1-0.25 s; within 0.7 s of the 4 s circle the closest sent
        # pose is still unique, and the delay is asserted separately.
        lo, hi = np.searchsorted(send_t, [f.receive_time_s - 0.5, f.receive_time_s + 0.2])
        best = None
        for s in sent[lo:hi]:
            if not s.tracked:
                continue
            p, r = motion.pose(s.motion_time_s)
            e = float(np.linalg.norm(f.position_m - p))
            if best is None or e < best[0]:
                best = (e, rotation_angle(f.quaternion, matrix_to_quat(r)), f.receive_time_s - s.send_time_s)
        assert best is not None, f"no tracked sent frame near receipt at {f.receive_time_s}"
        out.append(best)
    return np.array(out)


def test_qualisys_wheel_at_200hz_matches_the_server_and_survives_a_half_second_dropout():
    # Tilted so that all three Euler angles move: decoding them in the wrong order (Rz Ry Rx) would
    # be up to 0.64 rad off on this path, not 1e-4.
    motion = Motion(radius_m=1.0, period_s=4.0, height_m=1.0, tilt_rad=0.3)
    with ServerProcess(ServerConfig(BODIES, 200.0, motion, dropouts=((1.0, 1.5),))) as server:
        src = make_source("qualisys", {"body": "omni", "port": server.port})
        # The same server through qtm-rt at the same time: its 6D matrix (column by column) path.
        qtm = make_source("qtm", {"body": "omni", "port": server.port}) if _has_qtm_rt() else None
        try:
            t_start = time.monotonic()
            frames = []
            while time.monotonic() - t_start < 2.5:
                frame = src.read(timeout_s=0.05)
                if frame is not None:
                    frames.append(frame)
            qtm_frames = qtm.read_all() if qtm is not None else []
            # After both clients' last frames: a frame qtm-rt's thread received after the snapshot had
            # no sent record to match (1.6-3.2 cm off its predecessor on a loaded machine).
            sent = server.snapshot()
        finally:
            src.close()
            if qtm is not None:
                qtm.close()
        by_client = {}
        for _, client, command in server.commands:
            by_client.setdefault(client, []).append(command)
    assert not server.errors
    # Our probe (client 1) then the SDK (client 2), then qtm-rt.
    assert by_client[1] == ["Version 1.19", "GetParameters 6D"]
    assert by_client[2] == ["Version 1.19", "GetState", "GetParameters 6D",
                            f"StreamFrames AllFrames UDP:{QUALISYS_UDP_PORT} 6DEuler", "QTMVersion"]
    valid = [f for f in frames if f.valid]
    invalid = [f for f in frames if not f.valid]
    # ~200 Hz for 2.5 s, ~0.5 s of it NaN (QTM's "not seen"; the wheel leaves the body out -> invalid).
    assert 420 <= len(frames) <= 510
    assert 80 <= len(invalid) <= 105
    assert all(np.all(np.isnan(f.position_m)) for f in invalid)
    dt = np.diff([f.receive_time_s for f in valid])
    assert np.median(dt) == pytest.approx(0.005, abs=0.0007)
    # The dropout is one block in the middle and valid frames resume after it.
    first_bad = frames.index(invalid[0])
    last_bad = frames.index(invalid[-1])
    assert last_bad - first_bad + 1 == len(invalid) and len(frames) - last_bad > 150
    # Poses: mm -> m and the Euler angles -> quaternion are right to float32 precision.
    err = _errors(valid, sent, motion)
    assert err[:, 0].max() < 2e-5 and err[:, 1].max() < 1e-4
    assert np.median(err[:, 2]) < 0.003  # received within a few ms of sending (localhost UDP)
    # The body really was tilted (body z 0.30..0.33 rad off world z) as well as yawing.
    tilt = [math.acos(min(1.0, quat_to_matrix(f.quaternion)[2, 2])) for f in valid]
    assert min(tilt) > 0.29 and max(tilt) < 0.345
    if qtm is not None:
        qv = [f for f in qtm_frames if f.valid]
        assert len(qv) > 300
        q_err = _errors(qv, sent, motion)
        assert q_err[:, 0].max() < 2e-5 and q_err[:, 1].max() < 1e-4


def _has_qtm_rt() -> bool:
    try:
        import qtm_rt  # noqa: F401
    except ImportError:
        return False
    return True


def test_qualisys_silence_does_not_hold_the_gil_and_close_wakes_the_reader():
    config = ServerConfig(("omni",), 200.0, dropouts=((0.3, 0.8), (1.2, 30.0)), dropout_mode="silence")
    with ServerProcess(config) as server:
        src = make_source("qualisys", {"body": "omni", "port": server.port})
        ticks = []
        stop = threading.Event()

        def ticker():
            while not stop.is_set():
                ticks.append(time.monotonic())
                time.sleep(0.005)

        thread = threading.Thread(target=ticker, daemon=True)
        thread.start()
        try:
            time.sleep(1.4)  # into the long silence: the reader is waiting inside the wheel
            frames = src.read_all()
            t_close = time.monotonic()
            src.close()
            close_s = time.monotonic() - t_close
        finally:
            stop.set()
            thread.join(1.0)
            src.close()
    times = np.array([f.receive_time_s for f in frames])
    gaps = np.diff(times)
    i = int(gaps.argmax())
    assert gaps[i] == pytest.approx(0.5, abs=0.08)  # nothing at all for 0.5 s, then frames again
    assert times[-1] - times[i + 1] > 0.2
    # Other Python threads ran during the silence (waitForNextFrame releases the GIL).
    t = np.array(ticks)
    inside = np.count_nonzero((t > times[i] + 0.05) & (t < times[i + 1] - 0.05))
    assert inside > 0.5 * (gaps[i] - 0.1) / 0.006
    # close() in the silence: the datagram to UDP 6734 wakes the reader, which ends.
    assert close_s < 0.5 and not src._thread.is_alive()


def test_qualisys_config_missing_body_no_server_and_silent_server_are_named():
    # Our port is QTM's RT (little-endian) port as for qtm-rt; the wheel wants the base port below it.
    config = MotionCaptureLibSource("qualisys", SourceOptions(host="qtm.local", port=22223))._config()
    assert config == {"hostname": "qtm.local", "port": "22222", "enable_pointcloud": "0"}
    with ServerProcess(ServerConfig(("drone_a", "drone_b"))) as server:
        port = server.port
        with pytest.raises(MocapError, match=rf"rigid body 'omni' is not in the 6D settings of QTM at "
                                             rf"127.0.0.1:{port}; bodies: drone_a, drone_b"):
            make_source("qualisys", {"body": "omni", "port": port})
        # UDP 6734 taken (another client of the wheel on this host): named, not "Error connecting QTM".
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
            busy.bind(("0.0.0.0", QUALISYS_UDP_PORT))
            with pytest.raises(MocapError, match=rf"UDP port {QUALISYS_UDP_PORT}.*in use"):
                make_source("qualisys", {"body": "drone_a", "port": port})
    with pytest.raises(MocapError, match=rf"no QTM RT server answers at 127.0.0.1:{port}: .*refused"):
        make_source("qualisys", {"body": "omni", "port": port, "timeout_s": 1.0})
    # A port that accepts but never answers (the wheel alone would wait for ever, GIL held).
    with socket.socket() as mute:
        mute.bind(("127.0.0.1", 0))
        mute.listen()
        t0 = time.monotonic()
        with pytest.raises(MocapError, match=rf"no QTM RT server answers at 127.0.0.1:{mute.getsockname()[1]}: "
                                             r"timed out \(timeout 0.5 s\)"):
            make_source("qualisys", {"body": "omni", "port": mute.getsockname()[1], "timeout_s": 0.5})
        assert time.monotonic() - t0 < 1.5


def test_qtm_gone_stops_the_sdk_spinning_and_the_source_reconnects():
    """QTM closing the connection leaves the SDK retrying a read at end-of-file for ever (about half
    a core here, never returning); the source's watch must stop that, report it and reconnect."""
    import resource

    def cpu_s():
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime

    server = ServerProcess(ServerConfig(("omni",), 200.0))
    port = server.port
    src = make_source("qualisys", {"body": "omni", "port": port})
    try:
        time.sleep(0.3)
        assert len(src.read_all()) > 30
        server.stop()  # QTM goes away
        time.sleep(0.4)
        assert f"connection to QTM at qualisys://127.0.0.1:{port} lost; reconnecting" in src.last_error
        c0 = cpu_s()
        time.sleep(1.0)
        assert cpu_s() - c0 < 0.1  # the reader waits (and retries every 0.5 s), it does not spin
        assert src._thread.is_alive() and src.reconnects == 0
        server = ServerProcess(ServerConfig(("omni",), 200.0), port=port)  # back on the same port
        deadline = time.monotonic() + 4.0
        while src.reconnects == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        src.read_all()
        time.sleep(0.3)
        frames = src.read_all()
        assert src.reconnects == 1 and src.last_error == ""
        assert len(frames) > 40 and all(f.valid for f in frames)
        server.stop()  # and away again: close() must still end the reader at once
        time.sleep(0.3)
        t0 = time.monotonic()
        src.close()
        assert time.monotonic() - t0 < 0.5 and not src._thread.is_alive()
    finally:
        src.close()
        server.stop()
