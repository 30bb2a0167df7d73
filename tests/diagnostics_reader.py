"""A /diagnostics reader (diagnostic_msgs) in a flight's ROS domain, spun in a thread of the test process."""

from __future__ import annotations

import threading

from omni_ros import topics


class DiagnosticsReader:
    """(level, message) of each status on /diagnostics in ``domain`` (:attr:`seen`); :attr:`statuses`: the
    statuses themselves (name, level, message, values)."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node("diagnostics_reader", context=self.context)
        self.seen: list[tuple[int, str]] = []
        self.statuses: list = []
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS_TOPIC, self._on, 50)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _on(self, msg) -> None:
        self.seen += [(level_of(st), st.message) for st in msg.status]
        self.statuses += list(msg.status)

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        import rclpy

        self._stop.set()
        self._thread.join(timeout=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def level_of(status) -> int:
    """A DiagnosticStatus level as an int (rclpy gives a byte)."""
    return int.from_bytes(status.level, "little") if isinstance(status.level, bytes) else int(status.level)

