"""rosbag2 MCAP bags: layout, rosbags compatibility (custom types from the schema text), crash safety."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from omni_bringup import bag

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable

# A custom interface package that exists only in a temporary prefix: rosbags has never heard
# of it, so reading it back proves that the types are rebuilt from the schema text in the bag.
FAKE_MSGS = {
    "Sample.msg": "# a custom message\nstd_msgs/Header header\nInner[] items\nfloat64[3] v\nbool ok\n",
    "Inner.msg": "string name\ngeometry_msgs/Vector3 force\nuint32 COUNT=3\n",
}


@pytest.fixture
def fake_prefix(tmp_path, monkeypatch):
    share = tmp_path / "prefix" / "share" / "omni_fake_msgs" / "msg"
    share.mkdir(parents=True)
    for name, text in FAKE_MSGS.items():
        (share / name).write_text(text)
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path / "prefix"))
    return tmp_path / "prefix"


def test_message_definition_follows_rosbag2_rules(fake_prefix):
    text = bag.message_definition("omni_fake_msgs/msg/Sample")
    sep = "\n" + "=" * 80 + "\n"
    parts = text.split(sep)
    assert parts[0] == FAKE_MSGS["Sample.msg"]
    # Depth first, sorted, each dependency once, relative names qualified with the package.
    names = [p.split("\n", 1)[0] for p in parts[1:]]
    assert names == [
        "MSG: omni_fake_msgs/Inner",
        "MSG: geometry_msgs/Vector3",
        "MSG: std_msgs/Header",
        "MSG: builtin_interfaces/Time",
    ]
    assert bag.type_hash("geometry_msgs/msg/Vector3").startswith("RIHS01_")
    with pytest.raises(bag.BagError, match="no_such_pkg"):
        bag.message_definition("no_such_pkg/msg/X")
    with pytest.raises(bag.BagError, match="pkg/msg/Type"):
        bag.split_type("not a type")


def _std_messages(n):
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message

    out = []
    for i in range(n):
        m = PoseStamped()
        m.header.frame_id = "world"
        m.pose.position.x = float(i)
        m.pose.orientation.w = 1.0
        out.append(serialize_message(m))
    return out


def _fake_typestore():
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name, text in FAKE_MSGS.items():
        types.update(get_types_from_msg(text, f"omni_fake_msgs/msg/{name[:-4]}"))
    store.register(types)
    return store


def test_bag_layout_and_rosbags_reads_std_and_custom_types(tmp_path, fake_prefix):
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Reader

    store = _fake_typestore()
    Sample = store.types["omni_fake_msgs/msg/Sample"]
    Inner = store.types["omni_fake_msgs/msg/Inner"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    Vector3 = store.types["geometry_msgs/msg/Vector3"]
    import numpy as np

    path = tmp_path / "run"
    poses = _std_messages(200)
    t0 = 1_700_000_000_000_000_000
    with bag.BagWriter(path) as w:
        w.add_topic("/omni/mocap/pose", "geometry_msgs/msg/PoseStamped",
                    [bag.qos_dict(reliability="best_effort", depth=5)])
        w.add_topic("/omni/sample", "omni_fake_msgs/msg/Sample")
        for i, data in enumerate(poses):
            w.write("/omni/mocap/pose", data, t0 + i * 5_000_000)
            if i % 4 == 0:
                msg = Sample(
                    header=Header(stamp=Time(sec=i, nanosec=7), frame_id="base_link"),
                    items=[Inner(name=f"r{i}", force=Vector3(x=1.0, y=float(i), z=-2.0))],
                    v=np.array([1.0, 2.0, float(i)]),
                    ok=bool(i % 8 == 0),
                )
                w.write("/omni/sample", store.serialize_cdr(msg, "omni_fake_msgs/msg/Sample"), t0 + i * 5_000_000)

    assert sorted(os.listdir(path)) == ["metadata.yaml", "run_0.mcap"]
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap" and info["message_count"] == 250
    pose_meta = info["topics_with_message_count"][0]
    assert pose_meta["message_count"] == 200
    assert pose_meta["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
    assert pose_meta["topic_metadata"]["type_description_hash"] == bag.type_hash("geometry_msgs/msg/PoseStamped")
    assert info["duration"]["nanoseconds"] == 199 * 5_000_000

    from mcap.reader import make_reader

    with open(path / "run_0.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert schemas["omni_fake_msgs/msg/Sample"].encoding == "ros2msg"
        chans = {c.topic: c for c in summary.channels.values()}
        assert chans["/omni/sample"].message_encoding == "cdr"
        assert set(chans["/omni/sample"].metadata) == {"offered_qos_profiles", "topic_type_hash"}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        stored = yaml.safe_load(meta["rosbag2"]["serialized_metadata"])
        assert stored["message_count"] == 250

    with Reader(path) as r:
        assert {c.topic: c.msgcount for c in r.connections} == {"/omni/mocap/pose": 200, "/omni/sample": 50}

    # AnyReader with the stock Jazzy store: the custom type comes from the schema text only.
    with AnyReader([path]) as r:
        got = {}
        for conn, t, data in r.messages():
            got.setdefault(conn.topic, []).append((t, r.deserialize(data, conn.msgtype)))
    xs = [m.pose.position.x for _, m in got["/omni/mocap/pose"]]
    assert xs == [float(i) for i in range(200)]
    last = got["/omni/sample"][-1][1]
    assert last.items[0].name == "r196" and last.items[0].force.y == 196.0
    assert list(last.v) == [1.0, 2.0, 196.0] and last.ok is False and last.header.frame_id == "base_link"
    assert got["/omni/sample"][-1][0] == t0 + 196 * 5_000_000


def test_omni_msgs_types_round_trip(tmp_path):
    msgs = pytest.importorskip("omni_msgs.msg")
    if not hasattr(msgs, "RotorCommand"):
        pytest.skip("omni_msgs not built in this environment")
    from rclpy.serialization import serialize_message

    cmd = msgs.RotorCommand()
    cmd.speed_cmd_rad_s = [100.0 * i for i in range(8)]
    cmd.thrust_cmd_n = [0.5 * i for i in range(8)]
    cmd.bias_n = [1.0, -2.0]
    cmd.reversal_locked = [False] * 7 + [True]
    cmd.scale = 0.75
    cmd.wrench_achieved.force.z = 9.81
    full = msgs.FullState()
    full.position.x = 1.5
    full.orientation.w = 1.0
    with bag.BagWriter(tmp_path / "b") as w:
        w.add_topic("/omni/rotor/command", "omni_msgs/msg/RotorCommand")
        w.add_topic("/omni/reference/setpoint", "omni_msgs/msg/FullState")
        w.write("/omni/rotor/command", serialize_message(cmd), 10)
        w.write("/omni/reference/setpoint", serialize_message(full), 20)
    got = bag.read_decoded(tmp_path / "b")
    rc = got["/omni/rotor/command"][0][1]
    assert list(rc.speed_cmd_rad_s) == [100.0 * i for i in range(8)]
    assert list(rc.bias_n) == [1.0, -2.0] and list(rc.reversal_locked)[-1] and rc.scale == 0.75
    assert rc.wrench_achieved.force.z == 9.81
    assert got["/omni/reference/setpoint"][0][1].position.x == 1.5


_CRASHING_WRITER = r"""
import os, sys, time
sys.path.insert(0, {repo!r})
from omni_bringup import bag
w = bag.BagWriter({path!r}, flush_period_s=0.05, metadata_period_s=0.2)
w.add_topic("/x", "geometry_msgs/msg/Vector3")
import struct
for i in range(4000):
    # CDR of Vector3: 4-byte encapsulation header + 3 little-endian doubles.
    w.write("/x", b"\x00\x01\x00\x00" + struct.pack("<3d", i, 0, 0), 1_000_000 * i)
    if i == 3000:
        os._exit(0)  # no close(): what a SIGKILL leaves
"""


def test_unclosed_bag_is_readable_and_recoverable(tmp_path):
    from rosbags.highlevel import AnyReader

    path = tmp_path / "crash"
    subprocess.run([PY, "-c", _CRASHING_WRITER.format(repo=str(REPO), path=str(path))], check=True, timeout=60)
    with AnyReader([path]) as r:
        xs = [r.deserialize(d, c.msgtype).x for c, _, d in r.messages()]
    # Everything up to the last 0.05 s flush survives; the writer is fast, so that is most of it.
    assert len(xs) > 0 and xs == [float(i) for i in range(len(xs))]
    scan = bag.scan_mcap(path / "crash_0.mcap")
    assert not scan.problem and len(scan.messages) == len(xs)
    # Recovery re-indexes in place: a summary appears and the counts in metadata.yaml are right.
    result = bag.recover(path)
    assert result["messages"] == len(xs)
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == len(xs)
    from mcap.reader import make_reader

    with open(path / "crash_0.mcap", "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == len(xs)


def test_torn_file_is_scanned_up_to_the_damage(tmp_path):
    path = tmp_path / "torn"
    with bag.BagWriter(path, chunk_size=2048) as w:
        w.add_topic("/x", "std_msgs/msg/String")
        for i in range(500):
            w.write("/x", b"\x00\x01\x00\x00" + (6).to_bytes(4, "little") + f"m{i:04d}\x00".encode()[:6], i)
    mcap = path / "torn_0.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])  # a write cut short in the middle of a chunk
    scan = bag.scan_mcap(mcap)
    assert scan.problem and not scan.complete
    assert 100 < len(scan.messages) < 500
    # iter_raw falls back to the scanner when rosbags refuses the file.
    assert sum(1 for _ in bag.iter_raw(path)) == len(scan.messages)


_PUBLISHER = r"""
import sys, rclpy
from rclpy.node import Node
from geometry_msgs.msg import PoseStamped
rclpy.init()
node = Node("kill_test_publisher")
pub = node.create_publisher(PoseStamped, sys.argv[1], 50)
count = 0
def tick():
    global count
    m = PoseStamped()
    m.header.stamp = node.get_clock().now().to_msg()
    m.pose.position.x = float(count)
    pub.publish(m)
    count += 1
node.create_timer(1.0 / float(sys.argv[2]), tick)
try:
    rclpy.spin(node)
except BaseException:
    pass
"""


@pytest.mark.graph
def test_sigkill_recorder_leaves_readable_bag(tmp_path):
    """Recorder on a 400 Hz publisher, SIGKILLed after ~3 s: rosbags reads it up to about the kill."""
    from rosbags.highlevel import AnyReader

    from omni_bringup.graph import free_domain_id

    # A domain reserved machine-wide: other engineers' graphs and tests run on this host too.
    env = dict(os.environ, PYTHONPATH=str(REPO), ROS_DOMAIN_ID=str(free_domain_id()))
    topic = "/kill_test/pose"
    pub = subprocess.Popen([PY, "-c", _PUBLISHER, topic, "400"], env=env)
    path = tmp_path / "killed"
    rec = subprocess.Popen([PY, "-m", "omni_bringup.cli", "record", str(path), topic], env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        # Wait until the recorder has really started writing, then give it ~3 s.
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            mc = path / "killed_0.mcap"
            if mc.exists() and mc.stat().st_size > 2000:
                break
            time.sleep(0.1)
        else:
            pytest.fail("recorder never wrote a chunk")
        time.sleep(3.0)
        kill_ns = time.time_ns()
        rec.send_signal(signal.SIGKILL)
        rec.wait(timeout=10)
    finally:
        for p in (rec, pub):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
    with AnyReader([path]) as r:
        rows = [(t, r.deserialize(d, c.msgtype)) for c, t, d in r.messages()]
    last_t = rows[-1][0]
    first_x, last_x = rows[0][1].pose.position.x, rows[-1][1].pose.position.x
    print(f"kill test: {len(rows)} messages readable ({first_x:.0f}..{last_x:.0f}), bag ends "
          f"{(kill_ns - last_t) * 1e-9:.3f} s before the SIGKILL, {sum(f.stat().st_size for f in path.iterdir())} bytes")
    assert len(rows) > 300, f"only {len(rows)} messages"
    # The flush period is 0.25 s; allow for the machine's stalls.
    assert kill_ns - last_t < 1.0e9, f"bag ends {(kill_ns - last_t) * 1e-9:.2f} s before the kill"
    xs = [m.pose.position.x for _, m in rows]
    assert xs == sorted(xs)
    # (Almost) no gap inside: the recorder keeps up with 400 Hz.
    assert len(xs) >= 0.99 * (xs[-1] - xs[0] + 1)


def test_bag_and_report_modules_work_without_rclpy(tmp_path):
    """Writing, reading and plotting need no ROS install: rclpy and *_msgs imports are blocked here."""
    script = f"""
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name == 'rclpy' or name.startswith('rclpy.') or name.endswith('_msgs') or '_msgs.' in name:
            raise ImportError('blocked: ' + name)
sys.meta_path.insert(0, Block())
sys.path.insert(0, {str(REPO)!r})
import struct
from omni_bringup import bag, report
with bag.BagWriter({str(tmp_path / 'b')!r}) as w:
    w.add_topic('/v', 'geometry_msgs/msg/Vector3')
    for i in range(10):
        w.write('/v', b'\\x00\\x01\\x00\\x00' + struct.pack('<3d', i, 2.0, 3.0), i)
rows = bag.read_decoded({str(tmp_path / 'b')!r})['/v']
assert [m.x for _, m in rows] == [float(i) for i in range(10)]
try:  # a bag without a flight: refused by name, no figure (and no rclpy needed to say so)
    report.report({str(tmp_path / 'b')!r}, {str(tmp_path / 'r.png')!r})
    raise SystemExit('report wrote a figure of a bag without a flight')
except ValueError as error:
    assert 'holds no flight' in str(error) and '/v' in str(error), error
data = report.load_flight({str(tmp_path / 'b')!r})
assert data['topics']['/v']['count'] == 10 and 't' not in data
print('ok')
"""
    result = subprocess.run([PY, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and "ok" in result.stdout, result.stderr


def test_publish_order_undoes_a_recorders_per_topic_batches(tmp_path):
    """A recorder that drained /clock after a batch of poses logs them out of the order they were
    sent; a rerun feeds the publish order (the writers' source timestamps), ties in log order."""
    path = tmp_path / "run"
    poses = _std_messages(6)
    t0 = 1_700_000_000_000_000_000
    with bag.BagWriter(path) as w:
        w.add_topic("/omni/mocap/pose", "geometry_msgs/msg/PoseStamped")
        w.add_topic("/clock", "geometry_msgs/msg/PoseStamped")
        # Sent alternately pose, clock, pose, clock, ... (publish times 0, 1, 2, ...); logged poses
        # first.  The last two poses share one publish time.
        sent = [0, 2, 4, 6, 8, 8]
        for i, data in enumerate(poses):
            w.write("/omni/mocap/pose", data, t0 + i, t0 + sent[i])
        for i, data in enumerate(poses[:3]):
            w.write("/clock", data, t0 + 10 + i, t0 + 2 * i + 1)
    order = [(m.topic, m.publish_time_ns - t0) for m in bag.iter_raw_publish_order(path, ["/clock", "/omni/mocap/pose"])]
    assert order == [("/omni/mocap/pose", 0), ("/clock", 1), ("/omni/mocap/pose", 2), ("/clock", 3),
                     ("/omni/mocap/pose", 4), ("/clock", 5), ("/omni/mocap/pose", 6), ("/omni/mocap/pose", 8),
                     ("/omni/mocap/pose", 8)]
    xs = [m.data for m in bag.iter_raw_publish_order(path, ["/omni/mocap/pose"])]
    assert xs == poses  # equal publish times keep their log order
