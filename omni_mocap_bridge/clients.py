"""Real motion-capture sources for ``mocap_bridge``: the ``motioncapture`` library and ``qtm-rt``.

``make_source(kind, options)`` returns an opened :class:`MocapSource`; ``read(timeout_s)`` gives the
next :class:`MocapFrame` of the configured body, in the stack's frame (world z-up, metres,
quaternion (w, x, y, z) body -> world) whatever the system's up axis and units.

Kinds and what ``capture_time_s`` is (all on this host's ``time.monotonic()`` clock):

* ``qtm`` -- Qualisys through ``qtm-rt`` (TCP, default port 22223, 6D component).  QTM stamps every
  frame with its camera clock (microseconds); the source maps it to the host clock with the offset of
  the least-delayed frame seen (``offset = min(receive - qtm_time)``, allowed to grow by 10 ppm to
  follow clock drift), so ``capture_time_s`` is the capture instant, not the arrival.  Positions
  arrive in millimetres (``units`` default ``mm``); rotation is a 3x3 matrix stored column by column.
  A body QTM does not see comes as NaN: ``valid`` is False.  A lost connection is re-opened every
  0.5 s (``reconnects`` counts it); frames resume on their own.
* ``vicon``, ``qualisys``, ``optitrack``, ``vrpn``, ``mock`` -- the ``motioncapture`` library
  (libmotioncapture).  Its Python binding (1.1) exposes no frame timestamp, so ``capture_time_s`` is
  the receive time minus ``latency_s`` (set it to the system's known latency, e.g. 0.5 ms for
  OptiTrack at 120 fps).  A body missing from a frame gives ``valid`` False.  ``mock`` streams the
  static poses given in ``rigid_bodies`` ("name(x,y,z,qw,qx,qy,qz)") -- plumbing only.
* ``optitrack`` as the 1.1 wheel behaves (measured against natnet_test_server, tests/protocol/test_mocap_natnet.py):
  config keys ``hostname`` (numeric IPv4 only: we resolve ``host`` first), ``port_command`` (``port``,
  default 1510) and ``interface_ip`` (multicast join, default 0.0.0.0).  It sends NAT_CONNECT and
  NAT_REQUEST_MODELDEF from an ephemeral port, reads the NatNet version, data port and unicast/multicast
  flag from NAT_SERVERINFO (NatNet 3.0, 3.1, 4.0 and 4.1 frames parse), then binds 0.0.0.0:<data port>
  (SO_REUSEADDR) and, if multicast, joins the group; no keep-alives.  Positions and quaternions pass
  through untouched (so ``up_axis``/``units`` are ours to set: Motive's defaults are y up, metres); a
  body whose tracking-valid bit is clear is left out of the frame (``valid`` False here); the reported
  position is the streamed one *plus the model's parent offset* (zero for Motive's top-level bodies).
  ``connect`` waits for the server's replies with no timeout while holding the GIL, so this source first
  asks for NAT_SERVERINFO itself (``timeout_s``) and raises MocapError instead of freezing the process.
  ``waitForNextFrame`` has no timeout either: ``close()`` wakes the reader with a 4-byte datagram to
  127.0.0.1:<data port> (the wheel skips packets of <= 4 bytes).  Multicast: set ``interface_ip`` to
  the address of the interface Motive's group arrives on when that is not the one of the route to the
  group.  (With the ``mock`` backend a reader thread still inside ``waitForNextFrame`` at interpreter
  exit aborts the process, "terminate called without an active exception": close sources first.)

* ``qualisys`` as the 1.1 wheel behaves (Qualisys' C++ SDK; measured against qtm_test_server,
  tests/protocol/test_mocap_qualisys_wheel.py): our ``port`` is QTM's RT port as for ``qtm`` (default 22223);
  the wheel's config wants the *base* port (``port`` = ours - 1, its default 22222) and connects to
  base + 1 ("host:port" in ``hostname`` is looked up as a name: "Error connecting QTM" at once).
  Host names resolve.  It sends ``Version 1.19``, ``GetState``, ``GetParameters 6D`` (the pre-1.21 XML
  layout: Bodies, Body/Name, RGBColor, Point), ``StreamFrames AllFrames UDP:6734 [3DNoLabels]
  6DEuler`` and ``QTMVersion``: QTM streams to UDP port 6734 of this host, always that port (one such
  client per host; a firewall must let QTM's datagrams in).  Key ``enable_pointcloud`` (so spelt in
  the wheel; libmotioncapture's source reads ``enable_pointclout``, which the wheel ignores) is set
  "0": no unlabelled markers in each frame.  Poses come from the 6DEuler component: mm / 1000 and
  R = Rx(a1) Ry(a2) Rz(a3) in degrees, i.e. QTM's default Euler definition (rotated axes x, y, z):
  with other Euler settings in QTM the attitude is wrong.  ``units`` stays m (the wheel divides).
  A NaN body is left out of the frame (``valid`` False).  ``connect`` waits for each reply with no
  timeout, GIL held, so this source first does the handshake itself (RT welcome, ``Version 1.19``,
  ``GetParameters 6D``: the body must be in the 6D settings) within ``timeout_s`` and checks that
  UDP 6734 is free.  ``waitForNextFrame`` releases the GIL but has no timeout: ``close()`` wakes it
  with a data packet of no components to 127.0.0.1:6734.  When QTM closes the connection the SDK
  retries reading the TCP socket at end-of-file for ever (half a core to a core, never returning):
  a watch polls that socket (found through /proc: Linux) every 0.1 s and on end-of-file puts a
  never-readable, non-blocking UDP socket on its descriptor (dup2), wakes the reader, drops the
  wheel's client and connects again every 0.5 s (``reconnects``, ``last_error``).

* ``vrpn`` as the 1.1 wheel behaves (VRPN 07.38; measured against vrpn_test_server, tests/protocol/test_mocap_vrpn.py):
  config ``hostname`` "host[:port]" (port default 3883).  The client does not dial TCP: it sends
  "<address> <tcp port>\\0" by UDP to the server's port and the server connects back; cookies
  "vrpn: ver. 07.xx  0" (24 bytes) are exchanged; every tracker (sender) name the server describes,
  but "VRPN Control", becomes a body.  Poses pass through (VRPN: metres, z up).  With no server
  ``connect`` holds the GIL ~1 s and then reports no bodies, so this source does the handshake first
  (``timeout_s``) and checks the body among the server's trackers.  ``waitForNextFrame`` returns every
  ~5 ms with only the bodies updated since the last call: other waits are skipped, not invalid
  frames; at most ~100 poses/s per body come through (a faster server loses poses).

Axes: ``up_axis='y'`` (OptiTrack Motive's default) converts a right-handed y-up frame to z-up by the
rotation of +90 deg about x, applied to the world and to the body frame (bodies defined level in the
y-up system are level here): p_z = (x, -z, y), R_z = C R_y C^T.

Errors raise :class:`MocapError` (a ValueError) naming the kind, host, port or body: a server that
cannot be reached, a body not in the stream (with the bodies that are), an unknown option.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import os
import queue
import select
import socket
import struct
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from omni_model.params import spec, validate
from omni_model.rotation import matrix_to_quat, quat_multiply, quat_normalize

KINDS = ("qtm", "vicon", "qualisys", "optitrack", "vrpn", "mock")
SOURCES = KINDS  # the names mocap_bridge offers for its ``source`` parameter besides "topic"
LIBMOTIONCAPTURE_KINDS = ("vicon", "qualisys", "optitrack", "vrpn", "mock")
DEFAULT_PORTS = {"qtm": 22223, "optitrack": 1510, "qualisys": 22223}
QUALISYS_UDP_PORT = 6734  # where the wheel's Qualisys SDK always has QTM stream (StreamFrames ... UDP:6734)

# +90 deg about x: y-up -> z-up.
_C_YUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_Q_YUP = np.array([math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0])


class MocapError(ValueError):
    """A motion-capture source cannot deliver; the message names kind, host, port or body."""


@dataclass(frozen=True)
class SourceOptions:
    """Parameters of a motion-capture source (ROS parameters of mocap_bridge with the ``mocap.`` prefix)."""

    body: str = spec("rigid-body name in the motion-capture system", "", default="omni")
    host: str = spec("host of the motion-capture server", "", default="127.0.0.1")
    port: int = spec("port (0 = the kind's default: QTM 22223)", "", 0, 65535, default=0)
    up_axis: str = spec("up axis of the system's frame: z or y", "", default="z")
    units: str = spec("position units of the system: m or mm ('' = the kind's: QTM mm, others m)", "",
                      default="")
    timeout_s: float = spec("connect / first-frame / body-presence timeout", "s", 0.0, 60.0,
                            exclusive_minimum=True, default=3.0)
    latency_s: float = spec("subtracted from receive times where the system gives no capture time", "s",
                            0.0, 1.0, default=0.0)
    qtm_version: str = spec("QTM RT protocol version requested", "", default="1.25")
    interface_ip: str = spec("optitrack multicast: address of the local interface to join the group on "
                             "(0.0.0.0 = the interface of the route to the group)", "", default="0.0.0.0")
    rigid_bodies: str = spec("mock backend: 'name(x,y,z,qw,qx,qy,qz)' list", "", default="")
    frequency_hz: float = spec("mock backend: frame rate", "Hz", 1.0, 10000.0, default=200.0)

    def __post_init__(self) -> None:
        if self.up_axis not in ("z", "y"):
            raise MocapError(f"mocap.up_axis = {self.up_axis!r}; valid: z, y")
        if self.units not in ("", "m", "mm"):
            raise MocapError(f"mocap.units = {self.units!r}; valid: m, mm")
        if not self.body:
            raise MocapError("mocap.body is empty; give the rigid-body name")
        validate(self, "mocap.")


@dataclass(frozen=True)
class MocapFrame:
    body: str
    capture_time_s: float
    receive_time_s: float
    position_m: np.ndarray
    quaternion: np.ndarray
    valid: bool
    frame_number: int = 0


def convert_pose(position, rotation_matrix, up_axis: str = "z", scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """System pose -> (position m z-up, quaternion (w,x,y,z) body->world z-up)."""
    p = np.asarray(position, dtype=float) * scale
    r = np.asarray(rotation_matrix, dtype=float)
    if up_axis == "y":
        p = _C_YUP @ p
        r = _C_YUP @ r @ _C_YUP.T
    return p, quat_normalize(matrix_to_quat(r))


def convert_quaternion(position, quaternion_wxyz, up_axis: str = "z", scale: float = 1.0):
    """As :func:`convert_pose` for a quaternion input."""
    p = np.asarray(position, dtype=float) * scale
    q = quat_normalize(np.asarray(quaternion_wxyz, dtype=float))
    if up_axis == "y":
        p = _C_YUP @ p
        q = quat_multiply(quat_multiply(_Q_YUP, q), _Q_YUP * np.array([1.0, -1.0, -1.0, -1.0]))
    return p, quat_normalize(q)


class MocapSource:
    """Base: a background thread fills a queue; ``read`` pops from it."""

    kind = ""

    def __init__(self, options: SourceOptions) -> None:
        self.options = options
        self.frames = 0
        self.invalid_frames = 0
        self.reconnects = 0
        self.last_error = ""
        self._queue: "queue.Queue[MocapFrame]" = queue.Queue(maxsize=1000)
        self._stop = threading.Event()
        self._opened = threading.Event()
        self._open_error: BaseException | None = None
        self._thread: threading.Thread | None = None

    @property
    def where(self) -> str:
        o = self.options
        port = o.port or DEFAULT_PORTS.get(self.kind, 0)
        return f"{self.kind}://{o.host}" + (f":{port}" if port else "")

    def open(self) -> "MocapSource":
        self._thread = threading.Thread(target=self._run, name=f"mocap-{self.kind}", daemon=True)
        self._thread.start()
        if not self._opened.wait(self.options.timeout_s + 2.0):
            self.close()
            raise MocapError(f"{self.where}: no frame within {self.options.timeout_s:g} s")
        if self._open_error is not None:
            self.close()
            raise self._open_error
        return self

    def _fail_open(self, error: BaseException) -> None:
        self._open_error = error
        self._opened.set()

    def _put(self, frame: MocapFrame) -> None:
        self.frames += 1
        if not frame.valid:
            self.invalid_frames += 1
        try:
            self._queue.put_nowait(frame)
        except queue.Full:  # a reader that stalls loses the oldest frames, never blocks the client
            try:
                self._queue.get_nowait()
            except queue.Empty:
                pass
            self._queue.put_nowait(frame)

    def read(self, timeout_s: float = 0.0) -> MocapFrame | None:
        """The next frame, or None if none arrived within ``timeout_s``."""
        try:
            return self._queue.get(timeout=timeout_s) if timeout_s > 0 else self._queue.get_nowait()
        except queue.Empty:
            return None

    def read_all(self) -> list[MocapFrame]:
        out = []
        while True:
            frame = self.read()
            if frame is None:
                return out
            out.append(frame)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(3.0)

    def _run(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def __enter__(self) -> "MocapSource":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class QtmSource(MocapSource):
    """Qualisys QTM through qtm-rt (module docstring)."""

    kind = "qtm"

    def __init__(self, options: SourceOptions) -> None:
        super().__init__(options)
        self.scale = 1e-3 if (options.units or "mm") == "mm" else 1.0
        self._offset: float | None = None
        self._offset_t = 0.0
        self._index: int | None = None
        self._body_names: list[str] = []

    def _run(self) -> None:
        try:
            import qtm_rt
        except ImportError:
            self._fail_open(MocapError("qtm source needs the qtm-rt package (pip install qtm-rt)"))
            return
        loop = asyncio.new_event_loop()
        try:
            loop.run_until_complete(self._main(qtm_rt))
        except BaseException as error:  # never let the thread die silently
            self.last_error = str(error)
            if not self._opened.is_set():
                self._fail_open(MocapError(f"{self.where}: {error}"))
        finally:
            loop.close()

    async def _connect(self, qtm_rt: Any, first: bool):
        o = self.options
        port = o.port or DEFAULT_PORTS["qtm"]
        lost = asyncio.Event()
        conn = await qtm_rt.connect(o.host, port, version=o.qtm_version, timeout=o.timeout_s,
                                    on_disconnect=lambda *_: lost.set())
        if conn is None:
            raise MocapError(f"cannot connect to QTM at {o.host}:{port} (connection refused, host unreachable "
                             f"or no QTM RT server there)")
        xml = await conn.get_parameters(parameters=["6d"])
        names = [el.text or "" for el in ET.fromstring(xml).findall(".//The_6D/Body/Name")]
        self._body_names = names
        if o.body not in names:
            conn.disconnect()
            raise MocapError(f"rigid body {o.body!r} is not in the 6D stream of QTM at {o.host}:{port}; "
                             f"bodies: {', '.join(names) or '(none)'}")
        self._index = names.index(o.body)
        await conn.stream_frames(components=["6d"], on_packet=self._on_packet)
        return conn, lost

    async def _main(self, qtm_rt: Any) -> None:
        try:
            conn, lost = await self._connect(qtm_rt, True)
        except MocapError as error:
            self._fail_open(error)
            return
        except (OSError, asyncio.TimeoutError) as error:
            self._fail_open(MocapError(f"{self.where}: {error or 'timeout'}"))
            return
        while not self._stop.is_set():
            while not self._stop.is_set() and not lost.is_set():
                await asyncio.sleep(0.05)
            if self._stop.is_set():
                break
            # Connection lost: try again every 0.5 s until it comes back or we are closed.
            self.last_error = f"connection to QTM at {self.where} lost; reconnecting"
            while not self._stop.is_set():
                await asyncio.sleep(0.5)
                try:
                    conn, lost = await self._connect(qtm_rt, False)
                    self.reconnects += 1
                    self.last_error = ""
                    break
                except (MocapError, OSError, asyncio.TimeoutError) as error:
                    self.last_error = str(error)
        try:
            await conn.stream_frames_stop()
        except Exception:
            pass
        conn.disconnect()

    def _capture_time(self, receive: float, qtm_us: int) -> float:
        qtm_s = qtm_us * 1e-6
        candidate = receive - qtm_s
        if self._offset is None:
            self._offset = candidate
        else:
            # Least-delayed frame wins; let the offset grow 10 ppm of elapsed time (clock drift).
            self._offset = min(self._offset + 1e-5 * max(0.0, receive - self._offset_t), candidate)
        self._offset_t = receive
        return qtm_s + self._offset

    def _on_packet(self, packet: Any) -> None:
        receive = time.monotonic()
        got = packet.get_6d()
        if got is None:
            return
        _, bodies = got
        if self._index is None or self._index >= len(bodies):
            return
        position, rotation = bodies[self._index]
        values = list(position) + list(rotation.matrix)
        t_cap = self._capture_time(receive, int(packet.timestamp))
        if not all(math.isfinite(v) for v in values):
            frame = MocapFrame(self.options.body, t_cap, receive, np.full(3, np.nan), np.full(4, np.nan), False,
                               int(packet.framenumber))
        else:
            r = np.array(rotation.matrix, dtype=float).reshape(3, 3).T  # stored column by column
            p, q = convert_pose(position, r, self.options.up_axis, self.scale)
            frame = MocapFrame(self.options.body, t_cap, receive, p, q, True, int(packet.framenumber))
        self._put(frame)
        self._opened.set()


def _qtm_wake(port: int = QUALISYS_UDP_PORT) -> None:
    """A data packet with no components to the wheel's UDP port: its waitForNextFrame returns."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.sendto(struct.pack("<IIqII", 24, 3, 0, 0, 0), ("127.0.0.1", port))
    except OSError:
        pass


def _stream_fds_to(peer: tuple[str, int]) -> set[int]:
    """This process's descriptors of TCP (IPv4) sockets connected to ``peer`` (Linux /proc; else empty).

    Read from /proc only: wrapping another library's descriptors in socket objects could change their
    blocking mode (socket.setdefaulttimeout).
    """
    try:
        packed = socket.inet_aton(peer[0])
        remote = f"{struct.unpack('<I', packed)[0]:08X}:{peer[1]:04X}"  # /proc/net/tcp: host-order hex
        with open("/proc/self/net/tcp") as table:
            inodes = {fields[9] for fields in (line.split() for line in list(table)[1:])
                      if len(fields) > 9 and fields[2] == remote}
        found = set()
        for name in os.listdir("/proc/self/fd"):
            try:
                link = os.readlink(f"/proc/self/fd/{name}")
            except OSError:
                continue
            if link.startswith("socket:[") and link[8:-1] in inodes:
                found.add(int(name))
        return found
    except (OSError, ValueError, struct.error):
        return set()


class _QtmWatch:
    """Watches the wheel's TCP connection to QTM; when QTM closes it, stops the wheel spinning.

    With the connection closed, the SDK's receive loop (inside waitForNextFrame) finds the TCP socket
    readable, reads end-of-file and tries again, for ever, on up to a core, never returning.  On
    end-of-file (polled every 0.1 s; the descriptor is never read here) the socket's descriptor is
    replaced (dup2) by a non-blocking UDP socket that never becomes readable, so the SDK waits on its
    UDP port again, and a wake-up datagram lets waitForNextFrame return; ``lost`` is then set.
    """

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.lost = threading.Event()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mocap-qualisys-watch", daemon=True)
        self._thread.start()

    def _closed(self) -> bool:
        # Peer's FIN -> POLLRDHUP (Linux); reset -> POLLERR/POLLHUP.  Data (QTM events) alone is fine.
        poller = select.poll()
        poller.register(self.fd, select.POLLIN | getattr(select, "POLLRDHUP", 0))
        events = sum(e for _, e in poller.poll(0))
        return bool(events & (getattr(select, "POLLRDHUP", 0) | select.POLLHUP | select.POLLERR | select.POLLNVAL))

    def _run(self) -> None:
        while not self._done.wait(0.1):
            if self._closed():
                dummy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                dummy.setblocking(False)  # the SDK may be about to recv() on it: EAGAIN, not a hang
                os.dup2(dummy.fileno(), self.fd)  # drops the dead TCP socket too
                dummy.close()
                self.lost.set()
                _qtm_wake()
                return

    def finish(self) -> None:
        """Stop watching; call before the wheel's object (which owns ``fd``) is destroyed."""
        self._done.set()
        self._thread.join(1.0)


class MotionCaptureLibSource(MocapSource):
    """Backends of the motioncapture library (module docstring)."""

    def __init__(self, kind: str, options: SourceOptions) -> None:
        super().__init__(options)
        self.kind = kind
        self.scale = 1e-3 if options.units == "mm" else 1.0
        self.bodies_seen: set[str] = set()
        self._data_port = 0  # optitrack: the NatNet data port the wheel listens on
        self._watch: _QtmWatch | None = None  # qualisys: watches the wheel's TCP connection to QTM

    def close(self) -> None:
        if self.kind == "qualisys" and self._thread is not None and self._thread.is_alive():
            # waitForNextFrame waits for the next data packet on UDP 6734 with no timeout (QTM silent:
            # for ever).  A data packet with no components wakes it; the loop then sees _stop.
            self._stop.set()
            _qtm_wake()
        if self._data_port and self._thread is not None and self._thread.is_alive():
            # waitForNextFrame has no timeout: with Motive silent the reader would block for ever.  A
            # 4-byte datagram to the data port wakes it; the wheel ignores packets of 4 bytes or less.
            self._stop.set()
            try:
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
                    sock.sendto(b"\xff\xff\0\0", ("127.0.0.1", self._data_port))
            except OSError:
                pass
        super().close()

    def _config(self) -> dict[str, str]:
        o = self.options
        if self.kind == "mock":
            bodies = o.rigid_bodies or f"{o.body}(0,0,1,1,0,0,0)"
            return {"rigid_bodies": bodies, "frequency": f"{o.frequency_hz:g}"}
        if self.kind == "optitrack":
            # The wheel's NatNet client takes a numeric IPv4 address ("localhost" or "host:port" raise
            # "Invalid argument") and the command port as its own key.
            return {"hostname": self._optitrack_address(), "port_command": str(o.port or DEFAULT_PORTS["optitrack"]),
                    "interface_ip": o.interface_ip}
        if self.kind == "qualisys":
            # The wheel takes QTM's *base* port (default 22222) as "port" and connects to base + 1 (the
            # little-endian RT port, ours); "host:port" in hostname is looked up as a name and fails.
            # "enable_pointcloud" (spelt so in the 1.1 wheel) "0": no unlabelled markers in each frame.
            return {"hostname": o.host, "port": str((o.port or DEFAULT_PORTS["qualisys"]) - 1),
                    "enable_pointcloud": "0"}
        config = {"hostname": o.host if not o.port else f"{o.host}:{o.port}"}
        return config

    def _optitrack_address(self) -> str:
        try:
            return socket.gethostbyname(self.options.host)
        except OSError as error:
            raise MocapError(f"{self.where}: cannot resolve host {self.options.host!r}: {error}") from None

    def _probe_natnet(self) -> None:
        """Ask the NatNet command port for NAT_SERVERINFO ourselves first.

        motioncapture.connect("optitrack") waits for that reply with no timeout and without releasing the
        GIL: with no Motive answering, the whole process (node, executor, our open() timeout) would freeze.
        """
        o = self.options
        address = (self._optitrack_address(), o.port or DEFAULT_PORTS["optitrack"])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            try:
                sock.connect(address)  # connected: a closed local port reports ECONNREFUSED at once
                sock.send(struct.pack("<HH", 0, 0))  # NAT_CONNECT, no payload
                deadline = time.monotonic() + o.timeout_s
                while True:
                    sock.settimeout(max(1e-3, deadline - time.monotonic()))
                    reply = sock.recv(65535)
                    if len(reply) >= 268 and struct.unpack_from("<H", reply)[0] == 1:  # NAT_SERVERINFO
                        if len(reply) >= 4 + 256 + 8 + 8 + 2 and reply[264] >= 3:  # NatNet >= 3: data port
                            self._data_port = struct.unpack_from("<H", reply, 276)[0]
                        return
            except (socket.timeout, OSError) as error:
                raise MocapError(f"no NatNet server answers at {address[0]}:{address[1]} (NAT_CONNECT got no "
                                 f"NAT_SERVERINFO within {o.timeout_s:g} s: {error or 'timeout'}); is Motive "
                                 "streaming with this command port?") from None

    # --- vrpn (motioncapture 1.1 wheel, VRPN 07.38 inside; measured against vrpn_test_server) ---
    def _probe_vrpn(self) -> None:
        """Do the VRPN client's handshake ourselves first and read the server's tracker (sender) names.

        The wheel's client does not dial TCP: it listens on an ephemeral TCP port and sends
        "<address> <port>\\0" by UDP to the server's port (3883), and the server connects back.  With
        no server answering, ``connect`` holds the GIL for ~1 s and then returns a client that reports no
        bodies; this probe says "no server" instead, within ``timeout_s``, and checks the body name.
        """
        o = self.options
        port = o.port or 3883
        try:
            server = (socket.gethostbyname(o.host), port)
        except OSError as error:
            raise MocapError(f"{self.where}: cannot resolve host {o.host!r}: {error}") from None
        names: list[str] = []
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp, socket.socket() as listener:
                udp.connect(server)  # the local address of the route to the server: where it can reach us
                listener.bind((udp.getsockname()[0], 0))
                listener.listen(1)
                request = f"{udp.getsockname()[0]} {listener.getsockname()[1]}".encode() + b"\0"
                deadline = time.monotonic() + o.timeout_s
                listener.settimeout(0.2)
                while True:  # UDP may be lost: ask again every 0.2 s, as the VRPN client does
                    try:
                        udp.send(request)
                    except OSError:
                        pass  # ICMP port unreachable from an earlier request: keep asking until the deadline
                    try:
                        tcp, _ = listener.accept()
                        break
                    except socket.timeout:
                        if time.monotonic() > deadline:
                            raise
                with tcp:
                    tcp.settimeout(max(0.05, deadline - time.monotonic()))
                    tcp.sendall(b"vrpn: ver. 07.38  0".ljust(24, b"\0"))
                    data = b""
                    while len(data) < 24:
                        chunk = tcp.recv(4096)
                        if not chunk:
                            raise OSError("connection closed during the cookie exchange")
                        data += chunk
                    if not data.startswith(b"vrpn: ver. 07."):
                        raise OSError(f"not a VRPN 07 server (cookie {data[:16]!r})")
                    data = data[24:]
                    # Sender descriptions (type -1) come right after the cookie; stop at the first
                    # application message or after 0.2 s of silence.
                    tcp.settimeout(0.2)
                    done = False
                    while not done:
                        while len(data) >= 24:
                            length, kind = struct.unpack_from("!i12xi", data)
                            total = length + (-length % 8)
                            if length < 24 or len(data) < total:
                                break
                            if kind == -1:
                                size = struct.unpack_from("!i", data, 24)[0]
                                names.append(data[28:28 + size].rstrip(b"\0").decode(errors="replace"))
                            elif kind >= 0:
                                done = True
                            data = data[total:]
                        if done:
                            break
                        try:
                            chunk = tcp.recv(65536)
                        except socket.timeout:
                            break
                        if not chunk:
                            break
                        data += chunk
        except (socket.timeout, OSError) as error:
            raise MocapError(f"no VRPN server answers at {server[0]}:{port} (connection request by UDP, no "
                             f"connection back within {o.timeout_s:g} s: {error or 'timeout'}); is the VRPN "
                             "server running on this port?") from None
        trackers = [n for n in names if n != "VRPN Control"]
        if o.body not in trackers:
            raise MocapError(f"rigid body {o.body!r} is not a tracker of the VRPN server at {server[0]}:{port}; "
                             f"trackers: {', '.join(trackers) or '(none)'}")
    # --- end vrpn ---

    def _probe_qtm(self) -> None:
        """Check QTM ourselves first: RT port, protocol 1.19 (the wheel's), the body in the 6D settings.

        motioncapture.connect("qualisys") waits for every reply with no timeout and without releasing
        the GIL (a QTM that accepts but does not answer would freeze the process), and it reads only
        the bodies QTM tracks in each frame; the 6D settings name them all.  UDP 6734 taken (by another
        client of the wheel on this host) makes connect fail with no reason given: say so.
        """
        o = self.options
        port = o.port or DEFAULT_PORTS["qualisys"]
        where = f"{o.host}:{port}"

        def recv_packet(sock: socket.socket) -> tuple[int, bytes]:
            head = b""
            while len(head) < 8:
                chunk = sock.recv(8 - len(head))
                if not chunk:
                    raise OSError("connection closed by the server")
                head += chunk
            size, kind = struct.unpack("<II", head)
            body = b""
            while len(body) < size - 8:
                chunk = sock.recv(size - 8 - len(body))
                if not chunk:
                    raise OSError("connection closed by the server")
                body += chunk
            return kind, body

        def command(sock: socket.socket, text: str) -> tuple[int, bytes]:
            data = text.encode() + b"\0"
            sock.sendall(struct.pack("<II", 8 + len(data), 1) + data)
            while True:
                kind, body = recv_packet(sock)
                if kind != 6:  # skip events
                    return kind, body

        try:
            with socket.create_connection((o.host, port), timeout=o.timeout_s) as sock:
                sock.settimeout(o.timeout_s)
                kind, body = recv_packet(sock)
                if kind != 1 or not body.startswith(b"QTM RT Interface connected"):
                    raise OSError(f"unexpected welcome {body[:40]!r}")
                kind, body = command(sock, "Version 1.19")
                if kind != 1 or not body.startswith(b"Version set to"):
                    raise OSError(f"QTM refused protocol 1.19: {body.rstrip(bytes(1)).decode(errors='replace')}")
                kind, body = command(sock, "GetParameters 6D")
                if kind != 2:
                    raise OSError(f"GetParameters 6D: {body.rstrip(bytes(1)).decode(errors='replace')}")
        except (socket.timeout, OSError) as error:
            raise MocapError(f"no QTM RT server answers at {where}: {error or 'timeout'} (timeout {o.timeout_s:g} s); "
                             "is QTM running with real-time output on this port?") from None
        try:
            names = [el.text or "" for el in ET.fromstring(body.rstrip(b"\0")).findall(".//The_6D/Body/Name")]
        except ET.ParseError as error:
            raise MocapError(f"QTM at {where}: unreadable 6D settings ({error})") from None
        if o.body not in names:
            raise MocapError(f"rigid body {o.body!r} is not in the 6D settings of QTM at {where}; bodies: "
                             f"{', '.join(names) or '(none)'}")
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
                sock.bind(("0.0.0.0", QUALISYS_UDP_PORT))
        except OSError as error:
            raise MocapError(f"{self.where}: UDP port {QUALISYS_UDP_PORT}, where the motioncapture wheel has QTM "
                             f"stream, is in use on this host ({error.strerror}); another qualisys client?") from None

    def _run(self) -> None:
        try:
            import motioncapture
        except ImportError:
            self._fail_open(MocapError(f"{self.kind} source needs the motioncapture package (pip install "
                                       "motioncapture)"))
            return
        try:
            if self.kind == "optitrack":
                self._probe_natnet()
            if self.kind == "vrpn":
                self._probe_vrpn()
            if self.kind == "qualisys":
                mc, watch = self._connect_qualisys(motioncapture)
            else:
                mc, watch = motioncapture.connect(self.kind, self._config()), None
        except MocapError as error:
            self._fail_open(error)
            return
        except Exception as error:
            self._fail_open(MocapError(f"cannot connect to {self.where} through motioncapture: {error}"))
            return
        holder = [mc]  # _frames holds the only reference: dropping it runs the wheel's destructor
        del mc
        self._frames(motioncapture, holder, watch)

    def _connect_qualisys(self, motioncapture: Any) -> tuple[Any, "_QtmWatch | None"]:
        """Probe, connect the wheel, watch its TCP connection (the one to QTM it opened)."""
        self._probe_qtm()
        o = self.options
        try:
            peer = (socket.gethostbyname(o.host), o.port or DEFAULT_PORTS["qualisys"])
        except OSError:
            peer = None
        before = _stream_fds_to(peer) if peer else set()
        mc = motioncapture.connect(self.kind, self._config())
        fds = (_stream_fds_to(peer) - before) if peer else set()
        self._watch = _QtmWatch(fds.pop()) if len(fds) == 1 else None
        return mc, self._watch

    def _reconnect_qualisys(self, motioncapture: Any) -> tuple[Any, "_QtmWatch | None"]:
        """QTM closed the connection: connect again every 0.5 s until it answers or we are closed."""
        self.last_error = f"connection to QTM at {self.where} lost; reconnecting"
        while not self._stop.wait(0.5):
            try:
                mc, watch = self._connect_qualisys(motioncapture)
            except (MocapError, RuntimeError) as error:
                self.last_error = f"connection to QTM at {self.where} lost; reconnecting: {error}"
                continue
            self.reconnects += 1
            self.last_error = ""
            return mc, watch
        return None, None

    def _frames(self, motioncapture: Any, holder: list, watch: "_QtmWatch | None") -> None:
        mc = holder.pop()  # the only reference: ``del mc`` runs the wheel's destructor
        o = self.options
        started = time.monotonic()
        n = 0
        bodies = body = r = None
        try:
            while not self._stop.is_set():
                if watch is not None and watch.lost.is_set():
                    watch.finish()
                    # The wheel's destructor closes its sockets (UDP 6734 among them); the bodies read
                    # from it keep it alive (pybind reference_internal), so they go first.
                    bodies = body = r = None
                    del mc
                    mc, watch = self._reconnect_qualisys(motioncapture)
                    if mc is None:
                        return
                try:
                    mc.waitForNextFrame()
                except Exception as error:
                    self.last_error = f"{self.where}: {error}"
                    if not self._opened.is_set():
                        self._fail_open(MocapError(self.last_error))
                        return
                    time.sleep(0.1)
                    continue
                if self._stop.is_set() or (watch is not None and watch.lost.is_set()):  # woken, not a frame
                    continue
                receive = time.monotonic()
                n += 1
                bodies = mc.rigidBodies
                self.bodies_seen.update(bodies.keys())
                body = bodies.get(o.body)
                if body is None:
                    if self.kind == "vrpn" and self._opened.is_set():
                        continue  # vrpn: a body is in rigidBodies only in the waits a new pose came in
                    if not self._opened.is_set() and receive - started > o.timeout_s:
                        self._fail_open(MocapError(
                            f"rigid body {o.body!r} is not in the stream of {self.where}; bodies: "
                            f"{', '.join(sorted(self.bodies_seen)) or '(none)'}"))
                        return
                    if self._opened.is_set():
                        self._put(MocapFrame(o.body, receive - o.latency_s, receive, np.full(3, np.nan),
                                             np.full(4, np.nan), False, n))
                    continue
                r = body.rotation
                p, q = convert_quaternion(np.asarray(body.position, dtype=float), [r.w, r.x, r.y, r.z],
                                          o.up_axis, self.scale)
                valid = bool(np.all(np.isfinite(p)) and np.all(np.isfinite(q)))
                self._put(MocapFrame(o.body, receive - o.latency_s, receive, p, q, valid, n))
                self._opened.set()
        finally:
            if self._watch is not None:  # before the wheel's object (owner of the watched fd) goes
                self._watch.finish()


def make_source(kind: str, options: Any = None, callback: Any = None, open: bool = True) -> Any:
    """An (opened) source of ``kind`` (one of :data:`KINDS`); ``options`` as :class:`SourceOptions` fields.

    Node form, ``make_source(kind, node, callback)`` (what mocap_bridge calls): the options are the
    node's ``mocap.*`` parameters (declared here if the node has not declared them), the source is
    opened, and a 400 Hz timer of the node hands every frame to ``callback(capture_ns, (p, q) | None)``
    in the node's executor thread, with the capture time moved onto the node's clock.  Returns a
    :class:`NodeSourceAdapter` (``close()``).
    """
    if options is not None and not isinstance(options, (Mapping, SourceOptions)) and hasattr(options, "create_timer"):
        return NodeSourceAdapter(kind, options, callback)
    if kind not in KINDS:
        raise MocapError(f"unknown motion-capture source {kind!r}; valid: {', '.join(KINDS)}")
    if isinstance(options, SourceOptions):
        opts = options
    else:
        values = dict(options or {})
        names = {f.name for f in dataclasses.fields(SourceOptions)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise MocapError(f"unknown mocap option(s) {', '.join(unknown)}; valid: {', '.join(sorted(names))}")
        opts = SourceOptions(**values)
    source: MocapSource = QtmSource(opts) if kind == "qtm" else MotionCaptureLibSource(kind, opts)
    return source.open() if open else source


def declare_source_parameters(node: Any) -> SourceOptions:
    """Declare ``mocap.*`` (SourceOptions) on a node with an omni_bringup NodeParameters ``parameters``."""
    params = getattr(node, "parameters", None)
    if params is not None and hasattr(params, "declare"):
        try:
            return params.value("mocap")
        except KeyError:
            return params.declare("mocap", SourceOptions, "mocap.")
    return SourceOptions()


class NodeSourceAdapter:
    """Feeds a node from a source without threads touching the node (see :func:`make_source`)."""

    def __init__(self, kind: str, node: Any, callback: Any) -> None:
        self.node = node
        self.callback = callback
        options = declare_source_parameters(node)
        self.source = make_source(kind, options)
        # Host monotonic -> node clock (wall time in realtime link mode, sim time otherwise).
        self.offset_ns = node.get_clock().now().nanoseconds - time.monotonic_ns()
        self.timer = node.create_timer(0.0025, self._drain)
        self._stale_reported = False
        node.get_logger().info(f"mocap source {self.source.where} body {options.body!r} open")

    def _drain(self) -> None:
        for frame in self.source.read_all():
            capture_ns = int(frame.capture_time_s * 1e9) + self.offset_ns
            self.callback(capture_ns, (frame.position_m, frame.quaternion) if frame.valid else None)
        if self.source.last_error and not self._stale_reported:
            self._stale_reported = True
            self.node.get_logger().warning(self.source.last_error)
        elif not self.source.last_error:
            self._stale_reported = False

    def close(self) -> None:
        try:
            self.node.destroy_timer(self.timer)
        except Exception:
            pass
        self.source.close()
