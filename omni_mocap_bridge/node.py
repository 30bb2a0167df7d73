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

Input hygiene (omni_model.input_guard, parameters ``input.*``): a pose whose stamp is too far
ahead of the node's clock, too old, or not newer than the last is dropped and counted (an
outlier never blocks the stream: after ``input.resync_count`` older poses in a row it is
followed again); so is a pose outside the flight volume, jumping too far, or in another frame
than ``world``.  The commands are matched to the tick they answer by stamp (the odometry stamp
of that tick); one that answers no published tick, or a tick already answered, is dropped.
"""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node

from omni_ros import convert, tf, topics
from omni_ros.input_diagnostics import InputRejections
from omni_ros.node_main import run_node
from omni_ros.ros_params import NodeParameters
from omni_mocap_bridge.observer import LuenbergerObserver, ObserverParams
from omni_model.input_guard import InputGuardParams, PlausibilityGate, StampGate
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
    """omni_mocap_bridge.clients, or None where it cannot be imported."""
    try:
        from omni_mocap_bridge import clients
    except ImportError:
        return None
    return clients


def parameter_layout() -> tuple[list[tuple[str, type]], list[str]]:
    groups: list[tuple[str, type]] = [("observer.", ObserverParams), ("", BridgeParams), ("input.", InputGuardParams)]
    clients = _clients()
    if clients is not None and hasattr(clients, "SourceOptions"):
        # The real sources' options (mocap.host, mocap.port, ...): declared with every source so a
        # params file for a real vehicle is valid with source topic too (and typos still fail).
        groups.append(("mocap.", clients.SourceOptions))
    return groups, ["time_mode", "source"]


def _client_sources() -> tuple[str, ...]:
    clients = _clients()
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
        self.guard = self.parameters.declare("input", InputGuardParams, "input.", on_change=self._on_guard)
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
        # Lockstep: every capture stamp that arrived within the clock bounds, sorted (a tick is ready when
        # the plant has captured near the time it needs -- never on the word of one outlier stamp).
        self._seen: list[int] = []
        # The commands by the tick they answer: tick index -> {kind: value}; a command's stamp is the
        # odometry stamp of its tick (self._sent).
        self._answers: dict[int, dict[str, np.ndarray | None]] = {}
        self._recorded = 0  # commands handed to the observer (ticks 0 .. _recorded - 1)
        self._sent: dict[int, int] = {}  # odometry stamp ns -> tick time ns (to place the answers)
        self._tick_of_stamp: dict[int, int] = {}  # odometry stamp ns -> tick index
        self._tick_times: dict[int, int] = {}  # tick index -> tick time ns
        self._published = 0
        self._next_tick = 0
        self._pose_gate: StampGate = StampGate(0.0)
        self._plausible = PlausibilityGate(self.guard)
        self._on_guard(self.guard)
        self.inputs = InputRejections(self)
        self.ticks = 0

        lock = self.lockstep
        self.publisher = self.create_publisher(topics.msg_class(topics.topic("state/odometry").msg_type),
                                               "state/odometry", topics.qos("state/odometry", lock))
        # world -> base_link of each estimate, for RViz / Foxglove / tf2 (omni_ros.tf).
        self._tf = tf.TfBroadcaster(self)
        self._body_frame = tf.frame(topics.BODY_FRAME, self.get_namespace())
        vec = topics.msg_class(topics.topic("cmd/thrust").msg_type)
        self.create_subscription(vec, "cmd/thrust", lambda m: self._on_command(m, "cmd/thrust"),
                                 topics.qos("cmd/thrust", lock))
        self.create_subscription(vec, "cmd/angular_velocity", lambda m: self._on_command(m, "cmd/angular_velocity"),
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

    def _on_guard(self, guard: InputGuardParams) -> None:
        self.guard = guard
        self._pose_gate.configure(guard.max_sensor_lead_s, guard.max_age_s, guard.resync_count)
        self._plausible.params = guard

    # -- inputs ---------------------------------------------------------------------------------
    def _on_pose_msg(self, msg) -> None:
        if not self.inputs.frame_ok(msg, "mocap/pose", self.guard.check_frames):
            return
        stamp = convert.time_ns(msg.header.stamp)
        decoded = convert.pose_from_msg(msg)
        if decoded is None:
            self.inputs.reject("mocap/pose", "non-finite or zero quaternion")
            self._on_pose(stamp, None)
        else:
            self._on_pose(stamp, (decoded[1], decoded[2]))

    def _on_pose(self, capture_ns: int, pose: tuple | None) -> None:
        """One pose (capture time ns, (position, quaternion)) -- also the entry point of real clients."""
        gate = self._pose_gate
        now_ns = self.get_clock().now().nanoseconds
        if self.lockstep and gate.clock_reason(capture_ns, now_ns) is None:
            bisect.insort(self._seen, capture_ns)
            if len(self._seen) > 2048:
                del self._seen[:1024]
        if pose is not None:
            # Content first: a rejected pose never moves the stream's order.
            why = self._plausible.check(capture_ns * 1e-9, pose[0])
            if why is not None:
                self.inputs.reject("mocap/pose", why)
                pose = None  # the capture still happened: lockstep ticks wait on it
        accepted = gate.offer(capture_ns, pose, now_ns)
        if not accepted:
            if gate.last_reason != "duplicate stamp":  # a republished step
                self.inputs.reject("mocap/pose", gate.last_reason)
            return
        if gate.resynced:
            # The newest capture was an outlier: drop what was queued after the run.
            while self._poses and self._poses[-1][0] >= accepted[0][0]:
                self._poses.pop()
        self._poses.extend(accepted)
        self._last_capture = gate.last_ns
        if self.lockstep:
            self._run_ready_ticks()

    def _on_command(self, msg, name: str) -> None:
        decoded = convert.vector3_from_msg(msg)
        if decoded is None:
            self.inputs.reject(name, "non-finite")
        stamp = convert.time_ns(msg.header.stamp)
        tick = self._tick_of_stamp.get(stamp)
        if tick is None and self.lockstep:
            # An answer may arrive before this node's own record of the tick (a re-run feeds the bag's
            # order): lockstep tick j's odometry is stamped j * period + prediction horizon.
            horizon_ns = int(round(self.observer.params.prediction_horizon_s * 1e9))
            j, off = divmod(stamp - horizon_ns, self._period_ns)
            if off == 0 and j >= self._published:
                tick = j
        kind = "thrust" if name == "cmd/thrust" else "omega"
        if tick is None:
            self.inputs.reject(name, f"stamp {stamp * 1e-9:.6f} s answers no published state/odometry")
            return
        if tick < self._recorded or kind in self._answers.get(tick, ()):
            self.inputs.reject(name, f"second answer to the state/odometry of {stamp * 1e-9:.6f} s")
            return
        self._answers.setdefault(tick, {})[kind] = None if decoded is None else decoded[1]
        if self.lockstep:
            self._run_ready_ticks()

    # -- ticks ---------------------------------------------------------------------------------
    def _feed(self, until_capture_ns: int) -> None:
        while self._poses and self._poses[0][0] <= until_capture_ns:
            capture, pose = self._poses.popleft()
            if pose is not None and not self.observer.update_pose(capture * 1e-9, pose[0], pose[1]):
                self.inputs.reject(f"pose captured at {capture * 1e-9:.3f} s (observer refused it)")

    def _answered(self, count: int) -> bool:
        """Both commands of each of the first ``count`` published ticks are here."""
        return all(len(self._answers.get(i, ())) == 2 for i in range(self._recorded, count))

    def _record_commands(self, count: int) -> None:
        """Hand the commands of the first ``count`` ticks to the observer, placed at the tick they answer.

        Realtime: a tick whose answer is incomplete while a later one is complete is skipped (its
        command was lost); lockstep waits for every answer (_answered) before it gets here.
        """
        complete = [i for i, a in self._answers.items() if len(a) == 2 and i < count]
        last = max(complete, default=-1)
        while self._recorded <= last:
            i = self._recorded
            answer = self._answers.pop(i, {})
            f, w = answer.get("thrust"), answer.get("omega")
            sent_ns = self._tick_times.get(i)
            if f is not None and w is not None and sent_ns is not None:
                self.observer.record_command(sent_ns * 1e-9, f, w)
            self._recorded += 1

    def _run_ready_ticks(self) -> None:
        delay_ns = int(round(self.settings.lockstep_pose_delay_s * 1e9))
        while True:
            j = self._next_tick
            t_ns = j * self._period_ns
            limit = max(t_ns - delay_ns, 0)
            needed = (limit // self._mocap_period_ns) * self._mocap_period_ns  # last capture <= limit
            if not self._captured_near(needed):
                return
            if not self._answered(self._published):
                return
            self._apply_pending_params()
            self._feed(limit)
            self._record_commands(self._published)
            self._publish(t_ns)
            self._next_tick += 1

    def _captured_near(self, needed_ns: int) -> bool:
        """Lockstep: the plant has captured up to ``needed``: a pose captured in [needed, needed + 2 nominal
        mocap periods] arrived, or two captured at or after it (a slower capture rate).  One stamp far
        ahead proves nothing: it would let ticks run on poses that were never captured."""
        i = bisect.bisect_left(self._seen, needed_ns)
        return i < len(self._seen) and (self._seen[i] <= needed_ns + 2 * self._mocap_period_ns
                                        or len(self._seen) - i >= 2)

    def _on_timer(self) -> None:
        now = self.get_clock().now().nanoseconds
        self._apply_pending_params()
        self._feed(now)
        self._record_commands(self._published)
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
            self.inputs.reject(f"prediction at {t_ns * 1e-9:.3f} s ({error}); repeating the last estimate")
            state = None
        if state is not None and not state.is_finite():
            self.inputs.reject("non-finite estimate; repeating the last estimate")
            state = None
        if state is None:
            # Every tick is answered (lockstep: the controllers and the rate loop count on it).
            state = getattr(self, "_last_state", None)
            if state is None:
                return
        self._last_state = state
        stamp_ns = t_ns + int(round(self.observer.params.prediction_horizon_s * 1e9))
        self._sent[stamp_ns] = t_ns
        self._tick_of_stamp[stamp_ns] = self._published
        self._tick_times[self._published] = t_ns
        self._published += 1
        for table in (self._sent, self._tick_of_stamp, self._tick_times):
            if len(table) > 4096:
                table.pop(next(iter(table)))
        self.ticks += 1
        odometry = convert.odometry_msg(stamp_ns * 1e-9, state)
        self.publisher.publish(odometry)
        self._tf.send([tf.transform(odometry.header.stamp, topics.WORLD_FRAME, self._body_frame,
                                    state.position_m, state.quaternion)])

    def close(self) -> None:
        stop = getattr(self._client, "close", None)
        if callable(stop):
            stop()


def main(args: list[str] | None = None) -> int:
    return run_node(MocapBridgeNode, "mocap_bridge", args)


if __name__ == "__main__":
    raise SystemExit(main())
