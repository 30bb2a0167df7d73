"""VRPN through the real motioncapture wheel (libmotioncapture's VRPN backend) against our VRPN server.

The server (vrpn_test_server.ServerProcess, a child process: the wheel's connect keeps the GIL) answers
the client's UDP connection request by connecting back over TCP, describes its trackers ("other",
"omni": the target is not the first sender) and streams vrpn_Tracker Pos_Quat in metres, z up (VRPN's
convention; the stack's world too), keeping what it sent so every reported pose is checked.
"""

import threading
import time

import numpy as np
import pytest

from omni_mocap_bridge.clients import MocapError, make_source
from omni_bringup.test_servers.vrpn import ServerProcess, VrpnConfig, truth
from omni_model.rotation import rotation_angle

pytest.importorskip("motioncapture")

TRACKERS = ("other", "omni")


def _read(src, seconds):
    frames, t = [], time.monotonic()
    while time.monotonic() - t < seconds:
        frame = src.read(timeout_s=0.05)
        if frame is not None:
            frames.append(frame)
    return frames


def _errors(frames, sent, config, index):
    """Per frame: (position error m, attitude error rad, receive - send s) of the closest sent pose."""
    send_t = np.array([s[0] for s in sent])
    out = []
    for f in frames:
        # A wide window (0.5 s before, 0.2 s after receipt): a loaded machine can stall the reader or
        # the stamping server process for 0.1-0.25 s; within 0.7 s of the 4 s circle the closest sent
        # pose is still unique, and the delay is asserted separately.
        lo, hi = np.searchsorted(send_t, [f.receive_time_s - 0.5, f.receive_time_s + 0.2])
        best = None
        for send, motion_t in sent[lo:hi]:
            p, q = truth(config, index, motion_t)
            e = float(np.linalg.norm(f.position_m - p))
            if best is None or e < best[0]:
                best = (e, rotation_angle(f.quaternion, q), f.receive_time_s - send)
        assert best is not None, f"no sent pose before receipt at {f.receive_time_s}"
        out.append(best)
    return np.array(out)


def test_vrpn_tracker_by_name_poses_match_at_the_server_rate():
    config = VrpnConfig(TRACKERS, rate_hz=100.0)
    with ServerProcess(config) as server:
        src = make_source("vrpn", {"body": "omni", "port": server.port})
        try:
            frames = _read(src, 1.5)
            sent = server.snapshot()
        finally:
            src.close()
    assert not server.errors
    assert server.connects == 2  # our probe, then the wheel's client
    assert all(f.valid for f in frames)
    # one new pose per sent frame, none invented: ~150 in 1.5 s (a loaded machine may merge a few)
    assert 110 <= len(frames) <= 155
    dt = np.diff([f.receive_time_s for f in frames])
    assert np.median(dt) == pytest.approx(0.010, abs=0.002)
    err = _errors(frames, sent, config, TRACKERS.index("omni"))
    # the wheel keeps float32: ~1e-7 relative
    assert err[:, 0].max() < 1e-5
    assert err[:, 1].max() < 1e-5
    assert np.median(err[:, 2]) < 0.02  # the wheel polls every ~5 ms
    # the pose is omni's, not other's (0.37 s apart on the circle: ~0.57 m)
    assert np.linalg.norm(frames[-1].position_m - truth(config, 0, sent[-1][1])[0]) > 0.3


def test_vrpn_wheel_delivers_at_most_about_100_hz():
    # libmotioncapture's VRPN backend reports one pose per tracker per ~10 ms (measured: 99 of 205
    # sent at 200 Hz in 1 s), so a faster server loses poses; the newest one wins.
    config = VrpnConfig(("omni",), rate_hz=200.0)
    with ServerProcess(config) as server:
        src = make_source("vrpn", {"body": "omni", "port": server.port})
        try:
            frames = _read(src, 1.0)
            sent = server.snapshot()
        finally:
            src.close()
    assert len(sent) >= 170
    # The rate on the frames' own receive times: a count in the reader's wall window is not one (under
    # two busy loops a stalled reader drained 124 frames in its 1 s window).
    receive = np.array([f.receive_time_s for f in frames])
    rate_hz = (len(receive) - 1) / (receive[-1] - receive[0])
    assert len(frames) >= 50 and 50 <= rate_hz <= 115, (len(frames), rate_hz)
    assert _errors(frames, sent, config, 0)[:, 0].max() < 1e-5


def test_vrpn_y_up_server_converts_to_z_up():
    config = VrpnConfig(("omni",), rate_hz=100.0)
    with ServerProcess(config) as server:
        src = make_source("vrpn", {"body": "omni", "port": server.port, "up_axis": "y"})
        try:
            frames = _read(src, 0.3)
        finally:
            src.close()
    assert frames
    # The server's z (height 1 m) read as a y-up system's z becomes -y in the stack's frame.
    assert all(f.position_m[1] == pytest.approx(-1.0, abs=1e-6) for f in frames)


def test_vrpn_missing_body_names_the_trackers():
    with ServerProcess(VrpnConfig(TRACKERS)) as server:
        t = time.monotonic()
        with pytest.raises(MocapError, match=r"'drone' is not a tracker .* trackers: other, omni"):
            make_source("vrpn", {"body": "drone", "port": server.port, "timeout_s": 1.0})
        assert time.monotonic() - t < 1.5


def test_vrpn_no_server_fails_within_timeout_without_freezing():
    ticks = []
    stop = threading.Event()

    def tick():
        while not stop.is_set():
            ticks.append(time.monotonic())
            time.sleep(0.01)

    ticker = threading.Thread(target=tick, daemon=True)
    ticker.start()
    t = time.monotonic()
    try:
        with pytest.raises(MocapError, match="no VRPN server answers at 127.0.0.1:9"):
            make_source("vrpn", {"body": "omni", "port": 9, "timeout_s": 0.5})
    finally:
        stop.set()
        ticker.join(1.0)
    assert time.monotonic() - t < 1.5
    # the wheel's connect (which holds the GIL ~1 s with no server) was never called
    assert max(np.diff(ticks)) < 0.3
