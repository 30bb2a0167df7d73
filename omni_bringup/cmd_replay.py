"""``omni replay BAG``: republish a bag with its timing, or re-run one node against it.

* ``omni replay BAG [--rate X | --fast] [--topics T...]``: every recorded message is published
  again (serialized bytes, unchanged) on its topic with the offered QoS recorded in the bag, at
  the recorded receive times scaled by ``1/X`` (``--fast``: as fast as possible).
* ``omni replay BAG --rerun NODE``: the node (one of omni_ros.topics.NODES) is built in
  this process with the parameters the graph gave it (params files, the bag's profile and
  scenario from its custom_data, ``-p NODE.PARAM=VALUE`` overrides); its subscriptions' callbacks
  are fed the recorded input messages in recorded order -- i.e. the node's own conversion
  functions and core step run, nothing is re-implemented -- and what it publishes is captured
  and compared with the recorded outputs, stamp by stamp, field by field.  For a lockstep bag
  every difference is zero (wall-clock fields such as ``compute_time_s`` are listed apart).
"""

from __future__ import annotations

import argparse
import json
import math
import random
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from omni_ros import topics

# Fields measured on the wall clock: they differ between any two runs and are reported apart.
WALL_CLOCK_FIELDS = ("compute_time_s",)
# Not compared by --rerun: ROS's own topics, and tf2's, which several nodes share (the estimate from
# mocap_bridge, the ground truth and rotor frames from the plant) -- each is a copy of a state topic
# that is compared.
# /diagnostics: the nodes' 1 Hz health reports, on steady time (not data a rerun reproduces).
IGNORED_TOPICS = ("/rosout", "/parameter_events", topics.DIAGNOSTICS_TOPIC, *topics.TF_TOPICS)
# History of each republishing writer (the recorder's readers keep 1000 too).
REPUBLISH_DEPTH = 1000
# Longest wait for the subscribers' acknowledgements of the last samples before exiting.
ACK_WAIT_S = 5.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 bag directory")
    speed = parser.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1 = recorded timing)")
    speed.add_argument("--fast", action="store_true", help="publish as fast as possible")
    parser.add_argument("--topics", nargs="+", default=None, help="republish only these topics")
    parser.add_argument("--wait", type=float, default=2.0,
                        help="wait up to S seconds for every topic to have a subscriber before playing (default 2)")
    parser.add_argument("--rerun", metavar="NODE", default=None,
                        help="re-run NODE on the recorded inputs and compare its outputs with the recorded ones")
    parser.add_argument("--profile", default=None, help="--rerun: profile (default: the bag's, else paper)")
    parser.add_argument("--params", nargs="+", metavar="FILE", default=None, help="--rerun: params files")
    parser.add_argument("-p", "--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="--rerun: override a node parameter")
    parser.add_argument("--json", action="store_true", help="--rerun: print the comparison as JSON")


# ----------------------------------------------------------------------------------------------
# Republishing
# ----------------------------------------------------------------------------------------------

def _qos_from_bag(profiles: list) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    p = profiles[0] if profiles else None
    reliable = p is None or p.reliability.name.lower() == "reliable"
    transient = p is not None and p.durability.name.lower() == "transient_local"
    # Deep enough that a subscriber falling behind for a moment (a recorder on a loaded machine)
    # does not lose samples: a reliable keep-last writer drops its oldest ones even unacknowledged.
    depth = max(REPUBLISH_DEPTH, int(getattr(p, "depth", 10) or 10))
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)


def republish(bag: Path, rate: float | None, topics: list[str] | None, wait_s: float) -> dict:
    """Publish the bag's messages again; ``rate`` None = as fast as possible."""
    import rclpy
    from rosbags.rosbag2 import Reader

    from omni_bringup.recorder import message_class

    if rate is not None and not (rate > 0 and math.isfinite(rate)):
        raise ValueError(f"--rate {rate}: must be a positive number")
    import os

    from omni_bringup.graph import FASTDDS_PROFILES

    # The graph's 100 ms writer heartbeats: the acknowledgements waited for below come within one.
    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILES))
    os.environ.setdefault("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")   # as the graph's nodes (omni_bringup.graph)
    rclpy.init()
    node = rclpy.create_node("omni_replay")
    published = defaultdict(int)
    try:
        with Reader(bag) as reader:
            conns = [c for c in reader.connections if (topics is None or c.topic in topics)]
            if topics:
                unknown = sorted(set(topics) - {c.topic for c in reader.connections})
                if unknown:
                    raise ValueError(f"topics not in the bag: {unknown}; bag has {sorted(c.topic for c in reader.connections)}")
            pubs = {}
            for c in conns:
                pubs[c.id] = node.create_publisher(message_class(c.msgtype), c.topic,
                                                   _qos_from_bag(list(c.ext.offered_qos_profiles)))
            # Discovery: wait (up to wait_s) until every publisher has matched a subscriber.
            deadline = time.monotonic() + wait_s
            while time.monotonic() < deadline and not all(p.get_subscription_count() for p in pubs.values()):
                time.sleep(0.05)
            start_wall = time.monotonic()
            first = None
            for conn, t_ns, data in reader.messages(connections=conns):
                if first is None:
                    first = t_ns
                if rate is not None:
                    target = start_wall + (t_ns - first) * 1e-9 / rate
                    delay = target - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                pubs[conn.id].publish(bytes(data))
                published[conn.topic] += 1
            wall = time.monotonic() - start_wall
            # Exit only once every subscriber has the last samples: a writer that goes away at once
            # takes the ones not yet delivered with it (a recording of the replay lacked its last one).
            from rclpy.duration import Duration

            deadline = time.monotonic() + ACK_WAIT_S
            for pub in pubs.values():
                remaining = max(0.0, deadline - time.monotonic())
                pub.wait_for_all_acked(Duration(nanoseconds=int(remaining * 1e9)))
            span = reader.duration * 1e-9
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return {"published": dict(published), "wall_s": wall, "bag_span_s": span}


# ----------------------------------------------------------------------------------------------
# Re-running one node
# ----------------------------------------------------------------------------------------------

def _flatten(msg: Any, prefix: str = "") -> dict[str, Any]:
    """Leaf fields of a ROS message object as name -> value (arrays element-wise)."""
    out: dict[str, Any] = {}
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        key = f"{prefix}{name}"
        if hasattr(value, "get_fields_and_field_types"):
            out.update(_flatten(value, key + "."))
        elif isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
            items = value.tolist() if hasattr(value, "tolist") else list(value)
            if items and hasattr(items[0], "get_fields_and_field_types"):
                for i, item in enumerate(items):
                    out.update(_flatten(item, f"{key}[{i}]."))
            else:
                out[f"{key}[len]"] = len(items)
                for i, item in enumerate(items):
                    out[f"{key}[{i}]"] = item
        else:
            out[key] = value
    return out


def _stamp_ns(msg: Any) -> int | None:
    """Header stamp (or the time of a rosgraph_msgs/Clock) in ns; None for unstamped messages."""
    stamp = getattr(getattr(msg, "header", None), "stamp", None) or getattr(msg, "clock", None)
    if stamp is None:
        return None
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _node_class(module_name: str):
    import importlib

    from rclpy.node import Node

    module = importlib.import_module(module_name)
    classes = [obj for obj in vars(module).values()
               if isinstance(obj, type) and issubclass(obj, Node) and obj.__module__ == module.__name__]
    if len(classes) != 1:
        raise ValueError(f"{module_name}: expected one Node class, found {[c.__name__ for c in classes]}")
    return classes[0]


def compare(recorded: list[Any], rerun: list[Any]) -> dict:
    """Compare two output streams of one topic, by header stamp (last message per stamp)."""
    rec = {}
    new = {}
    for i, m in enumerate(recorded):
        rec[_stamp_ns(m) if _stamp_ns(m) is not None else i] = m
    for i, m in enumerate(rerun):
        new[_stamp_ns(m) if _stamp_ns(m) is not None else i] = m
    common = sorted(set(rec) & set(new))
    # Outputs the re-run made after the recording's last one are not differences: the recorder
    # had stopped (or the bag's end_time_s is unknown and the node ran one step further).
    last_recorded = max(rec) if rec else None
    after_end = {k for k in set(new) - set(rec) if last_recorded is not None and k > last_recorded}
    max_diff = 0.0
    worst_field = ""
    differing = 0
    wall_max = 0.0
    other_fields: set[str] = set()
    for key in common:
        a, b = _flatten(rec[key]), _flatten(new[key])
        diff_here = False
        for field in a.keys() | b.keys():
            va, vb = a.get(field), b.get(field)
            if any(field.endswith(w) for w in WALL_CLOCK_FIELDS):
                if isinstance(va, float) and isinstance(vb, float):
                    wall_max = max(wall_max, abs(va - vb))
                continue
            if isinstance(va, (int, float)) and isinstance(vb, (int, float)) and not isinstance(va, bool):
                d = abs(float(va) - float(vb))
                if math.isnan(float(va)) and math.isnan(float(vb)):
                    d = 0.0
                if d > max_diff or (math.isnan(d) and not math.isnan(max_diff)):
                    max_diff, worst_field = d, field
                if d != 0.0:
                    diff_here = True
            elif va != vb:  # strings, bools, array lengths
                diff_here = True
                other_fields.add(field)
        differing += diff_here
    return {
        "recorded": len(recorded),
        "rerun": len(rerun),
        "stamps_recorded": len(rec),
        "stamps_rerun": len(new),
        "stamps_compared": len(common),
        "only_recorded": len(set(rec) - set(new)),
        "only_rerun": len(set(new) - set(rec) - after_end),
        "rerun_after_recording_end": len(after_end),
        "messages_differing": differing,
        "max_abs_diff": max_diff,
        "worst_field": worst_field,
        "non_numeric_fields_differing": sorted(other_fields)[:10],
        "wall_clock_fields_max_diff": wall_max,
    }


def rerun_node(bag: Path, node_name: str, profile: str | None, params: list[str] | None,
               sets: list[str]) -> dict:
    """Build ``node_name`` in-process, feed it the bag's inputs, compare its outputs with the bag's."""
    import rclpy
    from rclpy.serialization import deserialize_message
    from rclpy.subscription import Subscription
    from rosbags.rosbag2 import Reader

    from omni_bringup import bag as bagmod
    from omni_bringup import graph as graphmod
    from omni_ros import convert, topics
    from omni_bringup.recorder import message_class

    if node_name not in topics.NODES:
        raise ValueError(f"unknown node {node_name!r}; valid: {', '.join(topics.NODES)}")
    with Reader(bag) as reader:
        custom = dict(getattr(reader.storage.metadata, "custom", None) or {})
        bag_topics = {c.topic: c.msgtype for c in reader.connections}
    namespace = custom.get("namespace") or _guess_namespace(bag_topics) or topics.DEFAULT_NAMESPACE
    time_mode = custom.get("time_mode", "lockstep")
    end_time = custom.get("end_time_s")
    g = graphmod.Graph(namespace=namespace, params_files=params, time_mode=time_mode,
                       scenario=custom.get("scenario", "hover"), profile=profile or custom.get("profile", "paper"),
                       overrides=graphmod.parse_sets(sets), nodes=(node_name,), output=None,
                       end_time_s=float(end_time) if end_time else None)
    ros_args = g.argv(node_name)[3:]  # after "python -m module"
    rclpy.init(args=["omni-replay-rerun", *ros_args], domain_id=random.randint(230, 232))
    node = None
    try:
        # Every publication -- also those the constructor makes (the trajectory publishes its
        # first setpoints at once) -- goes to the comparison instead of DDS: patch the class.
        from rclpy.publisher import Publisher

        captured: dict[str, list[Any]] = defaultdict(list)

        def capture(pub, msg):
            if pub.topic_name in IGNORED_TOPICS:  # parameter events of the declarations
                return
            if isinstance(msg, bytes):
                msg = deserialize_message(msg, pub.msg_type)
            captured[pub.topic_name].append(msg)

        original_publish = Publisher.publish
        Publisher.publish = capture
        node = _node_class(graphmod.module_of(node_name))()
        outputs = [p.topic_name for p in node.publishers if p.topic_name not in IGNORED_TOPICS]
        # Every subscription of a topic gets its messages: a node may subscribe to one twice
        # (the trajectory's own /clock subscription next to its time source's).
        inputs: dict[str, list] = defaultdict(list)
        for sub in list(node.subscriptions):
            name = sub.topic_name
            if name in IGNORED_TOPICS or name not in bag_topics:
                continue
            inputs[name].append(sub)
        if not inputs:
            raise ValueError(f"the bag has none of {node_name}'s inputs "
                             f"({', '.join(s.topic_name for s in node.subscriptions)})")
        fed = defaultdict(int)
        # Timer-driven nodes (trajectory on sim time, the plant's lockstep start) need their
        # timers run between the inputs: an executor with this node only, spun without waiting.
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor()
        executor.add_node(node)
        has_timers = bool(list(node.timers))
        restore = None
        if node_name == "plant":
            restore = _start_plant_alone(node, executor, captured)
        start = time.perf_counter()
        try:
            # In publish order, not log order: see omni_bringup.bag.iter_raw_publish_order.
            cls = {topic: message_class(bag_topics[topic]) for topic in inputs}
            stamps_fed: dict[str, list[int]] = defaultdict(list)
            for raw in bagmod.iter_raw_publish_order(bag, inputs):
                msg = deserialize_message(raw.data, cls[raw.topic])
                if hasattr(msg, "header"):
                    stamps_fed[raw.topic].append(convert.time_ns(msg.header.stamp))
                for sub in inputs[raw.topic]:
                    if sub._callback_type == Subscription.CallbackType.WithMessageInfo:
                        sub.callback(msg, {})
                    else:
                        sub.callback(msg)
                fed[raw.topic] += 1
                if has_timers:
                    # Several zero-timeout spins: a sim-time timer made due by this clock
                    # message must fire before the next one, or rclpy skips the tick.
                    for _ in range(3):
                        executor.spin_once(timeout_sec=0.0)
            if has_timers:
                # A timer made ready by the last clock message may not have been picked up by
                # the zero-timeout spin above; let ready work drain before comparing.
                for _ in range(20):
                    executor.spin_once(timeout_sec=0.005)
        finally:
            if restore is not None:
                restore()
            executor.remove_node(node)
        compute_s = time.perf_counter() - start
        recorded: dict[str, list[Any]] = defaultdict(list)
        with Reader(bag) as reader:
            conns = [c for c in reader.connections if c.topic in outputs]
            cls = {c.topic: message_class(c.msgtype) for c in conns}
            for conn, _t, data in reader.messages(connections=conns):
                recorded[conn.topic].append(deserialize_message(bytes(data), cls[conn.topic]))
        comparison = {name: compare(recorded.get(name, []), captured.get(name, [])) for name in outputs
                      if name in bag_topics or captured.get(name)}
    finally:
        from rclpy.publisher import Publisher

        if "original_publish" in locals():
            Publisher.publish = original_publish
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return {"node": node_name, "namespace": namespace, "time_mode": time_mode, "inputs": dict(fed),
            "input_gaps": input_gaps(stamps_fed, namespace), "outputs": comparison, "compute_s": compute_s,
            "identical": all(c["messages_differing"] == 0 and c["only_recorded"] == 0 and c["only_rerun"] == 0
                             and c["stamps_compared"] > 0 for c in comparison.values())}


def input_gaps(stamps_ns: dict[str, list[int]], namespace: str, limit: int = 10) -> dict[str, list[list[float]]]:
    """Per input topic of the graph, the stamps (s) between which the bag has none of its messages for more
    than 1.5 of its nominal periods: [before, after] pairs, at most ``limit`` each.  A lockstep graph
    publishes every period, so a gap there is a message the recording lacks (a rerun cannot match the
    flight across it); in a realtime bag best-effort sensor topics may also lose samples in flight."""
    from omni_ros import topics

    prefix = namespace.rstrip("/") + "/"
    gaps: dict[str, list[list[float]]] = {}
    for name, stamps in stamps_ns.items():
        spec = topics.TOPICS.get(name[len(prefix):] if name.startswith(prefix) else name)
        if spec is None or not spec.rate_hz or len(stamps) < 2:
            continue
        limit_ns = 1.5e9 / spec.rate_hz
        ordered = sorted(set(stamps))
        found = [[a * 1e-9, b * 1e-9] for a, b in zip(ordered, ordered[1:]) if b - a > limit_ns]
        if found:
            gaps[name] = found[:limit]
    return gaps


def _start_plant_alone(node, executor, captured, timeout_s: float = 15.0):
    """Let the lockstep plant start without its graph: it waits for the rate loop and the mocap
    bridge to subscribe (omni_ros.topics.missing_subscribers); here nobody else is there."""
    from omni_ros import topics

    original = topics.missing_subscribers
    topics.missing_subscribers = lambda *_args, **_kw: []
    deadline = time.monotonic() + timeout_s
    # Until its first step's outputs (its /tf_static at start-up is not a step).
    while not any(name not in IGNORED_TOPICS for name in captured) and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)

    def restore() -> None:
        topics.missing_subscribers = original

    return restore


def _guess_namespace(bag_topics: dict[str, str]) -> str | None:
    from omni_ros import topics

    for rel in topics.TOPICS:
        if rel.startswith("/"):
            continue
        for name in bag_topics:
            if name.endswith("/" + rel):
                return name[: -len(rel) - 1] or "/"
    return None


def run(args: argparse.Namespace) -> int:
    from omni_bringup.bag import check_readable

    bag = check_readable(args.bag)
    if args.rerun:
        result = rerun_node(bag, args.rerun, args.profile, args.params, args.set)
        if args.json:
            print(json.dumps(result, default=float))
            return 0
        print(f"re-ran {result['node']} ({result['time_mode']}, namespace {result['namespace']}) on "
              + ", ".join(f"{n} x{c}" for n, c in result["inputs"].items()) + f" in {result['compute_s']:.1f} s")
        for name, c in result["outputs"].items():
            print(f"  {name:32s} recorded {c['stamps_recorded']:6d}  rerun {c['stamps_rerun']:6d}  compared "
                  f"{c['stamps_compared']:6d}  differing {c['messages_differing']:5d}  max |diff| "
                  f"{c['max_abs_diff']:.3g}" + (f" ({c['worst_field']})" if c["max_abs_diff"] else "")
                  + (f"  [wall-clock fields differ by up to {c['wall_clock_fields_max_diff']:.3g}]"
                     if c["wall_clock_fields_max_diff"] else ""))
        for name, found in result["input_gaps"].items():
            print(f"  input {name} has gaps in the bag: " + ", ".join(f"{a:.3f}-{b:.3f} s" for a, b in found))
        print("outputs identical to the recording" if result["identical"] else "outputs differ from the recording")
        return 0
    result = republish(bag, None if args.fast else args.rate, args.topics, args.wait)
    total = sum(result["published"].values())
    print(f"republished {total} messages of {len(result['published'])} topics in {result['wall_s']:.1f} s "
          f"(bag span {result['bag_span_s']:.1f} s)")
    for name, n in sorted(result["published"].items()):
        print(f"  {name:40s} {n:8d}")
    return 0
