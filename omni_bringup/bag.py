"""rosbag2-compatible MCAP bags: writer, readers and crash recovery (no rclpy here).

Layout written (the one rosbag2 Jazzy's MCAP storage plugin writes):

    DIR/metadata.yaml      rosbag2 bag information, version 9
    DIR/<name>_0.mcap      MCAP, header profile "ros2"

* one schema per message type, named ``pkg/msg/Type``, encoding ``ros2msg``: the text of the
  installed ``share/pkg/msg/Type.msg`` followed by every dependency (depth first, sorted, each
  once), each after a newline, a line of 80 ``=`` and ``MSG: pkg/Type`` -- the rules of
  rosbag2_cpp's LocalMessageDefinitionSource, so readers that rebuild types from the schema text
  (rosbags, Foxglove) decode custom types such as omni_msgs without having them installed;
* channels with message encoding ``cdr`` and metadata ``offered_qos_profiles`` (a YAML string)
  and ``topic_type_hash`` (RIHS01, from ``share/pkg/msg/Type.json``);
* a Metadata record ``rosbag2`` with the serialized bag information, written on close.

Crash safety: a recorder may be killed with SIGKILL mid-flight.  The MCAP file is therefore
kept valid at every commit: the writer emits small chunks (at least every ``flush_period_s``)
and each commit writes the new chunk followed by a provisional Footer (summary_start = 0, i.e.
"no index: scan the data section") in one ``pwrite``; the next commit overwrites that footer.
A killed recorder leaves an unindexed but well-formed MCAP that rosbags and the mcap library
read up to the last commit.  ``metadata.yaml`` is written at start, whenever a topic is added
and every ``metadata_period_s`` (atomically, via rename), so its topic list is complete.
``recover(bag_dir)`` rewrites a damaged or unfinished bag into an indexed one, keeping every
record up to the first truncated or corrupt one.
"""

from __future__ import annotations

import json
import os
import re
import struct
import sys
import time
import zlib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

MCAP_MAGIC = b"\x89MCAP0\r\n"
# Footer record (opcode 0x02, length 20) with summary_start = summary_offset_start = 0 and crc 0:
# the MCAP way of saying "there is no summary section", followed by the closing magic.
PROVISIONAL_FOOTER = b"\x02" + struct.pack("<QQQI", 20, 0, 0, 0) + MCAP_MAGIC

ROS_DISTRO = "jazzy"
METADATA_VERSION = 9
DELIMITER = "=" * 80 + "\n"
PRIMITIVE_TYPES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string wstring".split()
)
# A field's type at the start of a line of a .msg file ("geometry_msgs/Vector3[] v" -> geometry_msgs/Vector3),
# the pattern rosbag2 uses to find dependencies (comment lines start with '#' and do not match).
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")

# rmw's "infinite" duration as rosbag2 Jazzy writes it in QoS YAML.
INFINITE_DURATION = {"sec": 2147483647, "nsec": 4294967295}


class BagError(ValueError):
    """A bag or a message type that cannot be written or read, with the reason."""


# ----------------------------------------------------------------------------------------------
# Message definitions and type hashes from the installed share/<pkg>/msg files
# ----------------------------------------------------------------------------------------------

def share_prefixes() -> list[Path]:
    """Install prefixes searched for ``share/<pkg>``: AMENT_PREFIX_PATH, then this interpreter's.

    The ROS wheels install into the virtualenv prefix without setting AMENT_PREFIX_PATH, so the
    interpreter prefix is always searched too.
    """
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for p in (sys.prefix, sys.base_prefix):
        if Path(p) not in prefixes:
            prefixes.append(Path(p))
    return prefixes


def split_type(type_name: str) -> tuple[str, str, str]:
    """'pkg/msg/Type' or 'pkg/Type' -> (pkg, 'msg', Type); BagError for anything else."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", p) for p in parts):
        raise BagError(f"message type {type_name!r} is not of the form pkg/msg/Type")
    return parts[0], parts[1], parts[2]


def full_type(type_name: str) -> str:
    """Normalise a type name to the rosbag2 form ``pkg/msg/Type``."""
    return "/".join(split_type(type_name))


def interface_file(type_name: str, suffix: str) -> Path:
    """``share/<pkg>/msg/<Type><suffix>`` in the first prefix that has it."""
    pkg, ns, name = split_type(type_name)
    searched = []
    for prefix in share_prefixes():
        candidate = prefix / "share" / pkg / ns / f"{name}{suffix}"
        if candidate.is_file():
            return candidate
        searched.append(str(prefix))
    raise BagError(
        f"no {pkg}/{ns}/{name}{suffix} under share/ of {', '.join(searched)}: is package {pkg!r} installed?"
    )


def _dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for match in _FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in PRIMITIVE_TYPES:
            continue
        deps.add(name if "/" in name else f"{package}/{name}")
    return sorted(deps)  # std::set order in rosbag2


def message_definition(type_name: str) -> str:
    """Complete ``ros2msg`` definition of a type, as rosbag2 stores it in the MCAP schema."""
    seen: set[str] = set()

    def text_of(name: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f"message definition of {type_name!r} nests too deeply")
        pkg, _, _ = split_type(name)
        text = interface_file(name, ".msg").read_text()
        for dep in _dependencies(text, pkg):
            if dep not in seen:
                seen.add(dep)
                text += "\n" + DELIMITER + f"MSG: {dep}\n" + text_of(dep, depth - 1)
        return text

    return text_of(full_type(type_name), 50)


def type_hash(type_name: str) -> str:
    """RIHS01 type-description hash of a type (``share/<pkg>/msg/<Type>.json``), '' if absent."""
    name = full_type(type_name)
    try:
        path = interface_file(name, ".json")
    except BagError:
        return ""
    data = json.loads(path.read_text())
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == name:
            return str(entry.get("hash_string", ""))
    return ""


# ----------------------------------------------------------------------------------------------
# QoS as rosbag2 Jazzy serializes it (v9: enum names as lower-case strings)
# ----------------------------------------------------------------------------------------------

def qos_dict(
    reliability: str = "reliable",
    durability: str = "volatile",
    history: str = "keep_last",
    depth: int = 10,
    deadline: dict | None = None,
    lifespan: dict | None = None,
    liveliness: str = "automatic",
    liveliness_lease_duration: dict | None = None,
    avoid_ros_namespace_conventions: bool = False,
) -> dict:
    """One offered QoS profile in the rosbag2 v9 form."""
    return {
        "history": history,
        "depth": int(depth),
        "reliability": reliability,
        "durability": durability,
        "deadline": dict(deadline or INFINITE_DURATION),
        "lifespan": dict(lifespan or INFINITE_DURATION),
        "liveliness": liveliness,
        "liveliness_lease_duration": dict(liveliness_lease_duration or INFINITE_DURATION),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


# ----------------------------------------------------------------------------------------------
# Writer
# ----------------------------------------------------------------------------------------------

class _CommitStream:
    """Sink for ``mcap.writer.Writer`` that keeps the file on disk a valid MCAP after each commit.

    The MCAP writer writes through ``write``/``tell``; bytes stay in memory until ``commit``,
    which writes them plus a provisional footer with one ``pwrite`` at the committed end.
    """

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pending = bytearray()
        self._committed = 0

    def write(self, data: bytes) -> int:
        self._pending += data
        return len(data)

    def tell(self) -> int:
        return self._committed + len(self._pending)

    def flush(self) -> None:  # the writer calls it; committing is explicit
        pass

    @property
    def has_pending(self) -> bool:
        return bool(self._pending)

    @property
    def size(self) -> int:
        return self._committed

    def commit(self, final: bool = False) -> None:
        data = bytes(self._pending) + (b"" if final else PROVISIONAL_FOOTER)
        offset, view = self._committed, memoryview(data)
        while view:
            written = os.pwrite(self._fd, view, offset)
            offset += written
            view = view[written:]
        self._committed += len(self._pending)
        self._pending.clear()
        if final:
            os.ftruncate(self._fd, self._committed)

    def close(self) -> None:
        if self._fd >= 0:
            os.fsync(self._fd)
            os.close(self._fd)
            self._fd = -1


@dataclass
class TopicInfo:
    name: str
    type: str
    channel_id: int
    qos: list[dict]
    type_hash: str
    count: int = 0


class BagWriter:
    """Write a rosbag2 (MCAP) bag from serialized CDR messages (e.g. ``rclpy.serialization``).

        with BagWriter("runs/x/bag") as bag:
            bag.add_topic("/omni/imu", "sensor_msgs/msg/Imu")
            bag.write("/omni/imu", cdr_bytes, log_time_ns)

    ``log_time_ns`` is the receive time; it is kept non-decreasing (a value before the previous
    one is raised to it) because readers of an unindexed, crash-left file require file order to
    be time order.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        chunk_size: int = 128 * 1024,
        flush_period_s: float = 0.25,
        metadata_period_s: float = 1.0,
        compression: str = "zstd",
        overwrite: bool = False,
        custom_data: dict[str, str] | None = None,
    ):
        from mcap.writer import CompressionType, Writer

        if flush_period_s <= 0 or metadata_period_s <= 0:
            raise BagError(f"flush_period_s={flush_period_s}, metadata_period_s={metadata_period_s}: must be > 0")
        self.path = Path(path)
        if self.path.exists():
            if not overwrite and any(self.path.iterdir()):
                raise BagError(f"bag directory {str(self.path)!r} exists and is not empty")
            for child in self.path.glob("*.mcap"):
                child.unlink()
        self.path.mkdir(parents=True, exist_ok=True)
        self.file_name = f"{self.path.name}_0.mcap"
        self._stream = _CommitStream(self.path / self.file_name)
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in comp:
            raise BagError(f"compression {compression!r} not one of {sorted(comp)}")
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=comp[compression])
        self._writer.start(profile="ros2", library="omni_bringup.bag (mcap python)")
        self._stream.commit()
        self.topics: dict[str, TopicInfo] = {}
        self._schemas: dict[str, int] = {}
        self.custom_data = dict(custom_data or {})
        self.flush_period_s = flush_period_s
        self.metadata_period_s = metadata_period_s
        self.message_count = 0
        self.start_ns: int | None = None
        self.end_ns = 0
        self._last_log_ns = 0
        now = time.monotonic()
        self._last_flush = now
        self._last_metadata = now
        self._closed = False
        self.write_metadata()

    # -- topics and messages -------------------------------------------------------------------

    def add_topic(self, name: str, type_name: str, qos: Sequence[dict] | None = None) -> TopicInfo:
        """Register a topic (idempotent for the same type); its schema is read from share/."""
        type_name = full_type(type_name)
        if name in self.topics:
            if self.topics[name].type != type_name:
                raise BagError(f"topic {name!r} already recorded as {self.topics[name].type}, not {type_name}")
            return self.topics[name]
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding="ros2msg", data=message_definition(type_name).encode()
            )
        profiles = list(qos) if qos else [qos_dict()]
        digest = type_hash(type_name)
        channel_id = self._writer.register_channel(
            topic=name,
            message_encoding="cdr",
            schema_id=self._schemas[type_name],
            metadata={
                "offered_qos_profiles": yaml.safe_dump(profiles, sort_keys=False),
                "topic_type_hash": digest,
            },
        )
        info = TopicInfo(name, type_name, channel_id, profiles, digest)
        self.topics[name] = info
        self.write_metadata()
        return info

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one serialized message; ``topic`` must have been added."""
        info = self.topics.get(topic)
        if info is None:
            raise BagError(f"topic {topic!r} not added to the bag (known: {sorted(self.topics)})")
        log_time_ns = max(int(log_time_ns), self._last_log_ns)
        self._last_log_ns = log_time_ns
        self._writer.add_message(
            channel_id=info.channel_id,
            log_time=log_time_ns,
            data=bytes(data),
            publish_time=log_time_ns if publish_time_ns is None else int(publish_time_ns),
            sequence=info.count,
        )
        info.count += 1
        self.message_count += 1
        if self.start_ns is None:
            self.start_ns = log_time_ns
        self.end_ns = log_time_ns
        if self._stream.has_pending:  # the writer finished a full chunk
            self._stream.commit()
        self.tick()

    def tick(self) -> None:
        """Flush the open chunk / metadata.yaml when their periods are over (call it from a timer too)."""
        now = time.monotonic()
        if now - self._last_flush >= self.flush_period_s:
            self.flush()
        if now - self._last_metadata >= self.metadata_period_s:
            self.write_metadata()

    def flush(self) -> None:
        """Close the open chunk and commit it: everything written so far survives a SIGKILL."""
        self._writer.flush()
        if self._stream.has_pending:
            self._stream.commit()
        self._last_flush = time.monotonic()

    # -- metadata ------------------------------------------------------------------------------

    def bag_information(self) -> dict:
        """The rosbag2_bagfile_information mapping (version 9) for what has been written so far."""
        start = self.start_ns or 0
        duration = (self.end_ns - start) if self.message_count else 0
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.message_count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.type,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": t.qos,
                        "type_description_hash": t.type_hash,
                    },
                    "message_count": t.count,
                }
                for t in self.topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_name],
            "files": [
                {
                    "path": self.file_name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": self.message_count,
                }
            ],
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": ROS_DISTRO,
        }

    def write_metadata(self) -> None:
        write_metadata_yaml(self.path, self.bag_information())
        self._last_metadata = time.monotonic()

    # -- closing -------------------------------------------------------------------------------

    def close(self) -> None:
        """Finish the MCAP (summary, indexes, 'rosbag2' metadata record) and metadata.yaml."""
        if self._closed:
            return
        self._closed = True
        info = self.bag_information()
        self._writer.add_metadata(
            "rosbag2", {"serialized_metadata": yaml.safe_dump(info, sort_keys=False)}
        )
        self._writer.finish()
        self._stream.commit(final=True)
        self._stream.close()
        write_metadata_yaml(self.path, info)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @property
    def mcap_path(self) -> Path:
        return self.path / self.file_name


def write_metadata_yaml(bag_dir: Path, info: dict) -> None:
    """Atomically (write + rename) replace ``metadata.yaml``: a kill leaves the old or the new one."""
    tmp = bag_dir / "metadata.yaml.tmp"
    tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False))
    os.replace(tmp, bag_dir / "metadata.yaml")


# ----------------------------------------------------------------------------------------------
# Readers
# ----------------------------------------------------------------------------------------------

def mcap_files(bag: str | os.PathLike) -> list[Path]:
    """The MCAP files of a bag directory (from metadata.yaml, else by glob) or the file itself."""
    path = Path(bag)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagError(f"bag {str(path)!r} does not exist")
    meta = path / "metadata.yaml"
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            files = [path / Path(p).name for p in info["relative_file_paths"]]
            if all(f.is_file() for f in files):
                return files
        except (KeyError, TypeError, yaml.YAMLError):
            pass
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"bag directory {str(path)!r} has no .mcap file")
    return files


@dataclass
class RawMessage:
    topic: str
    type: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass
class ScanResult:
    """What a tolerant scan of an MCAP file found."""

    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)  # id -> (name, encoding, data)
    channels: dict[int, tuple[str, int, str, dict]] = field(default_factory=dict)  # id -> (topic, schema, enc, meta)
    messages: list[RawMessage] = field(default_factory=list)
    metadata: dict[str, dict] = field(default_factory=dict)
    complete: bool = False  # a footer was reached
    stopped_at: int = 0  # file offset where scanning stopped
    problem: str = ""  # why it stopped early ('' when complete)


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise BagError(f"unsupported chunk compression {compression!r}")


def scan_mcap(path: str | os.PathLike) -> ScanResult:
    """Read every record of an MCAP file in file order, stopping at the first truncated/corrupt one.

    This is the crash-recovery reader: it needs neither a summary nor a footer, checks chunk
    CRCs, and reports where and why it stopped.
    """
    raw = Path(path).read_bytes()
    result = ScanResult()
    if raw[:8] != MCAP_MAGIC:
        raise BagError(f"{path}: not an MCAP file (bad magic)")
    pos = 8

    def string(buf: bytes, off: int) -> tuple[str, int]:
        (n,) = struct.unpack_from("<I", buf, off)
        return buf[off + 4 : off + 4 + n].decode(), off + 4 + n

    def records(buf: bytes, start: int, end: int, top: bool) -> Iterator[tuple[int, int, bytes]]:
        off = start
        while off < end:
            if off + 9 > end:
                raise BagError(f"truncated record header at offset {off}")
            op = buf[off]
            (length,) = struct.unpack_from("<Q", buf, off + 1)
            body_start = off + 9
            if body_start + length > end:
                raise BagError(f"truncated record (opcode 0x{op:02x}) at offset {off}")
            yield op, off, buf[body_start : body_start + length]
            off = body_start + length
            if top:
                result.stopped_at = off

    def handle(op: int, body: bytes) -> None:
        if op == 0x03:  # Schema
            (sid,) = struct.unpack_from("<H", body, 0)
            name, o = string(body, 2)
            enc, o = string(body, o)
            (n,) = struct.unpack_from("<I", body, o)
            result.schemas[sid] = (name, enc, body[o + 4 : o + 4 + n])
        elif op == 0x04:  # Channel
            cid, sid = struct.unpack_from("<HH", body, 0)
            topic, o = string(body, 4)
            enc, o = string(body, o)
            (n,) = struct.unpack_from("<I", body, o)
            o += 4
            meta, end = {}, o + n
            while o < end:
                k, o = string(body, o)
                v, o = string(body, o)
                meta[k] = v
            result.channels[cid] = (topic, sid, enc, meta)
        elif op == 0x05:  # Message
            cid, _seq, log_t, pub_t = struct.unpack_from("<HIQQ", body, 0)
            topic, sid = result.channels[cid][0], result.channels[cid][1]
            type_name = result.schemas.get(sid, ("", "", b""))[0]
            result.messages.append(RawMessage(topic, type_name, log_t, pub_t, body[22:]))
        elif op == 0x0C:  # Metadata
            name, o = string(body, 0)
            (n,) = struct.unpack_from("<I", body, o)
            o += 4
            meta, end = {}, o + n
            while o < end:
                k, o = string(body, o)
                v, o = string(body, o)
                meta[k] = v
            result.metadata[name] = meta

    try:
        for op, off, body in records(raw, pos, len(raw), top=True):
            if op == 0x02:  # Footer: the data section (and summary) is over
                result.complete = True
                break
            if op == 0x0F:  # DataEnd: the rest is the summary, which repeats what we have
                result.complete = True
                break
            if op == 0x06:  # Chunk
                _start, _end, usize, crc = struct.unpack_from("<QQQI", body, 0)
                comp, o = string(body, 28)
                (csize,) = struct.unpack_from("<Q", body, o)
                data = _decompress(comp, body[o + 8 : o + 8 + csize], usize)
                if len(data) != usize or (crc and zlib.crc32(data) != crc):
                    raise BagError(f"corrupt chunk at offset {off} (size or CRC mismatch)")
                for op2, _off2, body2 in records(data, 0, len(data), top=False):
                    handle(op2, body2)
            else:
                handle(op, body)
    except Exception as error:  # noqa: BLE001 -- any malformed record ends the scan
        result.problem = str(error) or type(error).__name__
    return result


def recover(bag: str | os.PathLike, out: str | os.PathLike | None = None) -> dict:
    """Rewrite an unfinished or damaged bag into an indexed one (like ``ros2 bag reindex``).

    Keeps every message up to the first truncated or corrupt record.  ``out`` defaults to the
    bag itself (the old MCAP is replaced).  Returns {'messages': n, 'topics': {...}, 'problem': str}.
    """
    bag_dir = Path(bag)
    files = mcap_files(bag_dir)
    scans = [scan_mcap(f) for f in files]
    target = Path(out) if out is not None else bag_dir.with_name(bag_dir.name + ".recovering")
    if target.exists():
        raise BagError(f"{target} exists")
    writer = BagWriter(target, flush_period_s=3600, metadata_period_s=3600)
    counts: dict[str, int] = {}
    problems = []
    for f, scan in zip(files, scans):
        if scan.problem:
            problems.append(f"{f.name}: {scan.problem}")
        for cid, (topic, sid, _enc, meta) in sorted(scan.channels.items()):
            type_name = scan.schemas.get(sid, ("",))[0]
            qos = yaml.safe_load(meta.get("offered_qos_profiles", "[]")) or None
            if type_name:
                _add_topic_with_schema(writer, topic, type_name, qos, scan.schemas[sid][2], meta.get("topic_type_hash", ""))
        for m in sorted(scan.messages, key=lambda m: m.log_time_ns):
            if m.topic in writer.topics:
                writer.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns)
                counts[m.topic] = counts.get(m.topic, 0) + 1
    writer.close()
    if out is None:
        # Swap the recovered files into the original directory, metadata last.
        for f in files:
            f.unlink()
        new_mcap = target / writer.file_name
        final_name = f"{bag_dir.name}_0.mcap"
        os.replace(new_mcap, bag_dir / final_name)
        info = yaml.safe_load((target / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        info["relative_file_paths"] = [final_name]
        info["files"][0]["path"] = final_name
        write_metadata_yaml(bag_dir, info)
        for child in target.iterdir():
            child.unlink()
        target.rmdir()
    return {"messages": sum(counts.values()), "topics": counts, "problem": "; ".join(problems)}


def _add_topic_with_schema(writer: BagWriter, topic: str, type_name: str, qos, schema: bytes, digest: str) -> None:
    """Register a topic with the schema text and hash found in a bag (the type need not be installed)."""
    if topic in writer.topics:
        return
    if type_name not in writer._schemas:
        writer._schemas[type_name] = writer._writer.register_schema(name=type_name, encoding="ros2msg", data=schema)
    profiles = list(qos) if qos else [qos_dict()]
    cid = writer._writer.register_channel(
        topic=topic,
        message_encoding="cdr",
        schema_id=writer._schemas[type_name],
        metadata={"offered_qos_profiles": yaml.safe_dump(profiles, sort_keys=False), "topic_type_hash": digest},
    )
    writer.topics[topic] = TopicInfo(topic, type_name, cid, profiles, digest)
    writer.write_metadata()


def iter_raw(bag: str | os.PathLike, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
    """Serialized messages of a bag in time order, via rosbags (indexed or crash-left files).

    Falls back to the tolerant scanner when rosbags refuses the file (e.g. a torn last write).
    """
    wanted = set(topics) if topics is not None else None
    try:
        from rosbags.rosbag2 import Reader

        with Reader(Path(bag)) as reader:
            conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
            for conn, t_ns, data in reader.messages(connections=conns):
                yield RawMessage(conn.topic, conn.msgtype, t_ns, t_ns, bytes(data))
        return
    except Exception as error:  # noqa: BLE001 -- any reader failure: use the tolerant path
        if not _is_reader_error(error):
            raise
    for f in mcap_files(bag):
        scan = scan_mcap(f)
        for m in sorted(scan.messages, key=lambda m: m.log_time_ns):
            if wanted is None or m.topic in wanted:
                yield m


def iter_raw_publish_order(bag: str | os.PathLike, topics: Iterable[str]) -> list[RawMessage]:
    """Serialized messages of ``topics`` in the order they were published.

    A bag's log time is when the recorder took a message; the recorder drains each topic's queue
    in turn, so across topics its log order can be off by hundreds of messages (in a lockstep
    bag, /clock logged in batches after 0.2 s of imu).  The publish time is the writer's source
    timestamp (this recorder and rosbag2 both store it), one host clock for every publisher: the
    order a node on that host received them in, which is what a rerun must feed.  Ties keep
    their log order.
    """
    wanted = set(topics)
    messages: list[RawMessage] = []
    for f in mcap_files(bag):
        try:
            from mcap.reader import make_reader

            with open(f, "rb") as stream:
                reader = make_reader(stream)
                found = [RawMessage(channel.topic, schema.name if schema else "", m.log_time, m.publish_time,
                                    bytes(m.data))
                         for schema, channel, m in reader.iter_messages(topics=sorted(wanted))]
        except Exception:  # noqa: BLE001 -- a torn file (killed recorder): the tolerant scanner
            found = [m for m in scan_mcap(f).messages if m.topic in wanted]
        found.sort(key=lambda m: m.log_time_ns)
        messages.extend(found)
    order = sorted(range(len(messages)), key=lambda i: (messages[i].publish_time_ns, i))
    return [messages[i] for i in order]


def check_readable(bag: str | os.PathLike) -> Path:
    """``bag`` if rosbags can open it as a rosbag2 bag, else ValueError naming the path and the reason.

    What ``omni plot`` and ``omni replay`` call first, so that an empty directory, a garbage
    file or a bag left unindexed by a killed recorder gets one line, not a reader traceback.
    """
    from rosbags.rosbag2 import Reader

    path = Path(bag)
    if not path.exists():
        raise ValueError(f"bag {str(path)!r} does not exist")
    if path.is_dir() and not (path / "metadata.yaml").is_file() and not any(path.glob("*.mcap")):
        raise ValueError(f"{path} is not a bag: it has no metadata.yaml and no .mcap file")
    for f in mcap_files(path) if path.is_dir() else [path]:
        with open(f, "rb") as fh:
            magic = fh.read(len(MCAP_MAGIC))
        if magic != MCAP_MAGIC:
            raise ValueError(f"{f} is not an MCAP file (it starts with {magic!r}, not {MCAP_MAGIC!r})")
    try:
        with Reader(path):
            pass
    except Exception as error:  # noqa: BLE001 -- whatever the reader says becomes the one line
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        hint = ""
        if "end magic" in reason or "summary" in reason.lower() or "index" in reason.lower():
            hint = f"; a bag left by a killed recorder is made readable with `omni record {path} --recover`"
        raise ValueError(f"{path} is not a readable rosbag2 bag: {reason}{hint}") from None
    return path


def _is_reader_error(error: Exception) -> bool:
    try:
        from rosbags.rosbag2 import ReaderError
    except ImportError:  # pragma: no cover
        return True
    return isinstance(error, (ReaderError, BagError))


def sim_time_log_offset_ns(bag: str | os.PathLike) -> int:
    """What the recorder added to simulation time for the log time (omni_bringup.recorder: a
    lockstep bag starts on its recording day, not in 1970); 0 for a bag logged on wall time."""
    meta = Path(bag) / "metadata.yaml"
    if not meta.is_file():
        return 0
    info = yaml.safe_load(meta.read_text()).get("rosbag2_bagfile_information", {})
    return int((info.get("custom_data") or {}).get("sim_time_log_offset_ns", 0))


def bag_summary(bag: str | os.PathLike) -> dict:
    """Per-topic type, count, first/last log time and rate (Hz) of a bag; via iter_raw."""
    topics: dict[str, dict] = {}
    for m in iter_raw(bag):
        t = topics.setdefault(m.topic, {"type": m.type, "count": 0, "first_ns": m.log_time_ns, "last_ns": m.log_time_ns})
        t["count"] += 1
        t["last_ns"] = m.log_time_ns
    for t in topics.values():
        span = (t["last_ns"] - t["first_ns"]) * 1e-9
        t["rate_hz"] = (t["count"] - 1) / span if span > 0 and t["count"] > 1 else 0.0
    return topics


def read_decoded(bag: str | os.PathLike, topics: Iterable[str] | None = None) -> dict[str, list[tuple[int, Any]]]:
    """Decode messages with rosbags (types built from the bag's schema text, custom types too).

    Returns topic -> [(log_time_ns, message object with the .msg field names)].  Works on
    finished and on crash-left bags; no rclpy needed.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    wanted = set(topics) if topics is not None else None
    out: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for conn, t_ns, data in reader.messages(connections=conns):
            out.setdefault(conn.topic, []).append((t_ns, reader.deserialize(data, conn.msgtype)))
    return out
