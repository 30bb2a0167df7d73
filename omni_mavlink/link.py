"""MAVLink transport: UDP or serial, MAVLink 2 framing with the project dialect, signing, counters.

URLs (the forms MAVProxy and MAVSDK users know):

* ``udpin:HOST:PORT``  -- bind HOST:PORT and answer whoever sent last (the flight-computer side, or
  a bridge waiting for a radio modem on UDP);
* ``udpout:HOST:PORT`` -- send to HOST:PORT from an ephemeral port and read its replies;
* ``serial:DEVICE[:BAUD]`` or a bare ``/dev/...[:BAUD]`` -- a serial port (a radio, or one end of a
  ``socat`` pseudo-terminal pair); BAUD defaults to 57600.

Every bad input raises :class:`LinkError` (a ``ValueError``) whose message names the URL part at
fault: a malformed URL, a port outside 1..65535, a port already in use, a host that cannot be
resolved or reached, a serial device that cannot be opened, a missing or bad signing key file.

Receiving never raises for bad bytes: frames with a bad CRC, bad length or a bad signature are
counted (``frames_bad``, ``frames_rejected_signature``) and dropped; frames of messages not in the
dialect are counted (``frames_unknown``) and dropped; the caller sees only decoded messages.
"""

from __future__ import annotations

import errno
import hashlib
import hmac
import os
import select
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omni_mavlink import dialect

DEFAULT_BAUD = 57600
# MAVLink 2 signing timestamps count 10 us units since 2015-01-01 00:00 UTC (signing spec).
_SIGNING_EPOCH_S = 1420070400.0


class LinkError(ValueError):
    """A link cannot be opened or used; the message names the URL, port, host, device or file."""


@dataclass(frozen=True)
class LinkAddress:
    kind: str  # "udpin", "udpout" or "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD
    url: str = ""


def parse_url(url: str) -> LinkAddress:
    """Parse a link URL; raise LinkError naming the bad part."""
    if not isinstance(url, str) or not url.strip():
        raise LinkError(f"empty link URL {url!r}; expected udpin:HOST:PORT, udpout:HOST:PORT or serial:DEVICE[:BAUD]")
    text = url.strip()
    if text.startswith("/dev/") or text.startswith("serial:"):
        body = text[len("serial:"):] if text.startswith("serial:") else text
        device, _, baud_text = body.partition(":")
        if not device:
            raise LinkError(f"link URL {url!r}: no serial device given")
        baud = DEFAULT_BAUD
        if baud_text:
            try:
                baud = int(baud_text)
            except ValueError:
                raise LinkError(f"link URL {url!r}: baud rate {baud_text!r} is not an integer") from None
            if not 300 <= baud <= 4_000_000:
                raise LinkError(f"link URL {url!r}: baud rate {baud} outside 300..4000000")
        return LinkAddress("serial", device=device, baud=baud, url=text)
    for kind in ("udpin", "udpout"):
        prefix = kind + ":"
        if text.startswith(prefix) or text.startswith(kind + "://"):
            body = text.split("://", 1)[1] if "://" in text else text[len(prefix):]
            host, sep, port_text = body.rpartition(":")
            if not sep or not host:
                raise LinkError(f"link URL {url!r}: expected {kind}:HOST:PORT")
            try:
                port = int(port_text)
            except ValueError:
                raise LinkError(f"link URL {url!r}: port {port_text!r} is not an integer") from None
            # udpin may bind port 0 (the OS picks one: tests); a destination needs a real port.
            if not (0 if kind == "udpin" else 1) <= port <= 65535:
                raise LinkError(f"link URL {url!r}: port {port} outside 1..65535")
            return LinkAddress(kind, host=host, port=port, url=text)
    raise LinkError(f"link URL {url!r}: unknown scheme; expected udpin:HOST:PORT, udpout:HOST:PORT or serial:DEVICE[:BAUD]")


def load_signing_key(path: str | os.PathLike) -> bytes:
    """The 32-byte MAVLink 2 signing key in ``path``.

    Accepted contents: 32 raw bytes; 64 hexadecimal characters; otherwise a passphrase whose SHA-256
    is the key (MAVProxy's ``signing setup PASSPHRASE`` convention).  Both ends must use the same file.
    """
    p = Path(path)
    if not p.is_file():
        raise LinkError(f"signing key file not found: {p}")
    data = p.read_bytes()
    if len(data) == 32:
        return data
    text = data.strip()
    if not text:
        raise LinkError(f"signing key file is empty: {p}")
    try:
        decoded = bytes.fromhex(text.decode("ascii"))
        if len(decoded) == 32:
            return decoded
    except (UnicodeDecodeError, ValueError):
        pass
    return hashlib.sha256(text).digest()


def setup_signing(mav: Any, key: bytes, link_id: int = 0, sign_outgoing: bool = True,
                  rejects: dict[str, int] | None = None) -> None:
    """Enable MAVLink 2 signing on a protocol object: sign what we send, reject every unsigned frame.

    The incoming check is :func:`verify_signature` (the signature first, then the timestamp), not
    pymavlink's own, which stores a frame's timestamp before it knows the frame is genuine.
    ``rejects`` (reason -> count) receives why each frame was refused.
    """
    if len(key) != 32:
        raise LinkError(f"signing key must be 32 bytes, got {len(key)}")
    mav.signing.secret_key = bytes(key)
    mav.signing.link_id = int(link_id) & 0xFF
    mav.signing.sign_outgoing = sign_outgoing
    # The timestamp must only grow; start from wall time as the spec asks.
    mav.signing.timestamp = max(mav.signing.timestamp, int((time.time() - _SIGNING_EPOCH_S) * 1e5))
    mav.signing.allow_unsigned_callback = None  # no unsigned frame is accepted, not even HEARTBEAT
    counts = rejects if rejects is not None else {}
    # decode() calls self.check_signature(msgbuf, srcSystem, srcComponent): the instance attribute wins.
    mav.check_signature = lambda msgbuf, src_sys, src_comp: verify_signature(
        mav.signing, msgbuf, src_sys, src_comp, counts)


def verify_signature(signing: Any, msgbuf: bytes, src_system: int, src_component: int,
                     rejects: dict[str, int] | None = None) -> bool:
    """MAVLink 2 signature check in the order the MAVLink C library uses: nothing is stored unless genuine.

    Frame tail: link_id (1 byte), timestamp (6 bytes, 10 us units since 2015-01-01), signature (6
    bytes) = the first 6 bytes of SHA-256(key + the frame up to and including the timestamp).  Then,
    per stream (link_id, system, component): the timestamp must grow; a new stream may be at most one
    minute behind our own timestamp.  Only a frame passing both moves the stream's timestamp and ours
    (``signing.timestamp`` = max of the two, what we sign with next).
    """
    counts = rejects if rejects is not None else {}
    data = bytes(msgbuf)
    digest = hashlib.sha256(signing.secret_key + data[:-6]).digest()[:6]
    if not hmac.compare_digest(digest, data[-6:]):
        counts["bad_signature"] = counts.get("bad_signature", 0) + 1
        return False
    link_id = data[-13]
    timestamp = int.from_bytes(data[-12:-6], "little")
    stream = (link_id, src_system, src_component)
    last = signing.stream_timestamps.get(stream)
    if last is not None:
        if timestamp <= last:
            counts["replayed_timestamp"] = counts.get("replayed_timestamp", 0) + 1
            return False
    elif timestamp + 60 * 100_000 < signing.timestamp:
        counts["stale_new_stream"] = counts.get("stale_new_stream", 0) + 1
        return False
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


class Link:
    """One MAVLink endpoint: open, send messages, receive decoded messages, count the rest."""

    def __init__(
        self,
        url: str,
        system_id: int,
        component_id: int,
        signing_key: bytes | None = None,
        link_id: int = 0,
    ) -> None:
        if not 1 <= int(system_id) <= 255:
            raise LinkError(f"system_id {system_id} outside 1..255")
        if not 0 <= int(component_id) <= 255:
            raise LinkError(f"component_id {component_id} outside 0..255")
        self.address = parse_url(url)
        self.url = self.address.url
        self.mav = dialect.new_mavlink(int(system_id), int(component_id))
        self.module = dialect.load()
        self.signature_rejects: dict[str, int] = {}  # bad_signature | replayed_timestamp | stale_new_stream
        self.signed = signing_key is not None
        if signing_key is not None:
            setup_signing(self.mav, signing_key, link_id, rejects=self.signature_rejects)
        self.frames_received = 0
        self.frames_bad = 0
        self.frames_unknown = 0
        self.frames_rejected_signature = 0
        self.frames_foreign_address = 0  # udpin: frames from an address other than the locked peer
        self.frames_sent = 0
        self.bytes_sent = 0
        self.bytes_received = 0
        self.locked_peer: tuple | None = None
        self.last_error = ""
        self._sock: socket.socket | None = None
        self._serial: Any = None
        self._peer: tuple | None = None
        self._open()

    # -- opening -----------------------------------------------------------------------------
    def _resolve(self) -> tuple:
        a = self.address
        try:
            infos = socket.getaddrinfo(a.host, a.port, socket.AF_INET, socket.SOCK_DGRAM)
        except socket.gaierror as error:
            raise LinkError(f"link {self.url}: cannot resolve host {a.host!r}: {error.strerror}") from None
        return infos[0][4]

    def _open(self) -> None:
        a = self.address
        if a.kind == "serial":
            try:
                import serial  # pyserial
            except ImportError:  # pragma: no cover - pyserial is a dependency
                raise LinkError(f"link {self.url}: pyserial is not installed") from None
            try:
                self._serial = serial.Serial(a.device, a.baud, timeout=0, write_timeout=0.5)
            except (serial.SerialException, OSError) as error:
                raise LinkError(f"link {self.url}: cannot open serial device {a.device!r}: {error}") from None
            return
        sockaddr = self._resolve()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        try:
            if a.kind == "udpin":
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind(sockaddr)
            else:
                # connect() so an ICMP "port unreachable" surfaces as ECONNREFUSED on recv/send,
                # and a host without a route fails here, naming it.
                sock.connect(sockaddr)
                self._peer = sockaddr
        except OSError as error:
            sock.close()
            if error.errno == errno.EADDRINUSE:
                raise LinkError(f"link {self.url}: port {a.port} already in use") from None
            if error.errno == errno.EADDRNOTAVAIL:
                raise LinkError(f"link {self.url}: address {a.host!r} is not an address of this host") from None
            if error.errno in (errno.ENETUNREACH, errno.EHOSTUNREACH):
                raise LinkError(f"link {self.url}: host {a.host!r} unreachable ({error.strerror})") from None
            raise LinkError(f"link {self.url}: {error.strerror or error}") from None
        self._sock = sock

    # -- I/O ---------------------------------------------------------------------------------
    @property
    def local_port(self) -> int:
        return self._sock.getsockname()[1] if self._sock is not None else 0

    def fileno(self) -> int:
        return self._sock.fileno() if self._sock is not None else self._serial.fileno()

    @property
    def has_peer(self) -> bool:
        return self._serial is not None or self._peer is not None

    def send(self, msg: Any) -> bool:
        """Pack and send one message; False when there is nobody to send to yet or the send failed."""
        try:
            data = msg.pack(self.mav)
        except Exception as error:  # a field out of range: a programming error, report don't crash
            self.last_error = f"cannot pack {msg.get_type()}: {error}"
            return False
        return self.send_bytes(data)

    def send_bytes(self, data: bytes) -> bool:
        try:
            if self._serial is not None:
                self._serial.write(data)
            elif self._sock is not None and self._peer is not None:
                if self.address.kind == "udpout":
                    self._sock.send(data)
                else:
                    self._sock.sendto(data, self._peer)
            else:
                return False
        except OSError as error:
            self.last_error = self._describe(error)
            return False
        self.frames_sent += 1
        self.bytes_sent += len(data)
        return True

    @property
    def capacity_Bps(self) -> float:
        """What a serial link carries per direction (8N1: baud / 10 bytes/s); 0 for UDP (unknown here)."""
        return self.address.baud / 10.0 if self.address.kind == "serial" else 0.0

    def lock_peer(self, source: tuple | None) -> None:
        """udpin: answer only ``source`` and drop frames from any other address (None: unlock)."""
        if self.address.kind != "udpin":
            return
        self.locked_peer = source
        if source is not None:
            self._peer = source

    def _describe(self, error: OSError) -> str:
        if error.errno == errno.ECONNREFUSED:
            return f"link {self.url}: connection refused (nothing listening at {self.address.host}:{self.address.port})"
        return f"link {self.url}: {error.strerror or error}"

    def _read_chunks(self) -> list[tuple[bytes, Any]]:
        chunks: list[tuple[bytes, Any]] = []
        if self._serial is not None:
            try:
                waiting = self._serial.in_waiting
                if waiting:
                    chunks.append((self._serial.read(waiting), None))
            except OSError as error:
                self.last_error = f"link {self.url}: {error}"
            return chunks
        assert self._sock is not None
        while True:
            try:
                data, source = self._sock.recvfrom(65535)
            except BlockingIOError:
                break
            except OSError as error:
                self.last_error = self._describe(error)
                break
            chunks.append((data, source))
        return chunks

    def read_bytes(self) -> list[bytes]:
        """Raw bytes (relays): on udpin the reply address follows whoever sent last."""
        chunks = self._read_chunks()
        if self.address.kind == "udpin" and chunks:
            self._peer = chunks[-1][1]
        return [data for data, _ in chunks]

    def wait(self, timeout_s: float) -> None:
        """Block until data may be readable or ``timeout_s`` passed."""
        if timeout_s <= 0:
            return
        try:
            select.select([self.fileno()], [], [], timeout_s)
        except (OSError, ValueError):
            time.sleep(timeout_s)

    def receive(self, timeout_s: float = 0.0) -> list[Any]:
        """Decoded messages now readable (waiting up to ``timeout_s`` for the first byte)."""
        self.wait(timeout_s)
        out = []
        for chunk, source in self._read_chunks():
            self.bytes_received += len(chunk)
            if self.locked_peer is not None and source is not None and source != self.locked_peer:
                # Locked to the flight computer's address: another sender cannot reach the bridge or
                # move the reply address, signed or not.
                self.frames_foreign_address += 1
                continue
            good = self.decode(chunk)
            # On udpin only a sender of valid (and, when signing, correctly signed) frames becomes the
            # reply address: garbage or unsigned injections cannot hijack the link.
            if good and self.address.kind == "udpin":
                self._peer = source
            for msg in good:
                msg._omni_source = source
            out.extend(good)
        return out

    def rejected_by_reason(self) -> dict[str, int]:
        """Frames the link dropped, by reason (the bridge adds its own)."""
        out = {"bad_frame": self.frames_bad, "unknown_message": self.frames_unknown,
               "foreign_address": self.frames_foreign_address}
        out.update(self.signature_rejects)
        unsigned = self.frames_rejected_signature - sum(self.signature_rejects.values())
        if unsigned > 0:
            out["unsigned"] = unsigned
        return {k: v for k, v in out.items() if v}

    def decode(self, data: bytes) -> list[Any]:
        """Feed raw bytes to the parser; return good messages, count bad and unknown frames."""
        out = []
        try:
            messages = self.mav.parse_buffer(data) or []
        except Exception:  # the robust parser should not raise; count, never crash
            self.frames_bad += 1
            return out
        for msg in messages:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                reason = str(getattr(msg, "reason", ""))
                if "signature" in reason.lower():
                    self.frames_rejected_signature += 1
                else:
                    self.frames_bad += 1
                continue
            if kind == "UNKNOWN" or kind.startswith("UNKNOWN"):
                self.frames_unknown += 1
                continue
            self.frames_received += 1
            out.append(msg)
        return out

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if self._serial is not None:
            try:
                self._serial.close()
            finally:
                self._serial = None

    def __enter__(self) -> "Link":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
