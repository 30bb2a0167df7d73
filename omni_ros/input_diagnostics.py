"""Each node's dropped inputs on ``/diagnostics`` (diagnostic_msgs, the ROS convention), at 1 Hz.

Every node that guards its inputs (omni_model.input_guard: stamps, frames, plausibility) counts what
it drops by stream and reason in a :class:`~omni_model.input_guard.RejectionCounter` and logs it,
throttled.  A log line is easily missed; this publishes the counts where ``rqt_runtime_monitor``,
Foxglove's diagnostics panel and ``ros2 topic echo /diagnostics`` look: one DiagnosticStatus named
``<node>: inputs``, OK while nothing was dropped, WARN after (the node flies on: a dropped input is
a refused input), with one key per ``stream: reason`` and its count.
"""

from __future__ import annotations

from typing import Any, Callable

from omni_ros import convert, topics
from omni_model.input_guard import RejectionCounter

PERIOD_S = 1.0


class InputRejections:
    """A node's refused inputs, in one place: counted by stream and reason, logged (throttled) and
    published on /diagnostics (:class:`InputDiagnostics`).  ``on_reject(key)`` runs after each count
    (the rate loop also reports it on rate_loop/status)."""

    def __init__(self, node: Any, on_reject: Callable[[str], None] | None = None,
                 extra_status: Callable[[], list] | None = None) -> None:
        self.node = node
        self.counter = RejectionCounter()
        self.diagnostics = InputDiagnostics(node, self.counter, extra_status)
        self._on_reject = on_reject

    @property
    def total(self) -> int:
        return self.counter.total

    def reject(self, stream: str, reason: str = "dropped") -> str:
        """Count and log one refused input of ``stream``; returns its ``stream: reason`` key."""
        key = self.counter.add(stream, reason)
        if self._on_reject is not None:
            self._on_reject(key)
        self.node.get_logger().warning(f"{key} ({self.counter.total} rejected so far)", throttle_duration_sec=1.0)
        return key

    def frame_ok(self, msg: Any, topic_name: str, check: bool = True) -> bool:
        """True if ``msg``'s frame_id is the one ``topic_name`` is published in (always, with ``check``
        False: the node's ``input.check_frames``); refuses it with the mismatch otherwise."""
        why = convert.frame_mismatch(msg, topic_name) if check else None
        if why is not None:
            self.reject(topic_name, why)
        return why is None

    def decoded(self, msg: Any, topic_name: str, decode: Callable[[Any], Any], check_frames: bool = True) -> Any:
        """``decode(msg)`` of a message in its topic's frame; None (refused and counted) if the frame is
        wrong or the decoder finds non-finite content (it returns None)."""
        if not self.frame_ok(msg, topic_name, check_frames):
            return None
        value = decode(msg)
        if value is None:
            self.reject(topic_name, "non-finite")
        return value


class InputDiagnostics:
    """Publish ``rejections`` of ``node`` on /diagnostics every second of steady time."""

    def __init__(self, node: Any, rejections: RejectionCounter, extra_status: Callable[[], list] | None = None) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.clock import Clock, ClockType

        self.node = node
        self.rejections = rejections
        self.extra_status = extra_status   # further DiagnosticStatus of the node, in the same array
        self.publisher = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS_TOPIC, 10)
        # Steady time: a lockstep node's clock is simulation time, which stands still between runs.
        self.timer = node.create_timer(PERIOD_S, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def status(self) -> Any:
        from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

        s = DiagnosticStatus()
        s.name = f"{self.node.get_fully_qualified_name()}: inputs"
        s.hardware_id = self.node.get_namespace()
        total = self.rejections.total
        s.level = DiagnosticStatus.WARN if total else DiagnosticStatus.OK
        s.message = f"{total} inputs rejected" if total else "no input rejected"
        s.values = [KeyValue(key="rejected_total", value=str(total))] + [
            KeyValue(key=key, value=str(n)) for key, n in sorted(self.rejections.by_reason.items())]
        return s

    def publish(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        array = DiagnosticArray()
        array.header.stamp = self.node.get_clock().now().to_msg()
        array.status = [self.status()] + (self.extra_status() if self.extra_status is not None else [])
        try:
            self.publisher.publish(array)
        except Exception:  # noqa: BLE001 -- a publish while the context shuts down
            pass
