"""A small OptiTrack NatNet server streaming moving rigid bodies over UDP, for tests.

It speaks the part of NatNet (Motive's streaming protocol; UDP, little endian) that a NatNet client
such as libmotioncapture's ``optitrack`` backend uses:

* every message: ``uint16 message id``, ``uint16 payload bytes``, payload;
* command port (1510 by default): ``NAT_CONNECT`` (0) -> ``NAT_SERVERINFO`` (1): ``char[256]``
  application name, ``uint8[4]`` application version, ``uint8[4]`` NatNet version, and for NatNet
  >= 3 the high-resolution clock frequency ``uint64`` (ticks/s), the data port ``uint16``, the
  multicast flag ``uint8`` and the multicast group ``uint8[4]``;  ``NAT_REQUEST_MODELDEF`` (4) ->
  ``NAT_MODELDEF`` (5); ``NAT_KEEPALIVE`` (10) is accepted silently, ``NAT_DISCONNECT`` (9) drops the
  client, anything else -> ``NAT_UNRECOGNIZED_REQUEST`` (100);
* data port (1511 by default): ``NAT_FRAMEOFDATA`` (7) at ``rate_hz``, either unicast to every client
  that sent ``NAT_CONNECT`` (to the client's address, on the data port) or multicast to the group.

Layouts follow the NatNet version served (``natnet_version``, 3.0 to 4.1; 4.1 adds a byte count
after every count so that readers can skip what they do not know, and the asset section):

``NAT_MODELDEF``: ``int32`` dataset count; per dataset ``int32`` type (0 marker set, 1 rigid body)
[4.1: ``int32`` bytes]; a marker set is its name and ``int32`` count plus the marker names; a rigid
body is name, ``int32`` id, ``int32`` parent id (-1: none), ``3 x float32`` offset from the parent,
then (>= 3.0) ``int32`` marker count, the markers' ``3 x float32`` positions in the body frame,
``int32`` active labels, and (>= 4.0) the marker names.  Strings are NUL-terminated.

``NAT_FRAMEOFDATA``: ``int32`` frame number; marker sets (count [bytes], per set name, ``int32`` n,
``n x 3 x float32``); ``int32`` 0 "other" markers [bytes]; rigid bodies (count [bytes], per body
``int32`` id, ``3 x float32`` position, ``4 x float32`` quaternion **qx, qy, qz, qw**, ``float32``
mean marker error, ``int16`` params with bit 0 = tracking valid); ``int32`` 0 skeletons [bytes];
[4.1: ``int32`` 0 assets, bytes]; labeled markers (count [bytes], per marker ``int32`` id
(body id << 16 | member), ``3 x float32``, ``float32`` size, ``int16`` params, ``float32``
residual); ``int32`` 0 force plates [bytes]; ``int32`` 0 devices [bytes]; ``uint32`` timecode,
``uint32`` timecode sub-frame; ``float64`` timestamp (s since the server started); ``uint64``
camera mid-exposure, camera data received and transmit times in clock ticks; [4.1: ``uint32``
precision timestamp seconds and fraction]; ``int16`` frame params; ``int32`` 0 end of data.

Frame conventions are Motive's defaults: metres (``units='mm'`` scales by 1000) and **y up**
(``up_axis='y'``; ``'z'`` streams the z-up world as is).  The truth is generated in the stack's world
(z up) and mapped to the y-up system by the inverse of what ``clients.py`` applies (a rotation of
-90 deg about x, to the world and to the body frame), so a correct client recovers the truth.

A body that is not seen is sent with the tracking-valid bit clear and a zero pose (Motive's way:
``dropout_mode='untracked'``); ``dropout_mode='silence'`` sends no frames at all.

Motion: each body flies a horizontal circle (``radius_m``, ``period_s``) at ``height_m``, yawing once
per period and rolling +-``tilt_rad`` twice per period, so position and the full attitude change.
"""

from __future__ import annotations

import argparse
import collections
import math
import socket
import struct
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from omni_model.rotation import matrix_to_quat, quat_normalize
from omni_bringup.test_servers.process import ChildServer

NAT_CONNECT, NAT_SERVERINFO, NAT_REQUEST, NAT_RESPONSE = 0, 1, 2, 3
NAT_REQUEST_MODELDEF, NAT_MODELDEF, NAT_REQUEST_FRAMEOFDATA, NAT_FRAMEOFDATA = 4, 5, 6, 7
NAT_MESSAGESTRING, NAT_DISCONNECT, NAT_KEEPALIVE, NAT_UNRECOGNIZED_REQUEST = 8, 9, 10, 100
DATASET_MARKERSET, DATASET_RIGIDBODY = 0, 1
DEFAULT_COMMAND_PORT, DEFAULT_DATA_PORT = 1510, 1511
DEFAULT_MULTICAST_GROUP = "239.255.42.99"  # Motive's default multicast group
SUPPORTED_VERSIONS = ((3, 0), (3, 1), (4, 0), (4, 1))
HEADER = struct.Struct("<HH")

# z-up world of the stack -> y-up system: the inverse of clients._C_YUP (+90 deg about x).
_C_ZUP_TO_YUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

# Marker positions in the body frame (m): an asymmetric 4-marker tree, as Motive would define it.
MARKERS_BODY = ((0.1, 0.0, 0.0), (-0.05, 0.08, 0.0), (-0.05, -0.08, 0.0), (0.0, 0.0, 0.06))


@dataclass
class Motion:
    radius_m: float = 1.0
    period_s: float = 4.0
    height_m: float = 1.0
    tilt_rad: float = 0.2

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(position m, R body->world) in the stack's z-up world at time t."""
        w = 2.0 * math.pi / self.period_s
        p = np.array([self.radius_m * math.cos(w * t), self.radius_m * math.sin(w * t), self.height_m])
        c, s = math.cos(w * t), math.sin(w * t)
        yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        a = self.tilt_rad * math.sin(2.0 * w * t)
        ca, sa = math.cos(a), math.sin(a)
        roll = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
        return p, yaw @ roll


@dataclass
class NatNetConfig:
    bodies: tuple[str, ...] = ("omni",)
    rate_hz: float = 200.0
    motion: Motion = field(default_factory=Motion)
    natnet_version: tuple[int, int] = (3, 1)
    up_axis: str = "y"  # Motive's default
    units: str = "m"  # "m" | "mm"
    multicast: bool = False
    multicast_group: str = DEFAULT_MULTICAST_GROUP
    multicast_interface: str = "127.0.0.1"
    data_port: int = DEFAULT_DATA_PORT
    offsets: tuple[tuple[float, float, float], ...] = ()  # per body, the model's offset from its parent
    dropouts: tuple[tuple[float, float], ...] = ()  # (start, end) s after the first streamed frame
    dropout_mode: str = "untracked"  # "untracked" | "silence"
    clock_hz: int = 10_000_000  # high-resolution clock (Motive reports the host's performance counter)
    camera_latency_s: float = 0.004  # mid-exposure -> data received by Motive
    software_latency_s: float = 0.001  # data received -> transmitted

    def __post_init__(self) -> None:
        if tuple(self.natnet_version[:2]) not in SUPPORTED_VERSIONS:
            raise ValueError(f"natnet_version = {self.natnet_version}; supported: "
                             f"{', '.join('%d.%d' % v for v in SUPPORTED_VERSIONS)}")
        if self.up_axis not in ("y", "z"):
            raise ValueError(f"up_axis = {self.up_axis!r}; valid: y, z")
        if self.units not in ("m", "mm"):
            raise ValueError(f"units = {self.units!r}; valid: m, mm")
        if self.dropout_mode not in ("untracked", "silence"):
            raise ValueError(f"dropout_mode = {self.dropout_mode!r}; valid: untracked, silence")
        if not 1.0 <= self.rate_hz <= 2000.0:
            raise ValueError(f"rate_hz = {self.rate_hz}; valid: 1 to 2000")
        if not 0 <= self.data_port <= 65535:
            raise ValueError(f"data_port = {self.data_port}; valid: 0 to 65535")


def body_id(index: int) -> int:
    """Streaming id of the index-th body: 10, 20, ... (not the index, so a client must map ids to names)."""
    return 10 * (index + 1)


def body_pose(motion: Motion, index: int, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Truth (z-up world) of the index-th body: the same path, each body 0.37 s further along."""
    return motion.pose(t + 0.37 * index)


def message(message_id: int, payload: bytes) -> bytes:
    return HEADER.pack(message_id, len(payload)) + payload


def _cstr(text: str) -> bytes:
    return text.encode() + b"\0"


def _v41(version: tuple[int, int]) -> bool:
    """NatNet 4.1 and later put a byte count after each count (and describe datasets by size)."""
    return tuple(version[:2]) >= (4, 1)


def _section(version: tuple[int, int], count: int, body: bytes) -> bytes:
    return struct.pack("<i", count) + (struct.pack("<i", len(body)) if _v41(version) else b"") + body


def server_info(version: tuple[int, int], data_port: int, multicast: bool, group: str, clock_hz: int,
                app: str = "omni NatNet test server") -> bytes:
    v = tuple(version[:2]) + (0, 0)
    payload = app.encode()[:255].ljust(256, b"\0") + bytes([3, 1, 0, 0]) + bytes(v)
    if v[0] >= 3:
        payload += struct.pack("<QH?", clock_hz, data_port, multicast) + socket.inet_aton(group)
    return message(NAT_SERVERINFO, payload)


def model_def(version: tuple[int, int], bodies: tuple[str, ...], offsets=()) -> bytes:
    """``NAT_MODELDEF`` with a marker set and a rigid body (ids 1, 2, ...) per body."""
    datasets = []
    for i, name in enumerate(bodies):
        names = [f"Marker{k + 1}" for k in range(len(MARKERS_BODY))]
        markerset = _cstr(name) + struct.pack("<i", len(names)) + b"".join(_cstr(n) for n in names)
        datasets.append((DATASET_MARKERSET, markerset))
        off = offsets[i] if i < len(offsets) else (0.0, 0.0, 0.0)
        rb = _cstr(name) + struct.pack("<ii3f", body_id(i), -1, *off)
        if version[0] >= 3:
            rb += struct.pack("<i", len(MARKERS_BODY))
            rb += b"".join(struct.pack("<3f", *m) for m in MARKERS_BODY)
            rb += struct.pack(f"<{len(MARKERS_BODY)}i", *([0] * len(MARKERS_BODY)))  # passive: no active labels
            if version[0] >= 4:
                rb += b"".join(_cstr(n) for n in names)
        datasets.append((DATASET_RIGIDBODY, rb))
    out = struct.pack("<i", len(datasets))
    for kind, data in datasets:
        out += struct.pack("<i", kind) + (struct.pack("<i", len(data)) if _v41(version) else b"") + data
    return message(NAT_MODELDEF, out)


@dataclass
class BodySample:
    """One rigid body in one frame, in the system's frame and units."""

    body_id: int
    name: str
    position: np.ndarray
    quaternion_xyzw: np.ndarray
    tracked: bool
    mean_error: float = 0.0002


def frame_of_data(version: tuple[int, int], frame: int, bodies: list[BodySample], timestamp_s: float,
                  mid_exposure_ticks: int, received_ticks: int, transmit_ticks: int,
                  marker_scale: float = 1.0) -> bytes:
    """``NAT_FRAMEOFDATA`` (layout in the module docstring)."""
    markersets, labeled, rbs = b"", b"", b""
    for b in bodies:
        world = []
        if b.tracked:
            x, y, z, w = b.quaternion_xyzw
            r = _quat_xyzw_to_matrix(x, y, z, w)
            world = [b.position + r @ (np.asarray(m) * marker_scale) for m in MARKERS_BODY]
        else:
            world = [np.zeros(3)] * len(MARKERS_BODY)
        markersets += _cstr(b.name) + struct.pack("<i", len(world)) + b"".join(struct.pack("<3f", *m) for m in world)
        for k, m in enumerate(world):
            occluded = 0 if b.tracked else 0x01
            labeled += struct.pack("<i3ffhf", (b.body_id << 16) | (k + 1), *m, 0.014 * marker_scale,
                                   occluded | 0x04 | 0x08, 0.0002 * marker_scale)
        pos = b.position if b.tracked else np.zeros(3)
        quat = b.quaternion_xyzw if b.tracked else np.array([0.0, 0.0, 0.0, 1.0])
        rbs += struct.pack("<i3f4ffh", b.body_id, *pos, *quat, b.mean_error if b.tracked else 0.0,
                           0x01 if b.tracked else 0x00)
    out = struct.pack("<i", frame)
    out += _section(version, len(bodies), markersets)
    out += _section(version, 0, b"")  # "other" (unlabeled) markers: deprecated, none
    out += _section(version, len(bodies), rbs)
    out += _section(version, 0, b"")  # skeletons
    if _v41(version):
        out += _section(version, 0, b"")  # assets (Motive 3.1 / NatNet 4.1)
    out += _section(version, len(bodies) * len(MARKERS_BODY), labeled)
    out += _section(version, 0, b"")  # force plates
    out += _section(version, 0, b"")  # devices
    out += struct.pack("<II", 0, 0)  # SMPTE timecode, sub-frame (no timecode generator)
    out += struct.pack("<d", timestamp_s)
    out += struct.pack("<QQQ", mid_exposure_ticks, received_ticks, transmit_ticks)
    if _v41(version):
        t = max(0.0, timestamp_s)
        secs = int(t)
        out += struct.pack("<II", secs & 0xFFFFFFFF, int((t - secs) * 2**32) & 0xFFFFFFFF)
    out += struct.pack("<hi", 0, 0)  # frame params (not recording, models unchanged), end of data
    return message(NAT_FRAMEOFDATA, out)


def _quat_xyzw_to_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def to_system(p_world: np.ndarray, r_world: np.ndarray, up_axis: str, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Stack world (z up, m) -> the system's (position, quaternion x, y, z, w)."""
    p, r = np.asarray(p_world, dtype=float), np.asarray(r_world, dtype=float)
    if up_axis == "y":
        p = _C_ZUP_TO_YUP @ p
        r = _C_ZUP_TO_YUP @ r @ _C_ZUP_TO_YUP.T
    q = quat_normalize(matrix_to_quat(r))  # (w, x, y, z)
    return p * scale, np.array([q[1], q[2], q[3], q[0]])


@dataclass(frozen=True)
class SentFrame:
    send_time_s: float  # time.monotonic() just before sendto
    frame: int
    motion_time_s: float  # t of Motion.pose used
    tracked: bool


class NatNetTestServer:
    """Threads: one answers the command port, one streams frames; ``start()``, ``stop()``.

    ``command_port`` after start (0 asks for a free port).  ``sent`` keeps the last 2000 frames
    (send time, frame number, motion time) so tests can compare what a client reports with what was sent.
    """

    def __init__(self, config: NatNetConfig | None = None, host: str = "127.0.0.1",
                 command_port: int = DEFAULT_COMMAND_PORT) -> None:
        self.config = config or NatNetConfig()
        self.host = host
        self.command_port = command_port
        self.t0 = time.monotonic()
        self.frames_sent = 0
        self.connects = 0
        self.model_requests = 0
        self.clients: set[str] = set()  # client IPs that sent NAT_CONNECT (unicast destinations)
        self.sent: "collections.deque[SentFrame]" = collections.deque(maxlen=2000)
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._threads: list[threading.Thread] = []
        self._stream_t0: float | None = None

    @property
    def version(self) -> tuple[int, int]:
        return tuple(self.config.natnet_version[:2])

    def start(self) -> "NatNetTestServer":
        cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            cmd.bind((self.host, self.command_port))
        except OSError:
            cmd.close()
            raise
        cmd.settimeout(0.1)
        self._cmd = cmd
        self.command_port = cmd.getsockname()[1]
        data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if self.config.multicast:
            # Keep multicast on the chosen interface and on this host (TTL 0): nothing reaches a wire.
            interface = socket.inet_aton(self.config.multicast_interface)
            data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, interface)
            data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
            data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        # Source port is any free one: the data port itself is the client's to bind on this host.
        data.bind((self.host if not self.config.multicast else self.config.multicast_interface, 0))
        self._data = data
        for target, name in ((self._serve_commands, "natnet-cmd"), (self._stream, "natnet-data")):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0)
        for sock in (self._cmd, self._data):
            if sock is not None:
                sock.close()

    def __enter__(self) -> "NatNetTestServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _serve_commands(self) -> None:
        c = self.config
        while not self._stop.is_set():
            try:
                data, addr = self._cmd.recvfrom(65535)
            except socket.timeout:
                continue
            except OSError:
                return
            if len(data) < HEADER.size:
                continue
            message_id, _ = HEADER.unpack_from(data)
            reply = None
            if message_id == NAT_CONNECT:
                self.connects += 1
                with self._lock:
                    self.clients.add(addr[0])
                reply = server_info(self.version, c.data_port, c.multicast, c.multicast_group, c.clock_hz)
            elif message_id == NAT_REQUEST_MODELDEF:
                self.model_requests += 1
                reply = model_def(self.version, c.bodies, c.offsets)
            elif message_id == NAT_DISCONNECT:
                with self._lock:
                    self.clients.discard(addr[0])
            elif message_id == NAT_KEEPALIVE:
                pass
            else:
                reply = message(NAT_UNRECOGNIZED_REQUEST, b"")
            if reply is not None:
                try:
                    self._cmd.sendto(reply, addr)
                except OSError as error:
                    self.errors.append(f"reply to {addr}: {error}")

    def _in_dropout(self, t_stream: float) -> bool:
        return any(a <= t_stream < b for a, b in self.config.dropouts)

    def _stream(self) -> None:
        c = self.config
        scale = 1000.0 if c.units == "mm" else 1.0
        period = 1.0 / c.rate_hz
        next_t = time.monotonic()
        frame = 0
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                if c.multicast:
                    targets = [(c.multicast_group, c.data_port)]
                else:
                    targets = [(ip, c.data_port) for ip in self.clients]
            if targets and self._stream_t0 is None:
                self._stream_t0 = now  # dropouts count from the first frame a client could get
            if targets:
                frame += 1
                dropped = self._in_dropout(now - self._stream_t0)
                if not (dropped and c.dropout_mode == "silence"):
                    try:
                        self._send(frame, now, not dropped, scale, targets)
                    except Exception as error:  # keep streaming; tests see it in `errors`
                        self.errors.append(f"frame {frame}: {type(error).__name__}: {error}")
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -0.1:  # stalled (busy machine): skip ahead instead of bursting
                next_t = time.monotonic()
                delay = 0.0
            self._stop.wait(max(0.0, delay))

    def _send(self, frame: int, now: float, tracked: bool, scale: float, targets) -> None:
        c = self.config
        # Capture (mid-exposure) precedes transmission by the camera and software latencies.
        t_capture = now - self.t0 - c.camera_latency_s - c.software_latency_s
        samples = []
        for i, name in enumerate(c.bodies):
            p, q = to_system(*body_pose(c.motion, i, t_capture), c.up_axis, scale)
            samples.append(BodySample(body_id(i), name, p, q, tracked))
        # High-resolution stamps count from the host's boot, like Motive's performance counter (and are
        # never negative, whereas t_capture is for the first few ms after start).
        ticks = lambda t: int(round((self.t0 + t) * c.clock_hz))  # noqa: E731
        packet = frame_of_data(self.version, frame, samples, t_capture, ticks(t_capture),
                               ticks(t_capture + c.camera_latency_s), ticks(now - self.t0), scale)
        self.sent.append(SentFrame(time.monotonic(), frame, t_capture, tracked))  # before: a client may stamp first
        for target in targets:
            try:
                self._data.sendto(packet, target)
            except OSError as error:
                self.errors.append(f"frame {frame} to {target}: {error}")
        self.frames_sent += 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="natnet_test_server", description=__doc__.split("\n\n")[0])
    parser.add_argument("--host", default="127.0.0.1", help="address of the command port")
    parser.add_argument("--command-port", type=int, default=DEFAULT_COMMAND_PORT)
    parser.add_argument("--data-port", type=int, default=DEFAULT_DATA_PORT)
    parser.add_argument("--natnet-version", default="3.1", choices=["%d.%d" % v for v in SUPPORTED_VERSIONS])
    parser.add_argument("--body", action="append", default=None, help="body name (repeatable), default omni")
    parser.add_argument("--rate", type=float, default=200.0, help="Hz")
    parser.add_argument("--up-axis", choices=("y", "z"), default="y")
    parser.add_argument("--units", choices=("m", "mm"), default="m")
    parser.add_argument("--multicast", action="store_true",
                        help=f"stream to {DEFAULT_MULTICAST_GROUP} (TTL 0) instead of unicast")
    parser.add_argument("--multicast-interface", default="127.0.0.1")
    parser.add_argument("--radius", type=float, default=1.0, help="m")
    parser.add_argument("--period", type=float, default=4.0, help="s")
    parser.add_argument("--height", type=float, default=1.0, help="m")
    parser.add_argument("--dropout", action="append", default=[], metavar="START:END",
                        help="s after streaming starts; repeatable")
    parser.add_argument("--dropout-mode", choices=("untracked", "silence"), default="untracked")
    args = parser.parse_args(argv)
    try:
        dropouts = tuple(tuple(float(x) for x in d.split(":")) for d in args.dropout)
        if any(len(d) != 2 for d in dropouts):
            raise ValueError
    except ValueError:
        print(f"natnet_test_server: error: --dropout expects START:END seconds, got {args.dropout}", file=sys.stderr)
        return 2
    try:
        config = NatNetConfig(tuple(args.body or ["omni"]), args.rate, Motion(args.radius, args.period, args.height),
                              tuple(int(x) for x in args.natnet_version.split(".")), args.up_axis, args.units,
                              args.multicast, multicast_interface=args.multicast_interface, data_port=args.data_port,
                              dropouts=dropouts, dropout_mode=args.dropout_mode)
    except ValueError as error:
        print(f"natnet_test_server: error: {error}", file=sys.stderr)
        return 2
    server = NatNetTestServer(config, args.host, args.command_port)
    try:
        server.start()
    except OSError as error:
        print(f"natnet_test_server: error: cannot listen on {args.host}:{args.command_port}: {error.strerror}",
              file=sys.stderr)
        return 1
    mode = f"multicast {config.multicast_group}" if config.multicast else "unicast"
    print(f"natnet_test_server: NatNet {args.natnet_version}, {', '.join(config.bodies)} at {config.rate_hz:g} Hz, "
          f"commands on {args.host}:{server.command_port}, data {mode} port {config.data_port}", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0


def _serve_in_child(config: NatNetConfig, host: str, command_port: int, conn) -> None:
    """Child side of :class:`ServerProcess`: serve until told to stop, then hand back what was sent."""
    server = NatNetTestServer(config, host, command_port)
    try:
        server.start()
    except OSError as error:
        conn.send(("error", f"cannot listen on {host}:{command_port}: {error.strerror}"))
        return
    conn.send(("started", server.command_port, server.t0))
    while True:
        request = conn.recv()
        if request == "sent":
            conn.send((list(server.sent), server.frames_sent, server.connects, list(server.errors)))
        elif request == "stop":
            server.stop()
            conn.send((list(server.sent), server.frames_sent, server.connects, list(server.errors)))
            return


class ServerProcess(ChildServer):
    """A :class:`NatNetTestServer` in a child process (tests, tools).

    Why a process and not a thread: ``motioncapture.connect("optitrack", ...)`` (PyPI wheel 1.1) keeps
    Python's GIL while it waits for the server's ``NAT_SERVERINFO`` and ``NAT_MODELDEF`` replies, so a
    server thread in the client's process could never answer and both would hang.
    """

    fields = {"sent": list, "frames_sent": int, "connects": int, "errors": list}

    def __init__(self, config: NatNetConfig | None = None, host: str = "127.0.0.1", command_port: int = 0) -> None:
        self.config = config or NatNetConfig()
        super().__init__(_serve_in_child, (self.config, host, command_port), "natnet-test-server")

    @property
    def command_port(self) -> int:
        """The UDP command port the server listens on (1510 for Motive; 0 asked: a free one)."""
        return self.port


if __name__ == "__main__":
    sys.exit(main())
