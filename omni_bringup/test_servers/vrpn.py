"""A VRPN tracker server in pure Python, for tests of the ``motioncapture`` wheel's ``vrpn`` backend.

Wire exchange as the 1.1 wheel's VRPN client (VRPN 07.38 inside) behaves, observed with strace:

* ``connect("vrpn", {"hostname": "HOST:PORT"})`` does not dial TCP.  It opens a TCP listening
  socket on an ephemeral port and sends one UDP datagram, ``"<its address> <tcp port>\\0"``, to
  HOST:PORT (the server's "connection request" port, 3883 for real servers); the *server* then
  connects to that TCP port.  ``connect`` returns after ~1 s whether or not a server answered (it
  keeps asking from ``mainloop`` later): it does not block for ever.
* On the TCP connection each side sends its magic cookie first: ``"vrpn: ver. 07.38  0"`` (version,
  two spaces, log mode '0') zero-padded to 24 bytes.  Same major version is required; we send 07.35.
* Then messages: a 24-byte header of big-endian int32 ``length`` (header + payload, unpadded),
  ``sec``, ``usec``, ``sender``, ``type``, 4 bytes padding; the payload padded to 8 bytes.  System
  messages have negative types: -1 sender description, -2 type description (the ``sender`` field
  carries the id being described; payload int32 name length incl. NUL, then the name), -3 UDP
  description, -4 log description.  Application senders/types get ids 0, 1, ... .
* ``vrpn_Tracker Pos_Quat`` payload: int32 sensor, 4 bytes padding, position 3 x float64, quaternion
  4 x float64 (x, y, z, w), 64 bytes.  The wheel reports every sender name the server describes
  (except "VRPN Control") as a rigid body.

The server runs as a child process (:class:`ServerProcess`): keeps what it sent, what it received.
"""

from __future__ import annotations

import math
import select
import socket
import struct
import time
from dataclasses import dataclass

import numpy as np

from omni_bringup.test_servers.process import ChildServer

COOKIE = b"vrpn: ver. 07.35  0".ljust(24, b"\0")
HEADER = struct.Struct("!iiiii4x")  # length, sec, usec, sender, type; 8-byte aligned
SENDER_DESCRIPTION, TYPE_DESCRIPTION, UDP_DESCRIPTION, LOG_DESCRIPTION = -1, -2, -3, -4
POS_QUAT = "vrpn_Tracker Pos_Quat"
PING, PONG = "vrpn_Base ping_message", "vrpn_Base pong_message"
POS_QUAT_BODY = struct.Struct("!i4x3d4d")


@dataclass
class VrpnConfig:
    trackers: tuple[str, ...] = ("omni",)
    rate_hz: float = 100.0
    radius_m: float = 1.0
    period_s: float = 4.0
    height_m: float = 1.0
    tilt_rad: float = 0.2


def truth(config: VrpnConfig, index: int, t: float) -> tuple[np.ndarray, np.ndarray]:
    """(position m, quaternion (w, x, y, z)) of tracker ``index`` at t: z-up circle, yaw + roll wobble."""
    w = 2.0 * math.pi / config.period_s
    phase = w * (t + 0.37 * index)
    p = np.array([config.radius_m * math.cos(phase), config.radius_m * math.sin(phase), config.height_m])
    a = config.tilt_rad * math.sin(2.0 * phase)
    qz = np.array([math.cos(phase / 2), 0.0, 0.0, math.sin(phase / 2)])
    qx = np.array([math.cos(a / 2), math.sin(a / 2), 0.0, 0.0])
    # Hamilton product qz * qx (yaw then body roll)
    w1, x1, y1, z1 = qz
    w2, x2, y2, z2 = qx
    q = np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                  w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
    return p, q


def message(sender: int, kind: int, payload: bytes, now: float | None = None) -> bytes:
    now = time.time() if now is None else now
    sec = int(now)
    head = HEADER.pack(HEADER.size + len(payload), sec, int((now - sec) * 1e6), sender, kind)
    return head + payload + bytes(-len(payload) % 8)


def description(kind: int, which: int, name: str) -> bytes:
    data = name.encode() + b"\0"
    return message(which, kind, struct.pack("!i", len(data)) + data)


def pos_quat(sender: int, type_id: int, sensor: int, p, q_wxyz, now: float) -> bytes:
    w, x, y, z = q_wxyz
    return message(sender, type_id, POS_QUAT_BODY.pack(sensor, *p, x, y, z, w), now)


def parse_messages(buf: bytes) -> tuple[list[tuple[int, int, bytes]], bytes]:
    """Complete messages (sender, type, payload) in ``buf`` and the rest."""
    out = []
    while len(buf) >= HEADER.size:
        length, _, _, sender, kind = HEADER.unpack_from(buf)
        total = length + (-length % 8)
        if length < HEADER.size or len(buf) < total:
            break
        out.append((sender, kind, buf[HEADER.size:length]))
        buf = buf[total:]
    return out, buf


def _serve_in_child(config: VrpnConfig, host: str, port: int, conn) -> None:
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        udp.bind((host, port))
    except OSError as error:
        conn.send(("error", f"cannot bind UDP {host}:{port}: {error}"))
        return
    t0 = time.monotonic()
    conn.send(("started", udp.getsockname()[1], t0))
    sent: list[tuple[float, float]] = []  # (send monotonic, motion time)
    received: list[tuple[int, int, bytes]] = []
    requests: list[bytes] = []
    errors: list[str] = []
    tcp: socket.socket | None = None
    inbuf = b""
    period = 1.0 / config.rate_hz
    next_t = time.monotonic()
    connects = 0
    current_request = b""
    remote_types: dict[int, str] = {}
    remote_senders: dict[int, str] = {}
    try:
        while True:
            if conn.poll(0):
                request = conn.recv()
                conn.send((sent[-2000:], received, requests, connects, errors))
                if request == "stop":
                    return
            socks = [udp] + ([tcp] if tcp else [])
            timeout = max(0.0, min(next_t - time.monotonic(), 0.01)) if tcp else 0.01
            readable, _, _ = select.select(socks, [], [], timeout)
            if udp in readable:
                data, _ = udp.recvfrom(2048)
                requests.append(data)
                if data != current_request:  # the wheel repeats its request until connected: once per client
                    if tcp is not None:  # serve the newest client (a probe connects and leaves first)
                        tcp.close()
                        tcp = None
                    current_request = data
                    try:
                        client_host, client_port = data.rstrip(b"\0").decode().split()
                        tcp = socket.create_connection((client_host, int(client_port)), timeout=2.0)
                        tcp.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                        tcp.sendall(COOKIE)
                        cookie = b""
                        while len(cookie) < len(COOKIE):
                            chunk = tcp.recv(len(COOKIE) - len(cookie))
                            if not chunk:
                                raise OSError("client closed during the cookie exchange")
                            cookie += chunk
                        received.append((0, 0, cookie))
                        tcp.settimeout(None)
                        out = b"".join(description(SENDER_DESCRIPTION, i, n) for i, n in enumerate(config.trackers))
                        tcp.sendall(out + description(TYPE_DESCRIPTION, 0, POS_QUAT)
                                    + description(TYPE_DESCRIPTION, 1, PONG))
                        connects += 1
                        inbuf = b""
                        remote_types, remote_senders = {}, {}
                        next_t = time.monotonic()
                    except (OSError, ValueError) as error:
                        errors.append(f"connect back to {data!r}: {error}")
                        tcp = None
            if tcp is not None and tcp in readable:
                try:
                    chunk = tcp.recv(65536)
                except OSError:
                    chunk = b""
                if not chunk:
                    tcp.close()
                    tcp = None
                    continue
                msgs, inbuf = parse_messages(inbuf + chunk)
                received.extend(msgs)
                pongs = b""
                for sender, kind, payload in msgs:
                    if kind in (SENDER_DESCRIPTION, TYPE_DESCRIPTION) and len(payload) >= 4:
                        name = payload[4:4 + struct.unpack_from("!i", payload)[0]].rstrip(b"\0").decode(errors="replace")
                        (remote_senders if kind == SENDER_DESCRIPTION else remote_types)[sender] = name
                    elif remote_types.get(kind) == PING and remote_senders.get(sender) in config.trackers:
                        # vrpn_BaseClass pings each server object; answer as a VRPN server does
                        pongs += message(config.trackers.index(remote_senders[sender]), 1, b"")
                if pongs:
                    tcp.sendall(pongs)
            now = time.monotonic()
            if tcp is not None and now >= next_t:
                motion_t = now - t0
                wall = time.time()
                out = b""
                for i in range(len(config.trackers)):
                    p, q = truth(config, i, motion_t)
                    out += pos_quat(i, 0, 0, p, q, wall)
                try:
                    tcp.sendall(out)
                except OSError as error:
                    errors.append(f"send: {error}")
                    tcp.close()
                    tcp = None
                    continue
                sent.append((now, motion_t))
                next_t += period
                if next_t < now - period:  # fell behind: do not burst
                    next_t = now + period
    finally:
        if tcp is not None:
            tcp.close()
        udp.close()


class ServerProcess(ChildServer):
    """A VRPN tracker server in a child process (the wheel may hold the GIL inside its calls)."""

    fields = {"sent": list, "received": list, "requests": list, "connects": int, "errors": list}

    def __init__(self, config: VrpnConfig | None = None, host: str = "127.0.0.1", port: int = 0) -> None:
        self.config = config or VrpnConfig()
        super().__init__(_serve_in_child, (self.config, host, port), "vrpn-test-server")
