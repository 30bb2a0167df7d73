"""A small Qualisys Track Manager (QTM) real-time protocol server streaming a moving 6-DOF body, for tests.

It speaks the part of the QTM RT protocol (TCP, little endian, port 22223 by default) that
``qtm-rt`` 3.1 and the ``motioncapture`` 1.1 wheel's ``qualisys`` backend (Qualisys' C++ SDK) use:

* every packet: ``uint32 size`` (including this 8-byte header), ``uint32 type`` (0 error, 1 command,
  2 XML, 3 data, 4 no more data, 6 event), then the payload (strings NUL-terminated);
* on connect: command ``QTM RT Interface connected``;
* ``version X`` -> ``Version set to X`` (remembered per connection: it picks the 6D XML layout);
  ``qtmversion``; ``byteorder``; ``getstate`` -> event (RT from file started);
  ``getparameters ...`` -> XML with the bodies: protocol >= 1.21 ``The_6D/Body/{Name, Color,
  MaximumResidual, ...}``; older (the C++ SDK in the wheel asks for 1.19) ``The_6D/{Bodies,
  Body/{Name, RGBColor, Point/X,Y,Z}, Euler/{First,Second,Third}}``;
* ``streamframes allframes|frequency:N|frequencydivisor:N [udp:[addr:]port] <components>`` -> data
  packets (over TCP, or as UDP datagrams to the client's address -- or ``addr`` -- and ``port``)
  until ``streamframes stop``, with no reply on success (as QTM); ``getcurrentframe <components>``
  -> one data packet; anything else -> error.  Components: ``6d``, ``6dres``, ``6deuler``,
  ``6deulerres``, ``3dnolabels`` (always zero markers), in the order asked.

Data packet: ``int64 timestamp`` (capture time, microseconds since the server started -- QTM's
camera clock), ``uint32 frame number``, ``uint32 component count``; each component is ``uint32 size``,
``uint32 type`` (2 = 3dnolabels, 5 = 6d, 6 = 6deuler, 11 = 6dres, 12 = 6deulerres) and its data.
6D kinds: ``int32 body count``, ``int16 drop rate``, ``int16 out of sync``, then per body ``3 x float32``
position in **millimetres** and either ``9 x float32`` rotation matrix stored column by column (6d;
the QTM convention; R maps body to world) or ``3 x float32`` Euler angles in degrees, QTM's default
definition: rotated axes, roll about x, then pitch about y, then yaw about z (R = Rx Ry Rz),
plus ``float32`` residual for the ``res`` kinds.  3dnolabels: ``int32 marker count`` (0), two ``int16``.
A body that is not tracked is all NaN (QTM's convention), which is how a dropout looks by default;
``--dropout-mode silence`` sends no frames at all instead.

Motion: the body flies a horizontal circle (``--radius`` m, ``--period`` s) at ``--height`` m while
yawing once per period (world z up), so position, velocity and attitude all change; ``--tilt`` adds a
roll and a varying pitch so that every Euler angle moves (rotation orders can be told apart).

:class:`ServerProcess` runs the server in a child process (the wheel's ``connect`` keeps the GIL while
it waits for replies); it keeps the commands received and what was sent (send time, motion time).
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import math
import socket
import struct
import sys
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from omni_bringup.test_servers.process import ChildServer

PACKET_ERROR, PACKET_COMMAND, PACKET_XML, PACKET_DATA, PACKET_NO_MORE_DATA, PACKET_EVENT = 0, 1, 2, 3, 4, 6
COMPONENT_3D_NO_LABELS, COMPONENT_6D, COMPONENT_6D_EULER, COMPONENT_6D_RES, COMPONENT_6D_EULER_RES = 2, 5, 6, 11, 12
COMPONENTS = {"3dnolabels": COMPONENT_3D_NO_LABELS, "6d": COMPONENT_6D, "6dres": COMPONENT_6D_RES,
              "6deuler": COMPONENT_6D_EULER, "6deulerres": COMPONENT_6D_EULER_RES}
EVENT_RT_FROM_FILE_STARTED = 8
HEADER = struct.Struct("<II")


@dataclass
class Motion:
    radius_m: float = 1.0
    period_s: float = 4.0
    height_m: float = 1.0
    tilt_rad: float = 0.0

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(position m, R body->world) at time t: circle + yaw rotating once per period.

        With ``tilt_rad``: R = Rz(yaw) Ry(pitch) Rx(roll), roll = tilt, pitch = tilt/2 sin(2 w t).
        """
        w = 2.0 * math.pi / self.period_s
        p = np.array([self.radius_m * math.cos(w * t), self.radius_m * math.sin(w * t), self.height_m])
        c, s = math.cos(w * t), math.sin(w * t)
        r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        if self.tilt_rad:
            roll, pitch = self.tilt_rad, 0.5 * self.tilt_rad * math.sin(2.0 * w * t)
            cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
            r = r @ np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]]) @ np.array(
                [[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
        return p, r


class SentFrame(NamedTuple):
    send_time_s: float  # time.monotonic() of the server process (same clock as the client's on one host)
    motion_time_s: float  # argument of Motion.pose
    frame: int
    tracked: bool
    udp: bool


def euler_xyz_deg(r: np.ndarray) -> tuple[float, float, float]:
    """QTM's default Euler angles (degrees) of R: rotated axes x, y, z, R = Rx(a) Ry(b) Rz(c)."""
    b = math.asin(max(-1.0, min(1.0, r[0, 2])))
    a = math.atan2(-r[1, 2], r[2, 2])
    c = math.atan2(-r[0, 1], r[0, 0])
    return math.degrees(a), math.degrees(b), math.degrees(c)


@dataclass
class ServerConfig:
    bodies: tuple[str, ...] = ("omni",)
    rate_hz: float = 200.0
    motion: Motion = field(default_factory=Motion)
    dropouts: tuple[tuple[float, float], ...] = ()  # (start, end) s after the first streamed frame
    dropout_mode: str = "nan"  # "nan" | "silence"


def packet(kind: int, payload: bytes) -> bytes:
    return HEADER.pack(HEADER.size + len(payload), kind) + payload


def text_packet(kind: int, text: str) -> bytes:
    return packet(kind, text.encode() + b"\0")


def parameters_xml(bodies: tuple[str, ...], version: tuple[int, int] = (1, 25)) -> str:
    """GetParameters reply: the 6D bodies in the layout of protocol ``version`` (changed at 1.21)."""
    tag = f"QTM_Parameters_Ver_{version[0]}.{version[1]:02d}"
    points = "".join(f"<Point><X>{x}</X><Y>{y}</Y><Z>{z}</Z></Point>"
                     for x, y, z in ((60, 0, 0), (0, 60, 0), (-60, 0, 0), (0, 0, 30)))
    if version < (1, 21):
        body_xml = "".join(f"<Body><Name>{name}</Name><RGBColor>255</RGBColor>{points}</Body>" for name in bodies)
        return (f"<{tag}><The_6D><Bodies>{len(bodies)}</Bodies>{body_xml}"
                f"<Euler><First>X</First><Second>Y</Second><Third>Z</Third></Euler></The_6D></{tag}>")
    new_points = "".join(f'<Point X="{x}" Y="{y}" Z="{z}" Virtual="0" PhysicalId="0" Name="m{i}"/>'
                         for i, (x, y, z) in enumerate(((60, 0, 0), (0, 60, 0), (-60, 0, 0), (0, 0, 30))))
    body_xml = "".join(f"<Body><Name>{name}</Name><Enabled>true</Enabled><Color R=\"255\" G=\"0\" B=\"0\"/>"
                       f"<MaximumResidual>10</MaximumResidual><MinimumMarkersInBody>3</MinimumMarkersInBody>"
                       f"<BoneLengthTolerance>5</BoneLengthTolerance><Filter Preset=\"No filter\"/>"
                       f"<Points>{new_points}</Points>"
                       f"<Data_origin X=\"0\" Y=\"0\" Z=\"0\" Relative_body=\"0\">0</Data_origin>"
                       f"<Data_orientation R11=\"1\" R12=\"0\" R13=\"0\" R21=\"0\" R22=\"1\" R23=\"0\" R31=\"0\" "
                       f"R32=\"0\" R33=\"1\" Relative_body=\"0\">0</Data_orientation></Body>"
                       for name in bodies)
    return f"<{tag}><The_6D><Bodies>{len(bodies)}</Bodies>{body_xml}</The_6D></{tag}>"


def component_6d(kind: int, poses: list) -> bytes:
    """One 6D component (6d, 6dres, 6deuler, 6deulerres); ``poses`` is [(p_m, R) or None] per body."""
    euler = kind in (COMPONENT_6D_EULER, COMPONENT_6D_EULER_RES)
    residual = kind in (COMPONENT_6D_RES, COMPONENT_6D_EULER_RES)
    n = (6 if euler else 12) + (1 if residual else 0)
    bodies = b""
    for pose in poses:
        if pose is None:
            values = [math.nan] * n
        else:
            p, r = pose
            r = np.asarray(r)
            values = list(p * 1000.0) + (list(euler_xyz_deg(r)) if euler else list(r.T.ravel()))  # column by column
            if residual:
                values.append(0.5)
        bodies += struct.pack(f"<{n}f", *values)
    info = struct.pack("<ihh", len(poses), 0, 0)
    return struct.pack("<II", 8 + len(info) + len(bodies), kind) + info + bodies


def data_packet(timestamp_us: int, frame: int, poses: list, residual: bool = False,
                components: tuple[int, ...] | None = None) -> bytes:
    """A data packet with the given components (default one 6D, or 6D residual, component)."""
    if components is None:
        components = (COMPONENT_6D_RES if residual else COMPONENT_6D,)
    payload = b""
    for kind in components:
        if kind == COMPONENT_3D_NO_LABELS:
            payload += struct.pack("<IIihh", 16, kind, 0, 0, 0)
        else:
            payload += component_6d(kind, poses)
    return packet(PACKET_DATA, struct.pack("<qII", timestamp_us, frame, len(components)) + payload)


class QtmTestServer:
    """asyncio server; ``await start(host, port)``, ``await stop()``; ``port`` after start.

    ``commands`` keeps (time.monotonic(), client number, command) of every command received,
    ``sent`` the last 2000 data frames sent, ``errors`` error replies and failures.
    """

    def __init__(self, config: ServerConfig | None = None) -> None:
        self.config = config or ServerConfig()
        self.t0 = time.monotonic()
        self.server: asyncio.base_events.Server | None = None
        self.port = 0
        self.frames_sent = 0
        self.clients = 0
        self.commands: list[tuple[float, int, str]] = []
        self.sent: "collections.deque[SentFrame]" = collections.deque(maxlen=2000)
        self.errors: list[str] = []
        self._stream_t0: float | None = None
        self._writers: set = set()

    async def start(self, host: str = "127.0.0.1", port: int = 22223) -> None:
        self.server = await asyncio.start_server(self._client, host, port)
        self.port = self.server.sockets[0].getsockname()[1]

    async def stop(self) -> None:
        if self.server is not None:
            self.server.close()
            for writer in list(self._writers):  # drop the clients too (a QTM shutting down)
                writer.close()
            await self.server.wait_closed()

    def _in_dropout(self, t_stream: float) -> bool:
        return any(a <= t_stream < b for a, b in self.config.dropouts)

    def _frame(self, frame: int, components: tuple[int, ...], udp: bool = False) -> bytes:
        now = time.monotonic()
        t = now - self.t0
        poses = [self.config.motion.pose(t) for _ in self.config.bodies]
        tracked = not (self._stream_t0 is not None and self._in_dropout(now - self._stream_t0))
        if not tracked:
            poses = [None] * len(poses)
        self.sent.append(SentFrame(now, t, frame, tracked, udp))
        return data_packet(int(t * 1e6), frame, poses, components=components)

    async def _stream(self, writer: asyncio.StreamWriter, rate_hz: float, components: tuple[int, ...],
                      udp: tuple[str, int] | None) -> None:
        period = 1.0 / rate_hz
        next_t = time.monotonic()
        frame = 0
        if self._stream_t0 is None:
            self._stream_t0 = next_t
        sock = None
        if udp is not None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setblocking(False)
        try:
            while True:
                frame += 1
                now = time.monotonic()
                silent = (self.config.dropout_mode == "silence" and self._in_dropout(now - self._stream_t0))
                if not silent:
                    data = self._frame(frame, components, sock is not None)
                    if sock is not None:
                        try:
                            sock.sendto(data, udp)
                        except OSError as error:  # e.g. ECONNREFUSED from an earlier datagram: keep going
                            if len(self.errors) < 100:
                                self.errors.append(f"UDP to {udp[0]}:{udp[1]}: {error}")
                    else:
                        writer.write(data)
                        await writer.drain()
                    self.frames_sent += 1
                next_t += period
                delay = next_t - time.monotonic()
                if delay < -0.1:  # stalled: skip ahead instead of bursting
                    next_t = time.monotonic()
                    delay = 0.0
                await asyncio.sleep(max(0.0, delay))
        finally:
            if sock is not None:
                sock.close()

    def _error(self, writer: asyncio.StreamWriter, text: str) -> None:
        self.errors.append(text)
        writer.write(text_packet(PACKET_ERROR, text))

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.clients += 1
        client = self.clients
        self._writers.add(writer)
        peer = writer.get_extra_info("peername") or ("127.0.0.1", 0)
        writer.write(text_packet(PACKET_COMMAND, "QTM RT Interface connected"))
        stream: asyncio.Task | None = None
        version = (1, 25)
        try:
            while True:
                header = await reader.readexactly(HEADER.size)
                size, kind = HEADER.unpack(header)
                body = await reader.readexactly(size - HEADER.size)
                command = body.rstrip(b"\0").decode(errors="replace").strip()
                self.commands.append((time.monotonic(), client, command))
                words = command.split()
                verb = words[0].lower() if words else ""
                if verb == "version":
                    asked = words[1] if len(words) > 1 else "1.25"
                    try:
                        major, minor = (int(x) for x in asked.split("."))
                        version = (major, minor)
                    except ValueError:
                        self._error(writer, f"Version NOT supported: {asked}")
                        await writer.drain()
                        continue
                    writer.write(text_packet(PACKET_COMMAND, f"Version set to {asked}"))
                elif verb == "qtmversion":
                    writer.write(text_packet(PACKET_COMMAND, "QTM Version is 2.25 (omni test server)"))
                elif verb == "byteorder":
                    writer.write(text_packet(PACKET_COMMAND, "Byte order is little endian"))
                elif verb == "getstate":
                    writer.write(packet(PACKET_EVENT, bytes([EVENT_RT_FROM_FILE_STARTED])))
                elif verb == "getparameters":
                    writer.write(text_packet(PACKET_XML, parameters_xml(self.config.bodies, version)))
                elif verb in ("streamframes", "getcurrentframe"):
                    if verb == "streamframes" and len(words) > 1 and words[1].lower() == "stop":
                        if stream is not None:
                            stream.cancel()
                            stream = None
                        writer.write(packet(PACKET_NO_MORE_DATA, b""))
                        await writer.drain()
                        continue
                    rate, udp, comps = self.config.rate_hz, None, []
                    for w in (w.lower() for w in words[1:]):
                        if w.startswith("frequency:"):
                            rate = float(w.split(":")[1])
                        elif w.startswith("frequencydivisor:"):
                            rate = self.config.rate_hz / float(w.split(":")[1])
                        elif w.startswith("udp:"):
                            parts = w.split(":")  # UDP:port or UDP:address:port
                            udp = (parts[1] if len(parts) > 2 else peer[0], int(parts[-1]))
                        elif w != "allframes":
                            comps.append(w)
                    unknown = [c for c in comps if c not in COMPONENTS]
                    if not comps or unknown:
                        self._error(writer, f"component(s) {' '.join(unknown) or '(none)'} not supported by "
                                            "the test server")
                        await writer.drain()
                        continue
                    components = tuple(COMPONENTS[c] for c in comps)
                    if verb == "getcurrentframe":
                        writer.write(self._frame(0, components))
                    else:
                        if stream is not None:
                            stream.cancel()
                        stream = asyncio.ensure_future(self._stream(writer, rate, components, udp))
                else:
                    self._error(writer, f"Command not supported by the test server: {command}")
                await writer.drain()
        except (asyncio.IncompleteReadError, ConnectionError, asyncio.CancelledError):
            pass
        finally:
            self._writers.discard(writer)
            if stream is not None:
                stream.cancel()
            writer.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="qtm_test_server", description=__doc__.split("\n\n")[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=22223)
    parser.add_argument("--body", action="append", default=None, help="body name (repeatable), default omni")
    parser.add_argument("--rate", type=float, default=200.0, help="Hz")
    parser.add_argument("--radius", type=float, default=1.0, help="m")
    parser.add_argument("--period", type=float, default=4.0, help="s")
    parser.add_argument("--height", type=float, default=1.0, help="m")
    parser.add_argument("--tilt", type=float, default=0.0, help="rad: roll, and pitch swinging +-tilt/2")
    parser.add_argument("--verbose", action="store_true", help="print every command received")
    parser.add_argument("--dropout", action="append", default=[], metavar="START:END",
                        help="s after streaming starts; repeatable")
    parser.add_argument("--dropout-mode", choices=("nan", "silence"), default="nan")
    args = parser.parse_args(argv)
    try:
        dropouts = tuple(tuple(float(x) for x in d.split(":")) for d in args.dropout)
    except ValueError:
        print(f"qtm_test_server: error: --dropout expects START:END seconds, got {args.dropout}", file=sys.stderr)
        return 2
    motion = Motion(args.radius, args.period, args.height, args.tilt)
    config = ServerConfig(tuple(args.body or ["omni"]), args.rate, motion, dropouts, args.dropout_mode)

    async def serve() -> None:
        server = QtmTestServer(config)
        try:
            await server.start(args.host, args.port)
        except OSError as error:
            raise SystemExit(f"qtm_test_server: error: cannot listen on {args.host}:{args.port}: {error.strerror}")
        print(f"qtm_test_server: streaming {', '.join(config.bodies)} at {config.rate_hz:g} Hz on "
              f"{args.host}:{server.port}", flush=True)
        shown = 0
        while True:
            await asyncio.sleep(0.1)
            if args.verbose:
                for t, client, command in server.commands[shown:]:
                    print(f"{t - server.t0:9.3f} s client {client}: {command}", flush=True)
                shown = len(server.commands)

    try:
        asyncio.run(serve())
    except KeyboardInterrupt:
        return 0
    return 0


class ServerThread:
    """Run a :class:`QtmTestServer` on its own event loop in a daemon thread (tests, tools)."""

    def __init__(self, config: ServerConfig | None = None, host: str = "127.0.0.1", port: int = 0) -> None:
        import threading

        self.server = QtmTestServer(config)
        self._loop = asyncio.new_event_loop()
        started = threading.Event()
        self._error: BaseException | None = None

        def run() -> None:
            asyncio.set_event_loop(self._loop)
            try:
                self._loop.run_until_complete(self.server.start(host, port))
            except BaseException as error:  # reported to the caller below
                self._error = error
                started.set()
                return
            started.set()
            self._loop.run_forever()

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()
        started.wait(5.0)
        if self._error is not None:
            raise self._error
        self.port = self.server.port

    def stop(self) -> None:
        if self._loop.is_closed():
            return
        fut = asyncio.run_coroutine_threadsafe(self.server.stop(), self._loop)
        try:
            fut.result(5.0)
        finally:
            for task in asyncio.all_tasks(self._loop):
                self._loop.call_soon_threadsafe(task.cancel)
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(5.0)


def _serve_in_child(config: ServerConfig, host: str, port: int, conn) -> None:
    """Child side of :class:`ServerProcess`: serve, answer snapshot requests, stop when told."""
    server = QtmTestServer(config)
    loop = asyncio.new_event_loop()
    try:
        loop.run_until_complete(server.start(host, port))
    except OSError as error:
        conn.send(("error", f"cannot listen on {host}:{port}: {error.strerror}"))
        return

    def state() -> tuple:
        return list(server.sent), server.frames_sent, server.clients, list(server.commands), list(server.errors)

    async def serve() -> None:
        while True:
            while not conn.poll():
                await asyncio.sleep(0.02)
            request = conn.recv()
            if request == "stop":
                await server.stop()
                conn.send(state())
                return
            conn.send(state())

    conn.send(("started", server.port, server.t0))
    try:
        loop.run_until_complete(serve())
    finally:
        for task in asyncio.all_tasks(loop):
            task.cancel()
        loop.run_until_complete(asyncio.sleep(0))
        loop.close()


class ServerProcess(ChildServer):
    """A :class:`QtmTestServer` in a child process (tests, tools).

    Why a process and not a thread: ``motioncapture.connect("qualisys", ...)`` (PyPI wheel 1.1) keeps
    Python's GIL while it waits for QTM's replies, so a server thread in the client's process could
    never answer and both would hang.  ``snapshot()`` fetches ``sent``, ``frames_sent``, ``clients``,
    ``commands`` and ``errors`` from the child; ``stop()`` ends it (and drops its clients).
    """

    fields = {"sent": list, "frames_sent": int, "clients": int, "commands": list, "errors": list}

    def __init__(self, config: ServerConfig | None = None, host: str = "127.0.0.1", port: int = 0) -> None:
        self.config = config or ServerConfig()
        super().__init__(_serve_in_child, (self.config, host, port), "qtm-test-server")


if __name__ == "__main__":
    sys.exit(main())
