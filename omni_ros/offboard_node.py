"""What the two offboard controller nodes share: the odometry-driven tick over the reference buffer
(omni_model.reference_buffer).

Both controllers run once per ``state/odometry`` message (50 Hz, stamped with the time the state
is predicted for, i.e. when the command computed from it acts on board) and answer it with one
command stamped with the same time.  The reference is taken at that time from the
``reference/setpoint`` stream, which the trajectory node publishes ahead of the clock.

Lockstep determinism: a state is processed only once the reference stream covers its stamp
(a setpoint stamped at or after it has arrived -- the trajectory publishes in order, so the
setpoint the state needs is then there too).  The inputs of every computation are thus fixed
by stamps, never by arrival order.  In realtime mode a state is processed at once with the
newest reference available.

Input hygiene (omni_model.input_guard, parameters ``input.*``): a state or reference whose stamp
is too far ahead of the node's clock, too old, or whose frame_id is not the topic's, is dropped
and counted; so is a state outside the flight volume or jumping too far.  An outlier stamp never
blocks a stream: after ``input.resync_count`` older messages in a row the stream is followed
again and what was kept after the outlier is discarded.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
from rclpy.node import Node

from omni_ros import convert, topics
from omni_ros.input_diagnostics import InputRejections
from omni_ros.ros_params import NodeParameters
from omni_model.input_guard import InputGuardParams, PlausibilityGate, StampGate
from omni_model.reference_buffer import ReferenceBuffer, offer_reference
from omni_model.state import Reference, RigidBodyState

# The longest step a controller takes between two states (five offboard periods).
MAX_STEP_S = 5 * topics.OFFBOARD_PERIOD_S


class OffboardCommandNode(Node):
    """Base of position_controller and attitude_controller: odometry + reference -> one Vector3 command."""

    output_topic = ""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.parameters = NodeParameters(self)
        self.time_mode = self.parameters.declare_choice(
            "time_mode", "lockstep", topics.TIME_MODES,
            "lockstep: wait for the reference covering each state; realtime: use the newest", read_only=True)
        self.lockstep = self.time_mode == "lockstep"
        self.references = ReferenceBuffer()
        self._queue: deque[tuple[int, RigidBodyState]] = deque()
        self._last_stamp: int | None = None
        self.guard = self.parameters.declare("input", InputGuardParams, "input.", on_change=self._on_guard)
        self._odometry_gate: StampGate = StampGate(0.0)
        self._reference_gate: StampGate = StampGate(0.0)
        self._plausible = PlausibilityGate(self.guard)
        self._on_guard(self.guard)
        self.inputs = InputRejections(self)
        self.ticks = 0
        lock = self.lockstep
        self.publisher = self.create_publisher(
            topics.msg_class(topics.topic(self.output_topic).msg_type), self.output_topic,
            topics.qos(self.output_topic, lock))
        self.create_subscription(topics.msg_class(topics.topic("state/odometry").msg_type), "state/odometry",
                                 self._on_odometry, topics.qos("state/odometry", lock))
        self.create_subscription(topics.msg_class(topics.topic("reference/setpoint").msg_type),
                                 "reference/setpoint", self._on_reference, topics.qos("reference/setpoint", lock))

    # -- to be provided by the controller -----------------------------------------------
    def compute(self, state: RigidBodyState, ref: Reference, dt: float) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def _on_guard(self, guard: InputGuardParams) -> None:
        self.guard = guard
        self._odometry_gate.configure(guard.max_future_s, guard.max_age_s, guard.resync_count)
        self._reference_gate.configure(guard.max_reference_lead_s, guard.max_age_s, guard.resync_count)
        self._plausible.params = guard

    # -- inputs --------------------------------------------------------------------------
    def _on_reference(self, msg: Any) -> None:
        ref = self.inputs.decoded(msg, "reference/setpoint", convert.reference_from_msg, self.guard.check_frames)
        if ref is None:
            return
        accepted, why = offer_reference(self._reference_gate, self.references, convert.time_ns(msg.header.stamp), ref,
                                        self.get_clock().now().nanoseconds)
        if why is not None:
            self.inputs.reject("reference/setpoint", why)
        if accepted:
            self._process()

    def _on_odometry(self, msg: Any) -> None:
        decoded = self.inputs.decoded(msg, "state/odometry", convert.state_from_odometry, self.guard.check_frames)
        if decoded is None:
            return
        stamp = convert.time_ns(msg.header.stamp)
        # Content first: a rejected state never moves the stream's order (in lockstep, a real state
        # dropped as out of order behind it would never be answered).
        why = self._plausible.check(stamp * 1e-9, decoded[1].position_m)
        if why is not None:
            self.inputs.reject("state/odometry", why)
            return
        gate = self._odometry_gate
        accepted = gate.offer(stamp, decoded[1], self.get_clock().now().nanoseconds)
        if not accepted:
            if gate.last_reason != "duplicate stamp":  # a republished step
                self.inputs.reject("state/odometry", gate.last_reason)
            return
        if gate.resynced:
            # The newest stamp was an outlier: what is still queued after the run is dropped, and
            # the answered stamps go back with the stream.
            while self._queue and self._queue[-1][0] >= accepted[0][0]:
                self._queue.pop()
            self._last_stamp = None
        self._queue.extend(accepted)
        self._process()

    def _process(self) -> None:
        while self._queue:
            stamp, state = self._queue[0]
            if self.lockstep and not self.references.covers(stamp):
                return
            if not self.lockstep and len(self.references) == 0:
                self._queue.popleft()
                self.get_logger().warning("no reference/setpoint yet: state ignored", throttle_duration_sec=2.0)
                continue
            self._queue.popleft()
            ref = self.references.sample(stamp)
            dt = topics.OFFBOARD_PERIOD_S if self._last_stamp is None else (stamp - self._last_stamp) * 1e-9
            # After a gap (the node was stopped or starved, realtime) the controllers' integrators must
            # not integrate over time they did not run: at most MAX_STEP_S per state.
            dt = min(max(dt, 1e-4), MAX_STEP_S)
            self._last_stamp = stamp
            try:
                out = np.asarray(self.compute(state, ref, dt), dtype=float)
            except ValueError as error:  # a core refusing its input: never raise from a callback
                self.inputs.reject(f"state at {stamp * 1e-9:.3f} s ({error}); holding the last command")
                out = self.fallback()
            if out.shape != (3,) or not np.all(np.isfinite(out)):
                self.inputs.reject(f"non-finite command {out!r}; holding the last command")
                out = self.fallback()
            else:
                self._last_good = out
            # Every state is answered (lockstep: the rate loop counts the answers).
            self.ticks += 1
            self.publisher.publish(convert.vector3_msg(stamp * 1e-9, out))

    def fallback(self) -> np.ndarray:
        """What to send when the controller cannot compute: its last good command (zero before any)."""
        last = getattr(self, "_last_good", None)
        return np.zeros(3) if last is None else last.copy()
