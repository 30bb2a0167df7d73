"""The mocap_bridge node: poses in, the observer's predicted state out on ``state/odometry`` at 50 Hz.

A thin wrapper of :class:`omni_mocap_bridge.observer.LuenbergerObserver` (seed 000 §VI-A):
every pose updates the observer at its capture time; every offboard tick ``t_j = j * 20 ms``
the node publishes ``observer.predict(t_j)``, stamped ``t_j + prediction_horizon_s`` (the time
the state is predicted for, when the command computed from it acts on board).  The commands
the controllers send back (``cmd/thrust`` + ``cmd/angular_velocity``, the i-th of each sent at
``t_i``) are recorded in the observer for the prediction.

Sources (parameter ``source``): ``topic`` reads ``mocap/pose`` (the plant's in sim, or any
publisher of PoseStamped); other names are real motion-capture clients of
:mod:`omni_mocap_bridge.clients` when that module provides them.

Lockstep: tick j is computed once every input it depends on is there -- the poses captured up
to ``t_j - lockstep_pose_delay_s`` (the plant's mocap delay: they are delivered by t_j) and the
commands of ticks 0 .. j-1 -- never on arrival order.  The pose captured at 0 is always used
by tick 0.  Realtime: a simulation-time timer runs the ticks with what has arrived, and a stale
observer (no pose for ``observer.stale_after_s``) publishes nothing, so the rate loop falls
back to its safe hold.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node

from omni_bringup import convert, topics
from omni_bringup.node_main import run_node
from omni_bringup.ros_params import NodeParameters
from omni_mocap_bridge.observer import LuenbergerObserver, ObserverParams
from omni_model.params import spec, validate

SOURCES_BUILTIN = ("topic",)


@dataclass(frozen=True)
class BridgeParams:
    lockstep_pose_delay_s: float = spec(
        "lockstep: a tick at t uses the poses captured up to t minus this (set it to the plant's mocap.delay_s)",
        "s", 0.0, 1.0, default=0.0)

    def __post_init__(self) -> None:
        validate(self, "mocap_bridge.")


def _clients():
    """omni_mocap_bridge.clients (the MAVLink/mocap engineer's), or None where it cannot be imported."""
    try:
        from omni_mocap_bridge import clients
    except ImportError:
        return None
    return clients


def parameter_layout() -> tuple[list[tuple[str, type]], list[str]]:
    groups: list[tuple[str, type]] = [("observer.", ObserverParams), ("", BridgeParams)]
    clients = _clients()
    if clients is not None and hasattr(clients, "SourceOptions"):
        # The real sources' options (mocap.host, mocap.port, ...): declared with every source so a
        # params file for a real vehicle is valid with source topic too (and typos still fail).
        groups.append(("mocap.", clients.SourceOptions))
    return groups, ["time_mode", "source"]


def _client_sources() -> tuple[str, ...]:
    clients = _clients()  # owned by the MAVLink/mocap engineer
    if clients is None:
        return ()
    names = getattr(clients, "SOURCES", None) or getattr(clients, "CLIENTS", None) or ()
    return tuple(n for n in names if n not in SOURCES_BUILTIN)


class MocapBridgeNode(Node):
    def __init__(self) -> None:
        super().__init__("mocap_bridge")
        self.parameters = NodeParameters(self)
        vehicle = self.parameters.declare_vehicle()
        observer_params = self.parameters.declare("observer", ObserverParams, "observer.",
                                                  on_change=self._on_observer_params)
        self.settings = self.parameters.declare("node", BridgeParams,
                                                on_change=lambda p: setattr(self, "settings", p))
        self.time_mode = self.parameters.declare_choice("time_mode", "lockstep", topics.TIME_MODES,
                                                        "lockstep | realtime", read_only=True)
        self.source = self.parameters.declare_choice("source", "topic", SOURCES_BUILTIN + _client_sources(),
                                                     "where poses come from", read_only=True)
        clients = _clients()
        self.source_options = None
        if clients is not None and hasattr(clients, "declare_source_parameters"):
            # mocap.* before the typo check: `-p mocap.port:=...` is a parameter of this node.
            self.source_options = clients.declare_source_parameters(self)
        self.parameters.check_unknown_overrides()
        self.lockstep = self.time_mode == "lockstep"
        self.observer = LuenbergerObserver(observer_params, vehicle.body.mass_kg, vehicle.body.gravity_m_s2)
        self._pending_observer: ObserverParams | None = None

        self._period_ns = int(round(topics.OFFBOARD_PERIOD_S * 1e9))
        self._mocap_period_ns = int(round(1e9 / topics.MOCAP_RATE_HZ))
        self._poses: deque[tuple[int, tuple | None]] = deque()  # (capture ns, (p, q) or None if rejected)
        self._last_capture: int | None = None
        self._thrusts: list[tuple[int, np.ndarray | None]] = []  # (stamp ns, thrust) in arrival order
        self._omegas: list[tuple[int, np.ndarray | None]] = []
        self._recorded = 0  # commands handed to the observer
        self._sent: dict[int, int] = {}  # odometry stamp ns -> tick time ns (to place the answers)
        self._next_tick = 0
        self.rejected = 0
        self.ticks = 0

        lock = self.lockstep
        self.publisher = self.create_publisher(topics.msg_class(topics.topic("state/odometry").msg_type),
                                               "state/odometry", topics.qos("state/odometry", lock))
        vec = topics.msg_class(topics.topic("cmd/thrust").msg_type)
        self.create_subscription(vec, "cmd/thrust", lambda m: self._on_command(m, self._thrusts),
                                 topics.qos("cmd/thrust", lock))
        self.create_subscription(vec, "cmd/angular_velocity", lambda m: self._on_command(m, self._omegas),
                                 topics.qos("cmd/angular_velocity", lock))
        self._client = None
        if self.source == "topic":
            self.create_subscription(topics.msg_class(topics.topic("mocap/pose").msg_type), "mocap/pose",
                                     self._on_pose_msg, topics.qos("mocap/pose", lock))
        else:
            from omni_mocap_bridge import clients

            self._client = clients.make_source(self.source, self, self._on_pose)
        if not lock:
            self.create_timer(topics.OFFBOARD_PERIOD_S, self._on_timer)  # simulation time
        self.get_logger().info(f"mocap bridge up: source {self.source}, {self.time_mode}, "
                               f"horizon {observer_params.prediction_horizon_s * 1e3:.0f} ms")

    # -- parameters: the observer takes new values at the next tick ---------------------------
    def _on_observer_params(self, params: ObserverParams) -> None:
        self._pending_observer = params

    def _apply_pending_params(self) -> None:
        if self._pending_observer is not None:
            self.observer.params = self._pending_observer
            self._pending_observer = None

    # -- inputs ---------------------------------------------------------------------------------
    def _reject(self, what: str) -> None:
        self.rejected += 1
        self.get_logger().warning(f"{what} dropped ({self.rejected} so far)", throttle_duration_sec=1.0)

    def _on_pose_msg(self, msg) -> None:
        stamp = convert.time_ns(msg.header.stamp)
        decoded = convert.pose_from_msg(msg)
        if decoded is None:
            self._reject("non-finite mocap/pose")
            self._on_pose(stamp, None)
        else:
            self._on_pose(stamp, (decoded[1], decoded[2]))

    def _on_pose(self, capture_ns: int, pose: tuple | None) -> None:
        """One pose (capture time ns, (position, quaternion)) -- also the entry point of real clients."""
        if self._last_capture is not None and capture_ns <= self._last_capture:
            return  # duplicate (republished step) or out of order
        self._last_capture = capture_ns
        self._poses.append((capture_ns, pose))
        if self.lockstep:
            self._run_ready_ticks()

    def _on_command(self, msg, into: list) -> None:
        decoded = convert.vector3_from_msg(msg)
        if decoded is None:
            self._reject("non-finite command")
        into.append((convert.time_ns(msg.header.stamp), None if decoded is None else decoded[1]))
        if self.lockstep:
            self._run_ready_ticks()

    # -- ticks ---------------------------------------------------------------------------------
    def _feed(self, until_capture_ns: int) -> None:
        while self._poses and self._poses[0][0] <= until_capture_ns:
            capture, pose = self._poses.popleft()
            if pose is not None and not self.observer.update_pose(capture * 1e-9, pose[0], pose[1]):
                self._reject(f"pose captured at {capture * 1e-9:.3f} s (observer refused it)")

    def _record_commands(self, count: int) -> None:
        """Hand the first ``count`` commands to the observer, placed at the tick they answer."""
        horizon_ns = int(round(self.observer.params.prediction_horizon_s * 1e9))
        while self._recorded < min(count, len(self._thrusts), len(self._omegas)):
            i = self._recorded
            (stamp, f), (_, w) = self._thrusts[i], self._omegas[i]
            if f is not None and w is not None:
                sent_ns = self._sent.get(stamp, stamp - horizon_ns)
                self.observer.record_command(sent_ns * 1e-9, f, w)
            self._recorded += 1

    def _run_ready_ticks(self) -> None:
        delay_ns = int(round(self.settings.lockstep_pose_delay_s * 1e9))
        while True:
            j = self._next_tick
            t_ns = j * self._period_ns
            limit = max(t_ns - delay_ns, 0)
            needed = (limit // self._mocap_period_ns) * self._mocap_period_ns  # last capture <= limit
            if self._last_capture is None or self._last_capture < needed:
                return
            if len(self._thrusts) < j or len(self._omegas) < j:
                return
            self._apply_pending_params()
            self._feed(limit)
            self._record_commands(j)
            self._publish(t_ns)
            self._next_tick += 1

    def _on_timer(self) -> None:
        now = self.get_clock().now().nanoseconds
        self._apply_pending_params()
        self._feed(now)
        self._record_commands(len(self._thrusts))
        if not self.observer.initialized:
            self.get_logger().warning("no pose yet: nothing to publish", throttle_duration_sec=2.0)
            return
        if self.observer.is_stale(now * 1e-9):
            self.get_logger().warning("mocap stale: not publishing state/odometry", throttle_duration_sec=1.0)
            return
        self._publish(now)

    def _publish(self, t_ns: int) -> None:
        if not self.observer.initialized:
            return
        try:
            state = self.observer.predict(t_ns * 1e-9)
        except (ValueError, RuntimeError) as error:
            self._reject(f"prediction at {t_ns * 1e-9:.3f} s ({error}); repeating the last estimate")
            state = None
        if state is not None and not state.is_finite():
            self._reject("non-finite estimate; repeating the last estimate")
            state = None
        if state is None:
            # Every tick is answered (lockstep: the controllers and the rate loop count on it).
            state = getattr(self, "_last_state", None)
            if state is None:
                return
        self._last_state = state
        stamp_ns = t_ns + int(round(self.observer.params.prediction_horizon_s * 1e9))
        self._sent[stamp_ns] = t_ns
        if len(self._sent) > 4096:
            self._sent.pop(next(iter(self._sent)))
        self.ticks += 1
        self.publisher.publish(convert.odometry_msg(stamp_ns * 1e-9, state))

    def close(self) -> None:
        stop = getattr(self._client, "close", None)
        if callable(stop):
            stop()


def main(args: list[str] | None = None) -> int:
    return run_node(MocapBridgeNode, "mocap_bridge", args)


if __name__ == "__main__":
    raise SystemExit(main())
