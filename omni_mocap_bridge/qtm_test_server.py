"""A small Qualisys Track Manager (QTM) real-time protocol server streaming a moving 6-DOF body, for tests.

It speaks the part of the QTM RT protocol (TCP, little endian, port 22223 by default) that
``qtm-rt`` and the ``qualisys`` backends use for 6-DOF streaming:

* every packet: ``uint32 size`` (including this 8-byte header), ``uint32 type`` (0 error, 1 command,
  2 XML, 3 data, 4 no more data, 6 event), then the payload (strings NUL-terminated);
* on connect: command ``QTM RT Interface connected``;
* ``version X`` -> ``Version set to X``; ``qtmversion``; ``byteorder``; ``getstate`` -> event
  (RT from file started); ``getparameters ...`` -> XML with ``The_6D/Body/Name`` per body;
* ``streamframes allframes|frequency:N|frequencydivisor:N 6d|6dres`` -> data packets until
  ``streamframes stop``; ``getcurrentframe 6d|6dres`` -> one data packet; anything else -> error.

Data packet: ``int64 timestamp`` (capture time, microseconds since the server started -- QTM's
camera clock), ``uint32 frame number``, ``uint32 component count``; a 6D component is ``uint32 size``,
``uint32 type`` (5 = 6d, 11 = 6dres), ``int32 body count``, ``int16 drop rate``, ``int16 out of sync``,
then per body ``3 x float32`` position in **millimetres** and ``9 x float32`` rotation matrix stored
column by column (the QTM convention; R maps body to world), plus ``float32`` residual for 6dres.
A body that is not tracked is all NaN (QTM's convention), which is how a dropout looks by default;
``--dropout-mode silence`` sends no frames at all instead.

Motion: the body flies a horizontal circle (``--radius`` m, ``--period`` s) at ``--height`` m while
yawing once per period (world z up), so position, velocity and attitude all change.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import struct
import sys
import time
from dataclasses import dataclass, field

import numpy as np

PACKET_ERROR, PACKET_COMMAND, PACKET_XML, PACKET_DATA, PACKET_NO_MORE_DATA, PACKET_EVENT = 0, 1, 2, 3, 4, 6
COMPONENT_6D, COMPONENT_6D_RES = 5, 11
EVENT_RT_FROM_FILE_STARTED = 8
HEADER = struct.Struct("<II")


@dataclass
class Motion:
    radius_m: float = 1.0
    period_s: float = 4.0
    height_m: float = 1.0

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(position m, R body->world) at time t: circle + yaw rotating once per period."""
        w = 2.0 * math.pi / self.period_s
        p = np.array([self.radius_m * math.cos(w * t), self.radius_m * math.sin(w * t), self.height_m])
        c, s = math.cos(w * t), math.sin(w * t)
        r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return p, r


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


def parameters_xml(bodies: tuple[str, ...]) -> str:
    body_xml = "".join(f"<Body><Name>{name}</Name><Enabled>true</Enabled><Color R=\"255\" G=\"0\" B=\"0\"/>"
                       f"<MaxResidual>10</MaxResidual><MinMarkersInBody>3</MinMarkersInBody></Body>"
                       for name in bodies)
    return (f"<QTM_Parameters_Ver_1.25><The_6D><Bodies>{len(bodies)}</Bodies>{body_xml}</The_6D>"
            f"</QTM_Parameters_Ver_1.25>")


def data_packet(timestamp_us: int, frame: int, poses: list, residual: bool) -> bytes:
    """A data packet with one 6D component; ``poses`` is [(p_m, R) or None] per body."""
    body_fmt = "<3f9f" + ("f" if residual else "")
    bodies = b""
    for pose in poses:
        if pose is None:
            values = [math.nan] * (13 if residual else 12)
        else:
            p, r = pose
            values = list(p * 1000.0) + list(np.asarray(r).T.ravel())  # column by column
            if residual:
                values.append(0.5)
        bodies += struct.pack(body_fmt, *values)
    info = struct.pack("<ihh", len(poses), 0, 0)
    comp_type = COMPONENT_6D_RES if residual else COMPONENT_6D
    component = struct.pack("<II", 8 + len(info) + len(bodies), comp_type) + info + bodies
    return packet(PACKET_DATA, struct.pack("<qII", timestamp_us, frame, 1) + component)


class QtmTestServer:
    """asyncio server; ``await start(host, port)``, ``await stop()``; ``port`` after start."""

    def __init__(self, config: ServerConfig | None = None) -> None:
        self.config = config or ServerConfig()
        self.t0 = time.monotonic()
        self.server: asyncio.base_events.Server | None = None
        self.port = 0
        self.frames_sent = 0
        self.clients = 0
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

    def _frame(self, frame: int, residual: bool) -> bytes:
        now = time.monotonic()
        t = now - self.t0
        poses = [self.config.motion.pose(t) for _ in self.config.bodies]
        if self._stream_t0 is not None and self._in_dropout(now - self._stream_t0):
            poses = [None] * len(poses)
        return data_packet(int(t * 1e6), frame, poses, residual)

    async def _stream(self, writer: asyncio.StreamWriter, rate_hz: float, residual: bool) -> None:
        period = 1.0 / rate_hz
        next_t = time.monotonic()
        frame = 0
        if self._stream_t0 is None:
            self._stream_t0 = next_t
        while True:
            frame += 1
            now = time.monotonic()
            silent = (self.config.dropout_mode == "silence" and self._in_dropout(now - self._stream_t0))
            if not silent:
                writer.write(self._frame(frame, residual))
                self.frames_sent += 1
                await writer.drain()
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -0.1:  # stalled: skip ahead instead of bursting
                next_t = time.monotonic()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.clients += 1
        self._writers.add(writer)
        writer.write(text_packet(PACKET_COMMAND, "QTM RT Interface connected"))
        stream: asyncio.Task | None = None
        try:
            while True:
                header = await reader.readexactly(HEADER.size)
                size, kind = HEADER.unpack(header)
                body = await reader.readexactly(size - HEADER.size)
                command = body.rstrip(b"\0").decode(errors="replace").strip()
                words = command.split()
                verb = words[0].lower() if words else ""
                if verb == "version":
                    writer.write(text_packet(PACKET_COMMAND, f"Version set to {words[1] if len(words) > 1 else '1.25'}"))
                elif verb == "qtmversion":
                    writer.write(text_packet(PACKET_COMMAND, "QTM Version is 2.25 (omni test server)"))
                elif verb == "byteorder":
                    writer.write(text_packet(PACKET_COMMAND, "Byte order is little endian"))
                elif verb == "getstate":
                    writer.write(packet(PACKET_EVENT, bytes([EVENT_RT_FROM_FILE_STARTED])))
                elif verb == "getparameters":
                    writer.write(text_packet(PACKET_XML, parameters_xml(self.config.bodies)))
                elif verb in ("streamframes", "getcurrentframe"):
                    if verb == "streamframes" and len(words) > 1 and words[1].lower() == "stop":
                        if stream is not None:
                            stream.cancel()
                            stream = None
                        writer.write(packet(PACKET_NO_MORE_DATA, b""))
                        continue
                    comps = [w.lower() for w in words[1:] if not w.lower().startswith(("allframes", "frequency"))]
                    if not comps or any(c not in ("6d", "6dres") for c in comps):
                        writer.write(text_packet(PACKET_ERROR, f"component(s) {' '.join(comps) or '(none)'} "
                                                               "not supported by the test server"))
                        continue
                    residual = "6dres" in comps
                    if verb == "getcurrentframe":
                        writer.write(self._frame(0, residual))
                    else:
                        rate = self.config.rate_hz
                        for w in words[1:]:
                            if w.lower().startswith("frequency:"):
                                rate = float(w.split(":")[1])
                            elif w.lower().startswith("frequencydivisor:"):
                                rate = self.config.rate_hz / float(w.split(":")[1])
                        if stream is not None:
                            stream.cancel()
                        stream = asyncio.ensure_future(self._stream(writer, rate, residual))
                else:
                    writer.write(text_packet(PACKET_ERROR, f"Command not supported by the test server: {command}"))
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
    parser.add_argument("--dropout", action="append", default=[], metavar="START:END",
                        help="s after streaming starts; repeatable")
    parser.add_argument("--dropout-mode", choices=("nan", "silence"), default="nan")
    args = parser.parse_args(argv)
    try:
        dropouts = tuple(tuple(float(x) for x in d.split(":")) for d in args.dropout)
    except ValueError:
        print(f"qtm_test_server: error: --dropout expects START:END seconds, got {args.dropout}", file=sys.stderr)
        return 2
    config = ServerConfig(tuple(args.body or ["omni"]), args.rate, Motion(args.radius, args.period, args.height),
                          dropouts, args.dropout_mode)

    async def serve() -> None:
        server = QtmTestServer(config)
        try:
            await server.start(args.host, args.port)
        except OSError as error:
            raise SystemExit(f"qtm_test_server: error: cannot listen on {args.host}:{args.port}: {error.strerror}")
        print(f"qtm_test_server: streaming {', '.join(config.bodies)} at {config.rate_hz:g} Hz on "
              f"{args.host}:{server.port}", flush=True)
        await asyncio.Event().wait()

    try:
        asyncio.run(serve())
    except KeyboardInterrupt:
        return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())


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
