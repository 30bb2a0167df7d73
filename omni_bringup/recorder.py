"""The recorder node: subscribes to topics generically (serialized, ``raw=True``) and writes a bag.

Topics are found by graph discovery, so the recorder needs no list of types: given names it
subscribes to each as soon as a publisher of it appears; given none it records every topic
that appears (except ROS' own /rosout and /parameter_events), like ``ros2 bag record -a``.
The subscription QoS follows the publishers' offered QoS the way rosbag2 does (reliable only
if every publisher is reliable, transient-local only if every publisher is), with a deep
queue so 500 Hz topics are not dropped while the writer flushes a chunk.

Timestamps: log time = the node clock at reception, publish time = the middleware's source
timestamp.  Under ``use_sim_time`` the node clock is simulation time, which starts at 0: a bag
logged on it starts on 1 January 1970 in every viewer (Foxglove, ``ros2 bag info``).  So the log
time is simulation time plus the wall-clock second the recording started at, and the bag's
metadata names that offset (``sim_time_log_offset_ns``): log time - offset = simulation time.
Message stamps are untouched (simulation time).
"""

from __future__ import annotations

import importlib
import sys
import time
from collections.abc import Sequence

import rclpy
import rclpy.clock
import rclpy.executors
import rclpy.parameter
from rclpy.node import Node
from rclpy.task import Future
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from omni_bringup.bag import INFINITE_DURATION, BagWriter, qos_dict

IGNORED_BY_DEFAULT = ("/rosout", "/parameter_events")
SUBSCRIPTION_DEPTH = 1000


def message_class(type_name: str):
    """'pkg/msg/Type' -> the generated Python class (imported from pkg.msg)."""
    pkg, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _duration(d) -> dict:
    ns = d.nanoseconds
    if ns >= 2**63 - 1 or ns < 0 or ns // 1_000_000_000 >= 2147483647:
        return dict(INFINITE_DURATION)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _name(enum_value) -> str:
    return enum_value.name.lower()


def offered_qos(profile: QoSProfile) -> dict:
    """An rclpy QoSProfile as rosbag2's v9 QoS mapping."""
    return qos_dict(
        reliability=_name(profile.reliability),
        durability=_name(profile.durability),
        history=_name(profile.history),
        depth=profile.depth,
        deadline=_duration(profile.deadline),
        lifespan=_duration(profile.lifespan),
        liveliness=_name(profile.liveliness),
        liveliness_lease_duration=_duration(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions,
    )


class Recorder(Node):
    """Record ``topics`` (absolute names; None = everything discovered) into ``writer``."""

    def __init__(
        self,
        writer: BagWriter,
        topics: Sequence[str] | None = None,
        *,
        node_name: str = "omni_recorder",
        discovery_period_s: float = 0.1,
        use_sim_time: bool = False,
        known: dict[str, tuple[str, QoSProfile]] | None = None,
        namespace: str = "",
        log_offset_ns: int = 0,
    ):
        # In the vehicle's namespace, so that a lockstep plant can wait for it (plant parameter
        # wait_for_nodes: omni_recorder); the recorded topic names are absolute anyway.
        super().__init__(
            node_name,
            namespace=namespace or None,
        )
        self.writer = writer
        self.log_offset_ns = int(log_offset_ns)  # added to the node clock for the log time (see above)
        self.requested = list(topics) if topics else None
        self._subs: dict[str, object] = {}
        self._types: dict[str, str] = {}
        self.received: dict[str, int] = {}
        self.dropped_errors = 0
        self._started = time.monotonic()
        self._timer = self.create_timer(discovery_period_s, self._on_timer)
        # Topics whose type and QoS are known beforehand (the graph's, from omni_ros.topics)
        # are subscribed at once, before any publisher exists: the first samples of a flight are
        # then not lost to discovery.  Their bag channel is registered at the first message,
        # with the publishers' offered QoS as discovered by then.
        for topic, (type_name, qos) in (known or {}).items():
            if self._wanted(topic):
                self._subscribe(topic, type_name, qos)
        self._discover()
        # Sim time last: its /clock subscription is what a lockstep plant waits for (wait_for_nodes)
        # before its first step.  Endpoints are announced in creation order, so once the plant sees
        # this reader it has matched every reader created above -- with the clock reader first (as
        # a use_sim_time override makes it) a busy recorder lost the flight's first samples.
        if use_sim_time:
            self.set_parameters([rclpy.parameter.Parameter("use_sim_time", value=True)])

    # -- discovery -----------------------------------------------------------------------------

    def _wanted(self, topic: str) -> bool:
        if self.requested is not None:
            return topic in self.requested
        return topic not in IGNORED_BY_DEFAULT

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if not self._wanted(topic) or not types:
                continue
            if topic in self._subs:
                if not self._incompatible(topic):
                    continue
                # A pre-subscribed topic whose publishers offer less (e.g. best effort in a
                # realtime graph): subscribe again with QoS that matches them.
                self.destroy_subscription(self._subs.pop(topic))
            pubs = self.get_publishers_info_by_topic(topic)
            if not pubs:
                continue
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=SUBSCRIPTION_DEPTH,
                reliability=ReliabilityPolicy.RELIABLE
                if all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
                else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL
                if all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs)
                else DurabilityPolicy.VOLATILE,
            )
            self._subscribe(topic, types[0], qos)

    def _incompatible(self, topic: str) -> bool:
        sub = self._subs.get(topic)
        if sub is None or self.received.get(topic):
            return False
        qos = sub.qos_profile
        for p in self.get_publishers_info_by_topic(topic):
            offered = p.qos_profile
            if qos.reliability == ReliabilityPolicy.RELIABLE and offered.reliability != ReliabilityPolicy.RELIABLE:
                return True
            if (qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
                    and offered.durability != DurabilityPolicy.TRANSIENT_LOCAL):
                return True
        return False

    def _subscribe(self, topic: str, type_name: str, qos: QoSProfile) -> None:
        try:
            cls = message_class(type_name)
        except Exception as error:  # noqa: BLE001 -- one bad topic must not stop the recording
            self.get_logger().warning(f"not recording {topic} ({type_name}): {error}")
            self._subs[topic] = None
            return
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(qos.depth, SUBSCRIPTION_DEPTH),
                         reliability=qos.reliability, durability=qos.durability)
        self._types[topic] = type_name
        self._subs[topic] = self.create_subscription(cls, topic, self._callback_for(topic), qos, raw=True)
        self.received[topic] = 0
        self.get_logger().info(f"recording {topic} [{type_name}]")

    def _register(self, topic: str) -> None:
        """Add the bag channel of ``topic`` with its publishers' offered QoS (rosbag2 does the same)."""
        pubs = self.get_publishers_info_by_topic(topic)
        self.writer.add_topic(topic, self._types[topic], [offered_qos(p.qos_profile) for p in pubs] or None)

    def _callback_for(self, topic: str):
        writer, clock, received, offset = self.writer, self.get_clock(), self.received, self.log_offset_ns
        registered = False
        subs = self._subs

        def on_message(data: bytes, info: dict) -> None:
            nonlocal registered
            try:
                if not registered:
                    self._register(topic)
                    registered = True
                writer.write(topic, data, clock.now().nanoseconds + offset, info.get("source_timestamp"))
                received[topic] += 1
                # Drain what else is queued on this topic now.  The executor serves ready
                # subscriptions round-robin, one message each per wait; a topic faster than the
                # others (/clock at 1 kHz) would fall behind whenever the recorder is short of
                # CPU, until the reliable writer's history overwrote samples not yet taken.
                sub = subs.get(topic)
                if sub is None:
                    return
                for _ in range(SUBSCRIPTION_DEPTH):
                    with sub.handle:
                        taken = sub.handle.take_message(sub.msg_type, True)
                    if taken is None:
                        break
                    writer.write(topic, taken[0], clock.now().nanoseconds + offset, taken[1].get("source_timestamp"))
                    received[topic] += 1
            except Exception:  # noqa: BLE001 -- callbacks never raise
                self.dropped_errors += 1

        return on_message

    def _on_timer(self) -> None:
        try:
            self.writer.tick()
            if self.requested is None or any(not self.received.get(t) for t in self.requested):
                self._discover()
        except Exception as error:  # noqa: BLE001
            self.get_logger().error(f"recorder tick failed: {error}")

    def drain(self, quiet_s: float = 0.2, max_s: float = 2.0) -> int:
        """Write every sample still queued on the subscriptions (at stop), until none came for ``quiet_s``.

        The executor serves the subscriptions in turns, so a recorder short of CPU has samples
        waiting in its readers' histories when it is told to stop (a lockstep graph does not
        wait for it); before this they were lost with the bag's tail and a re-run against the
        bag missed the inputs of the last recorded outputs.  Returns how many were written.
        """
        total = 0
        start = quiet_since = time.monotonic()
        while True:
            taken_now = 0
            for topic, sub in list(self._subs.items()):
                if sub is None:
                    continue
                try:
                    with sub.handle:
                        taken = sub.handle.take_message(sub.msg_type, True)
                except Exception:  # noqa: BLE001 -- a destroyed handle: nothing to take
                    continue
                if taken is None:
                    continue
                before = self.received.get(topic, 0)
                sub.callback(taken[0], taken[1])  # writes it and whatever else is queued on the topic
                taken_now += self.received.get(topic, 0) - before
            total += taken_now
            now = time.monotonic()
            if taken_now:
                quiet_since = now
            elif now - quiet_since >= quiet_s or now - start >= max_s:
                return total
            else:
                time.sleep(0.01)

    @property
    def missing(self) -> list[str]:
        """Requested topics not (yet) subscribed."""
        return [t for t in (self.requested or []) if not self.received.get(t)]


def record(
    bag_dir: str,
    topics: Sequence[str] | None = None,
    *,
    duration_s: float | None = None,
    use_sim_time: bool = False,
    overwrite: bool = False,
    progress_period_s: float = 0.0,
    args: list[str] | None = None,
    custom_data: dict[str, str] | None = None,
    known: dict[str, tuple[str, QoSProfile]] | None = None,
    node_namespace: str = "",
) -> dict:
    """Record until SIGINT/SIGTERM (or ``duration_s`` of wall time); returns per-topic counts.

    The bag is closed cleanly on every exit path that Python sees; a SIGKILL leaves it readable
    up to the last flush (see omni_bringup.bag).
    """
    rclpy.init(args=args)
    offset_ns = (time.time_ns() // 1_000_000_000) * 1_000_000_000 if use_sim_time else 0
    custom_data = dict(custom_data or {})
    if offset_ns:
        custom_data["sim_time_log_offset_ns"] = str(offset_ns)
    writer = BagWriter(bag_dir, overwrite=overwrite, custom_data=custom_data)
    node = None
    executor = make_executor()
    try:
        node = Recorder(writer, topics, use_sim_time=use_sim_time, known=known, namespace=node_namespace,
                        log_offset_ns=offset_ns)
        executor.add_node(node)
        print(f"[record] ready: {len(node._subs)} topics subscribed", flush=True)
        done = Future()
        start = last_print = time.monotonic()

        def watch() -> None:
            nonlocal last_print
            now = time.monotonic()
            if duration_s is not None and now - start >= duration_s:
                done.set_result(True)
            if progress_period_s > 0 and now - last_print >= progress_period_s:
                last_print = now
                # The last log time is sim time under use_sim_time: the demo's progress line reads it.
                sim_ns = (writer.end_ns or offset_ns) - offset_ns
                print(f"[record] wall {now - start:6.1f} s  t {sim_ns * 1e-9:8.2f} s  "
                      f"{writer.message_count} messages  {len(node.received)} topics", flush=True)

        node.create_timer(0.05, watch, clock=rclpy.clock.Clock())  # wall clock even under sim time
        executor.spin_until_future_complete(done)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                drained = node.drain()
                if drained:
                    print(f"[record] {drained} queued messages written at stop", flush=True)
            except Exception as error:  # noqa: BLE001 -- the bag is closed whatever happens
                print(f"[record] could not drain the queues at stop: {error}", flush=True)
        writer.close()
        counts = dict(node.received) if node is not None else {}
        missing = node.missing if node is not None else []
        if node is not None:
            executor.remove_node(node)
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return {"counts": counts, "missing": missing, "messages": writer.message_count}


def graph_topics(namespace: str, lockstep: bool = True) -> dict[str, tuple[str, QoSProfile]]:
    """The node graph's topics (omni_ros.topics) under ``namespace``: name -> (type, QoS to subscribe with)."""
    from omni_ros import topics as graph

    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    out = {}
    for rel, spec in graph.TOPICS.items():
        name = rel if rel.startswith("/") else f"{ns}/{rel}"
        out[name] = (spec.msg_type, graph.subscriber_qos(rel, lockstep=lockstep))
    for name in graph.TF_TOPICS:  # tf2's QoS in every mode
        out[name] = (graph.TF_MSG_TYPE, graph.tf_qos(static=name == graph.TF_STATIC_TOPIC))
    return out


def make_executor():
    """The executor for the recorder: EventsExecutor (far less overhead per message) if present."""
    import os

    if os.environ.get("OMNI_RECORDER_EXECUTOR", "") == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    return rclpy.executors.SingleThreadedExecutor()


def main(argv: list[str] | None = None) -> int:
    """Console entry: ``recorder BAG_DIR [TOPIC...]`` (same as ``omni record``)."""
    from omni_bringup import cli

    return cli.main(["record", *(sys.argv[1:] if argv is None else argv)])
