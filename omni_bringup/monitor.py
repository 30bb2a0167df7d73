"""A subscriber to the graph's topics for tests, `omni fly` and the bench: counts, stamps, arrival times.

It subscribes with :func:`omni_ros.topics.subscriber_qos` (compatible with both time
modes), spins in a background thread, and keeps for every topic the header stamps, the wall
arrival times (``time.perf_counter``) and, for the topics asked for, the messages themselves.

Completeness.  A lockstep graph does not wait for this reader, so on a loaded machine it can run
far ahead of it: the samples wait in the reader's history (5 s deep, topics.LOCKSTEP_HISTORY_S),
not lost, but not yet taken.  Two things keep that from showing as missing samples: every
callback takes everything else queued on its topic (rclpy's executor serves the ready
subscriptions one message each per wait, so under load a 500 Hz topic fell behind the 100 Hz
/clock by over a second of simulation time), and :meth:`snapshot` first takes whatever is still
queued: samples delivered before the graph stopped stay in the reader's history after their
writers have gone, and were lost only because nobody took them.
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from typing import Any, Iterable

from omni_ros import convert, topics


class Monitor:
    def __init__(self, namespace: str = topics.DEFAULT_NAMESPACE, topic_names: Iterable[str] = topics.RECORDED,
                 keep: Iterable[str] = (), lockstep: bool = True, node_name: str = "omni_monitor",
                 domain_id: int | None = None, clock_topic: str = "/clock") -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.context = Context()
        kwargs = {} if domain_id is None else {"domain_id": int(domain_id)}
        rclpy.init(context=self.context, **kwargs)
        self.node = Node(node_name, namespace=namespace, context=self.context)
        self.keep = set(keep)
        self.stamps: dict[str, list[int]] = defaultdict(list)
        self.arrivals: dict[str, list[float]] = defaultdict(list)
        self.messages: dict[str, list[Any]] = defaultdict(list)
        # Transport latency per topic, ns: the subscriber's receive time minus the publisher's
        # source timestamp (both system time, from the middleware's MessageInfo).
        self.latencies_ns: dict[str, list[int]] = defaultdict(list)
        self._lock = threading.Lock()
        self._take_lock = threading.Lock()  # one taker at a time: the spin thread or drain()
        self._drain_waiting = False
        self._closing = False
        self._subs: dict[str, Any] = {}
        for name in topic_names:
            spec = topics.topic(name)
            self._subs[name] = self.node.create_subscription(
                topics.msg_class(spec.msg_type), clock_topic if name == "/clock" else name,
                lambda msg, info, n=name: self._on_message(n, msg, info), topics.subscriber_qos(name, lockstep))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        # Each spin (its take and its callback) under _take_lock: drain() from another thread then
        # runs between two of them, never with a sample taken but not yet recorded, so every
        # topic's samples are recorded in the order they were taken.
        try:
            while not self._closing and self.context.ok():
                with self._take_lock:
                    self.executor.spin_once(timeout_sec=0.05)
                if self._drain_waiting:
                    time.sleep(0.001)  # let drain() have the lock (threading.Lock is not fair)
        except Exception:  # noqa: BLE001 -- shutdown races end the thread quietly
            pass

    def _on_message(self, name: str, msg: Any, info: Any = None) -> None:
        """The executor's callback (under _take_lock): this message, then the rest queued on the topic."""
        try:
            self._on(name, msg, info)
            self._drain(name)
        except Exception:  # noqa: BLE001 -- shutdown races (handle destroyed) end the drain quietly
            pass

    def _drain(self, name: str, limit: int = 100_000) -> int:
        """Take and handle every sample queued on ``name``'s subscription; returns how many."""
        sub = self._subs.get(name)
        if sub is None:
            return 0
        n = 0
        while n < limit:
            with sub.handle:
                taken = sub.handle.take_message(sub.msg_type, False)
            if taken is None:
                break
            self._on(name, taken[0], taken[1])
            n += 1
        return n

    def drain(self) -> int:
        """Take everything queued on every subscription now (what the executor has not served yet)."""
        total = 0
        self._drain_waiting = True
        with self._take_lock:
            self._drain_waiting = False
            for name in list(self._subs):
                try:
                    total += self._drain(name)
                except Exception:  # noqa: BLE001 -- a destroyed handle (closed monitor): nothing to take
                    pass
        return total

    def _on(self, name: str, msg: Any, info: Any = None) -> None:
        now = time.perf_counter()
        stamp = convert.time_ns(msg.clock if name == "/clock" else msg.header.stamp)
        with self._lock:
            if info:
                src, rcv = info.get("source_timestamp"), info.get("received_timestamp")
                if src and rcv:
                    self.latencies_ns[name].append(int(rcv) - int(src))
            self.stamps[name].append(stamp)
            self.arrivals[name].append(now)
            if name in self.keep:
                self.messages[name].append(msg)

    def latest_stamp(self, name: str) -> int | None:
        with self._lock:
            values = self.stamps.get(name)
            return values[-1] if values else None

    def sim_time_s(self) -> float:
        stamp = self.latest_stamp("/clock")
        return 0.0 if stamp is None else stamp * 1e-9

    def wait_sim_time(self, t_s: float, timeout_s: float, alive: Any = None) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.sim_time_s() >= t_s - 1e-9:
                return True
            if alive is not None and not alive():
                return False
            time.sleep(0.02)
        return False

    def snapshot(self) -> tuple[dict[str, list[int]], dict[str, list[float]], dict[str, list[Any]]]:
        """(stamps, arrival times, kept messages) per topic, including what was still queued."""
        self.drain()
        with self._lock:
            return ({k: list(v) for k, v in self.stamps.items()}, {k: list(v) for k, v in self.arrivals.items()},
                    {k: list(v) for k, v in self.messages.items()})

    def rate_hz(self, name: str, t0_s: float, t1_s: float) -> float:
        """Messages per second of simulation time with stamps in [t0, t1)."""
        with self._lock:
            stamps = [s * 1e-9 for s in self.stamps.get(name, [])]
        n = sum(1 for s in stamps if t0_s <= s < t1_s)
        return n / (t1_s - t0_s) if t1_s > t0_s else 0.0

    def close(self) -> None:
        import rclpy

        self._closing = True
        self._thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=2.0)
