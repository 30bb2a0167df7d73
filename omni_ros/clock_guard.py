"""``/clock`` hygiene for every node on simulated time.

rclpy's TimeSource subscribes ``/clock`` itself in each node with ``use_sim_time`` and turns every
message into a ``Time``: one message with negative (int32-overflowed) seconds raises
("Seconds value must not be negative") in the executor and kills the node.  :func:`guard_clock`
puts :class:`omni_model.input_guard.ClockGate` in front of it: readings that overflow, go
backwards or jump (beyond what the wall time since the last reading allows: a node that was
stopped missed readings) are refused (logged, counted in ``node.clock_gate``) and the node's
clock keeps its last good value.
"""

from __future__ import annotations

import time
from typing import Any

from omni_model.input_guard import ClockGate

# A /clock reading more than this ahead of the last one is refused (the plant publishes every 10 ms of
# simulated time; a paused and resumed graph continues from where it stopped).
MAX_CLOCK_JUMP_S = 1.0


def guard_clock(node: Any, max_jump_s: float = MAX_CLOCK_JUMP_S) -> ClockGate | None:
    """Filter ``node``'s /clock through a :class:`ClockGate`; returns it (None: the node has no time source)."""
    source = getattr(node, "_time_source", None)
    if source is None or not callable(getattr(source, "clock_callback", None)):
        return None
    gate = ClockGate(max_jump_s)
    forward = source.clock_callback  # rclpy's own: sets the ROS time of every attached clock
    logger = node.get_logger()

    def guarded(msg: Any) -> None:
        if gate.offer(msg.clock.sec, msg.clock.nanosec, time.monotonic_ns()) is None:
            logger.warning(f"/clock refused: {gate.last_reason} ({gate.refused} refused so far)",
                           throttle_duration_sec=1.0)
            return
        forward(msg)

    # The instance attribute shadows the method for a subscription made later (use_sim_time set at
    # run time); the existing subscription is redirected.
    source.clock_callback = guarded
    subscription = getattr(source, "_clock_sub", None)
    if subscription is not None:
        subscription.callback = guarded
    node.clock_gate = gate
    return gate
