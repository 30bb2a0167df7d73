"""The rate_loop node: the onboard 500 Hz loop -- eq. 68 (or seed 003's moment law) and the allocator.

A thin wrapper of :class:`omni_allocator.rate.OnboardRateLoop` (the class the ROS-free runner
flies) around :class:`omni_allocator.allocation.ControlAllocator`.  Inputs: ``imu`` (gyro) and
``rotor/state`` at 500 Hz from the vehicle, ``cmd/thrust`` + ``cmd/angular_velocity`` at 50 Hz
from offboard.  Outputs per tick: ``rotor/command`` and ``wrench/command`` (the wrench the
allocated thrusts produce, after saturation), stamped with the gyro sample's time; at 10 Hz
``rate_loop/status``.

Timing.  Like PX4's rate controller, a tick runs on each gyro sample (paired with the rotor
state of the same stamp).  An offboard command acts ``command_delay_s`` after it was sent (the
radio and processing latency of the paper's loop; 0 on a real vehicle, where the link itself
is the delay).  In lockstep the i-th command is the answer to offboard tick i (sent at
``i * 20 ms``) and acts from ``i * 20 ms + command_delay_s``: a tick at t waits until every
command acting by t has arrived, so what a tick computes never depends on arrival order.  In
realtime a thread runs the ticks at ``rate_hz`` against the monotonic clock with the newest
inputs; a tick that starts more than half a period late, or computes for longer than a period,
is a missed deadline.

Safety (STYLE item 4): non-finite inputs are dropped and counted (``rejected_inputs``), never
passed to a rotor; a command older than ``command_timeout_s`` makes OnboardRateLoop hold the
safe command (last thrust, zero body rate), which this node reports (log + status).
Parameter changes reach the allocator and the rate controller at the next tick.

Input hygiene (omni_model.input_guard, parameters ``input.*``): every input's stamp is checked
against the node's clock (too far ahead or too old: dropped and counted with the reason) and its
frame_id against omni_ros.topics.  In lockstep the commands are paired by stamp
(:class:`~omni_model.input_guard.CommandPairer`): the k-th pair answers offboard tick k; an
unpaired, duplicate or late command is dropped and counted.  In realtime ``cmd/thrust`` and
``cmd/angular_velocity`` each keep their own staleness clock (the older one starts the command
timeout, so either going quiet holds safe), a stream whose newest stamp was an outlier is
followed again after ``input.resync_count`` messages, and ``imu`` / ``rotor/state`` each have
a watchdog on the steady clock.  A dropped gyro sample is replaced by the last good one for at
most ``input.gyro_hold_ticks`` ticks, then the loop holds safe.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from omni_allocator.allocation import AllocatorParams, ControlAllocator
from omni_allocator.fault_detect import FaultDetectorParams
from omni_model.geometric_law import GeometricGains, check_gain_conditions
from omni_allocator.rate import RATE_LOOP_LAWS, OnboardRateLoop, RateGains, RateLoopParams, rate_loop_conditions
from omni_ros import convert, topics
from omni_ros.input_diagnostics import InputRejections
from omni_ros.node_main import run_node
from omni_ros.ros_params import NodeParameters
from omni_model.input_guard import CommandPairer, GyroHold, InputGuardParams, InputWatchdog, StampGate
from omni_model.params import spec, validate
from omni_model.reference_buffer import ReferenceBuffer, offer_reference


@dataclass(frozen=True)
class RateNodeParams:
    command_delay_s: float = spec("an offboard command acts this long after it was sent (modelled link "
                                  "latency; 0 on a real vehicle)", "s", 0.0, 1.0, default=0.0)
    stats_file: str = spec("write tick periods and compute times (JSON) here at shutdown; empty: don't",
                           default="")

    def __post_init__(self) -> None:
        validate(self, "rate_loop.")


def parameter_layout() -> tuple[list[tuple[str, type]], list[str]]:
    from omni_ros.deadline import DeadlineParams, RealtimeParams

    return ([("", RateGains), ("", RateLoopParams), ("allocator.", AllocatorParams), ("geometric.", GeometricGains),
             ("", RateNodeParams), ("input.", InputGuardParams), ("fault.", FaultDetectorParams),
             ("deadline.", DeadlineParams),
             ("realtime.", RealtimeParams)], ["law", "time_mode"])


class RateLoopNode(Node):
    def __init__(self) -> None:
        super().__init__("rate_loop")
        self.parameters = NodeParameters(self)
        self.vehicle = self.parameters.declare_vehicle()
        self.law = self.parameters.declare_choice("law", "cascaded", RATE_LOOP_LAWS,
                                                  "cascaded: eq. 68; geometric: seed 003 eq. 10-11", read_only=True)
        self.time_mode = self.parameters.declare_choice("time_mode", "lockstep", topics.TIME_MODES,
                                                        "lockstep: tick on each gyro sample, wait for the commands "
                                                        "due; realtime: steady-clock timer", read_only=True)
        self._pending: dict[str, object] = {}
        rate_gains = self.parameters.declare("rate", RateGains, on_change=lambda v: self._defer("rate", v))
        loop_params = self.parameters.declare("loop", RateLoopParams, on_change=lambda v: self._defer("loop", v))
        alloc = self.parameters.declare("allocator", AllocatorParams, "allocator.",
                                        on_change=lambda v: self._defer("allocator", v))
        geometric = self.parameters.declare("geometric", GeometricGains, "geometric.",
                                            on_change=lambda v: self._defer("geometric", v))
        self.settings = self.parameters.declare("node", RateNodeParams,
                                                on_change=lambda v: setattr(self, "settings", v))
        self.guard = self.parameters.declare("input", InputGuardParams, "input.", on_change=self._on_guard)
        fault = self.parameters.declare("fault", FaultDetectorParams, "fault.", read_only=True)
        # Deadline monitor (realtime): DEGRADED on status + /diagnostics, safe hold (deadline_hook).
        from omni_allocator.deadline_hook import DeadlineHook

        self.deadline = DeadlineHook(self, loop_params.rate_hz, enabled=self.time_mode != "lockstep")
        # Conditions across groups a change must keep (the loop period vs tau_omega; seed 003 eq. 12/21).
        self.parameters.add_check(("rate", "loop"), rate_loop_conditions)
        self.parameters.add_check(("geometric",), lambda g: check_gain_conditions(
            g, self.vehicle.body.mass_kg, self.vehicle.inertia))
        self.parameters.check_unknown_overrides()
        self.lockstep = self.time_mode == "lockstep"

        allocator = ControlAllocator(self.vehicle, alloc.epsilon, alloc.hysteresis_s, alloc.efficacy_thrust,
                                     alloc.efficacy_torque, power_constraint=alloc.power_constraint,
                                     saturation=alloc.saturation)
        self.onboard = OnboardRateLoop(self.vehicle, allocator, rate_gains, self.law, geometric, loop_params, fault)
        self._fault_reported = False
        n = self.vehicle.rotor_count
        self._imu: dict[int, np.ndarray | None] = {}
        self._rotor: dict[int, np.ndarray | None] = {}
        self._latest_imu: np.ndarray | None = None
        self._latest_rotor: np.ndarray | None = None
        # Lockstep: the commands paired by stamp; the k-th answers offboard tick k (its stamp = the
        # odometry stamp it answers).
        self._pairer = CommandPairer()
        # Realtime: each input's stamps in order, and a staleness clock per input.
        self._gates = {name: StampGate(0.0) for name in ("imu", "rotor/state", "cmd/thrust", "cmd/angular_velocity",
                                                          "state/odometry", "reference/setpoint")}
        self._configure_gates(self.guard, loop_params)
        self._imu_seq = 0
        self._ticked_seq = -1
        self._rt_times: dict[str, float] = {}
        self._steady_watchdog = InputWatchdog({"imu": loop_params.command_timeout_s,
                                               "rotor/state": loop_params.command_timeout_s})
        self._gyro = GyroHold(self.guard.gyro_hold_ticks)
        # Eq. 79 at f_max: the scale of the rotor/state plausibility bound.
        self._speed_at_f_max = float(self.vehicle.thrust_to_speed(np.array([self.vehicle.rotor.f_max_N]))[0])
        self.inputs = InputRejections(self, on_reject=self._on_rejected, extra_status=self._fault_status)
        # Geometric law: the attitude setpoint of each command (reference + the offboard attitude).
        self._odometry_q: dict[int, np.ndarray] = {}
        self._references = None
        self._applied = 0
        self._realtime_queue: list[tuple[float, str, np.ndarray, int]] = []
        self._last_tick_ns: int | None = None
        self._last_msgs: tuple = ()
        self._last_good_result = None
        self._initialised = False
        self._safe_hold_reported = False
        self.missed_deadlines = 0
        self.skipped_ticks = 0
        self._periods: list[float] = []
        self._computes: list[float] = []
        self._publish_times: list[float] = []
        self._last_wall: float | None = None
        self._last_compute = 0.0
        self._n = n

        lock = self.lockstep
        self.pub_rotor = self._publisher("rotor/command")
        self.pub_wrench = self._publisher("wrench/command")
        self.pub_status = self._publisher("rate_loop/status")
        self.create_subscription(topics.msg_class(topics.topic("imu").msg_type), "imu", self._on_imu,
                                 topics.qos("imu", lock))
        self.create_subscription(topics.msg_class(topics.topic("rotor/state").msg_type), "rotor/state",
                                 self._on_rotor_state, topics.qos("rotor/state", lock))
        vec = topics.msg_class(topics.topic("cmd/thrust").msg_type)
        self.create_subscription(vec, "cmd/thrust", lambda m: self._on_command(m, "thrust"),
                                 topics.qos("cmd/thrust", lock))
        self.create_subscription(vec, "cmd/angular_velocity", lambda m: self._on_command(m, "omega"),
                                 topics.qos("cmd/angular_velocity", lock))
        if self.law == "geometric":
            self._references = ReferenceBuffer(keep=256)
            self.create_subscription(topics.msg_class(topics.topic("state/odometry").msg_type), "state/odometry",
                                     self._on_odometry, topics.qos("state/odometry", lock))
            self.create_subscription(topics.msg_class(topics.topic("reference/setpoint").msg_type),
                                     "reference/setpoint", self._on_reference, topics.qos("reference/setpoint", lock))
        if not lock:
            steady = Clock(clock_type=ClockType.STEADY_TIME)
            # The loop runs in a thread of its own, against the monotonic clock, like a flight
            # computer's scheduler: an executor timer would share its wake-ups with 1000 input
            # callbacks a second and drop the ticks it is late for.
            self._lock = threading.Lock()
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._realtime_loop, name="rate-loop", daemon=True)
            self._thread.start()
            self.create_timer(1.0 / topics.STATUS_RATE_HZ, self._publish_status_now, clock=steady)
            self.deadline.on_transition = self._publish_status_now
        self.get_logger().info(f"rate loop up: law {self.law}, {self.time_mode}, {loop_params.rate_hz:g} Hz, "
                               f"command delay {self.settings.command_delay_s * 1e3:.0f} ms")

    def _publisher(self, name: str):
        return self.create_publisher(topics.msg_class(topics.topic(name).msg_type), name,
                                     topics.qos(name, self.lockstep))

    # -- parameters: taken at the next tick ------------------------------------------------------
    def _defer(self, key: str, value: object) -> None:
        self._pending[key] = value

    def _on_guard(self, guard: InputGuardParams) -> None:
        self.guard = guard
        self._configure_gates(guard, self.onboard.params)
        self._gyro.max_ticks = guard.gyro_hold_ticks

    def _configure_gates(self, guard: InputGuardParams, loop: RateLoopParams) -> None:
        for name, gate in self._gates.items():
            future = {"reference/setpoint": guard.max_reference_lead_s, "imu": guard.max_sensor_lead_s,
                      "rotor/state": guard.max_sensor_lead_s}.get(name, guard.max_future_s)
            age = min(guard.max_age_s, loop.command_timeout_s) if name.startswith("cmd/") else guard.max_age_s
            gate.configure(future, age, guard.resync_count)

    def _apply_pending(self) -> None:
        if not self._pending:
            return
        pending, self._pending = self._pending, {}
        for key, value in pending.items():
            if key == "rate":
                self.onboard.rate_controller.set_gains(value)
            elif key == "loop":
                self.onboard.set_params(value)
                self._configure_gates(self.guard, value)
                self._steady_watchdog.timeouts_s = {k: value.command_timeout_s for k in self._steady_watchdog.timeouts_s}
            elif key == "allocator":
                self.onboard.set_allocator_params(value)   # keeps the loop's §VII rules (RateLoopParams)
            elif key == "geometric" and self.onboard.geometric is not None:
                self.onboard.geometric.set_gains(value)

    # -- inputs ------------------------------------------------------------------------------------
    def _fault_status(self) -> list:
        """/diagnostics ``<node>: rotor faults`` while the fault detection runs: OK, or ERROR naming the
        rotor dropped, its fault, the detector and when."""
        if self.onboard.fault_detector is None:
            return []
        from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

        s = self.onboard.status
        status = DiagnosticStatus()
        status.name = f"{self.get_fully_qualified_name()}: rotor faults"
        status.hardware_id = self.get_namespace()
        if s.fault_rotor:
            status.level = DiagnosticStatus.ERROR
            status.message = self.onboard.fault_message
            status.values = [KeyValue(key="rotor", value=str(s.fault_rotor)), KeyValue(key="kind", value=s.fault_kind),
                             KeyValue(key="source", value=s.fault_source),
                             KeyValue(key="detected_s", value=f"{s.fault_detected_s:.3f}")]
        else:
            status.level = DiagnosticStatus.OK
            status.message = "no rotor fault"
        return [status]

    def _on_rejected(self, key: str) -> None:
        self.onboard.status.rejected_inputs += 1
        if not self.onboard.status.safe_hold:  # while holding, the status keeps saying why
            self.onboard.status.reason = key

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _clock_ok(self, topic_name: str, stamp: int) -> bool:
        """Lockstep: only the clock bounds apply (everything else is keyed by stamp)."""
        why = self._gates[topic_name].clock_reason(stamp, self._now_ns())
        if why is not None:
            self.inputs.reject(topic_name, why)
            return False
        return True

    def _in_order(self, topic_name: str, stamp: int, item) -> list:
        """Realtime: the gate's verdict -- the items accepted now (a resync hands back the run held)."""
        gate = self._gates[topic_name]
        accepted = gate.offer(stamp, item, self._now_ns())
        if not accepted:
            self.inputs.reject(topic_name, gate.last_reason)
        elif gate.resynced:
            self.get_logger().warning(f"{topic_name}: the newest stamp was an outlier; following the stream again "
                                      f"from {stamp * 1e-9:.3f} s", throttle_duration_sec=1.0)
        return accepted

    def _on_imu(self, msg) -> None:
        if not self.inputs.frame_ok(msg, "imu", self.guard.check_frames):
            return
        stamp = convert.time_ns(msg.header.stamp)
        decoded = convert.omega_from_imu(msg)
        if decoded is None:
            self.inputs.reject("imu", "non-finite angular velocity")
        value = None if decoded is None else decoded[1]
        if not self.lockstep:
            if value is not None and self._in_order("imu", stamp, value):
                with self._lock:
                    self._latest_imu = value
                    self._latest_imu_ns = stamp  # the onboard time: the gyro sample's stamp
                    self._imu_seq += 1
                self._steady_watchdog.feed("imu", time.monotonic())
            return
        if not self._clock_ok("imu", stamp):
            return
        self._imu[stamp] = value
        self._try_lockstep(stamp)

    def _on_rotor_state(self, msg) -> None:
        if not self.inputs.frame_ok(msg, "rotor/state", self.guard.check_frames):
            return
        stamp = convert.time_ns(msg.header.stamp)
        decoded = convert.rotor_speeds_from_state(msg, self._n)
        if decoded is None:
            self.inputs.reject("rotor/state", "non-finite or malformed speeds")
        value = None if decoded is None else decoded[1]
        if value is not None:
            limit = self.guard.max_rotor_speed_ratio * self._speed_at_f_max
            fastest = float(np.max(np.abs(value)))
            if fastest > limit:
                self.inputs.reject("rotor/state", f"speed {fastest:.4g} rad/s beyond +-{limit:.4g} rad/s "
                                            "(input.max_rotor_speed_ratio x the speed at f_max)")
                value = None
        if not self.lockstep:
            if value is not None and self._in_order("rotor/state", stamp, value):
                self._latest_rotor = value
                self._steady_watchdog.feed("rotor/state", time.monotonic())
            return
        if not self._clock_ok("rotor/state", stamp):
            return
        self._rotor[stamp] = value
        self._try_lockstep(stamp)

    def _on_odometry(self, msg) -> None:
        decoded = self.inputs.decoded(msg, "state/odometry", convert.state_from_odometry, self.guard.check_frames)
        if decoded is None:
            return
        stamp = convert.time_ns(msg.header.stamp)
        if not self._clock_ok("state/odometry", stamp):
            return
        self._odometry_q[stamp] = decoded[1].quaternion
        if len(self._odometry_q) > 512:
            self._odometry_q.pop(next(iter(self._odometry_q)))
        self._retry()

    def _on_reference(self, msg) -> None:
        ref = self.inputs.decoded(msg, "reference/setpoint", convert.reference_from_msg, self.guard.check_frames)
        if ref is None:
            return
        accepted, why = offer_reference(self._gates["reference/setpoint"], self._references,
                                        convert.time_ns(msg.header.stamp), ref, self._now_ns())
        if why is not None:
            self.inputs.reject("reference/setpoint", why)
        if accepted:
            self._retry()

    def _retry(self) -> None:
        if self.lockstep and self._imu:
            self._try_lockstep(min(self._imu))

    def _setpoint_ready(self, stamp_ns: int) -> bool:
        """Geometric law: the odometry and the reference a command's attitude setpoint needs are there."""
        return stamp_ns in self._odometry_q and self._references.covers(stamp_ns)

    def _apply_setpoint(self, stamp_ns: int) -> None:
        from omni_allocator.rate import AttitudeSetpoint

        q_est = self._odometry_q.get(stamp_ns)
        ref = self._references.sample(stamp_ns) if self._references is not None else None
        if q_est is None or ref is None:
            return
        self.onboard.set_attitude_setpoint(AttitudeSetpoint(stamp_ns * 1e-9, ref.quaternion, ref.angular_velocity_rad_s,
                                                            ref.angular_acceleration_rad_s2, q_est))

    def _on_command(self, msg, kind: str) -> None:
        name = "cmd/thrust" if kind == "thrust" else "cmd/angular_velocity"
        if not self.inputs.frame_ok(msg, name, self.guard.check_frames):
            return
        decoded = convert.vector3_from_msg(msg)
        if decoded is None:
            self.inputs.reject(name, "non-finite")
        value = None if decoded is None else decoded[1]
        stamp = convert.time_ns(msg.header.stamp)
        if self.lockstep:
            if not self._clock_ok(name, stamp):
                return
            why = self._pairer.add("thrust" if kind == "thrust" else "omega", stamp, value)
            if why is not None:
                self.inputs.reject(name, why)
            for dropped in self._pairer.take_dropped():
                stream, _, reason = dropped.partition(": ")
                self.inputs.reject(stream, reason)
            self._retry()
            return
        if value is None or not self._in_order(name, stamp, value):
            return
        now = getattr(self, "_latest_imu_ns", self._now_ns()) * 1e-9
        with self._lock:
            # Acts at its stamp: state/odometry and the commands answering it are stamped with the time
            # the command acts (capture + the observer's prediction horizon, which is command_delay_s in
            # sim), as in lockstep; one that arrives later than that (a slow offboard chain) acts at once.
            t_apply = max(now, stamp * 1e-9)
            if kind == "thrust":
                self.deadline.command(now - stamp * 1e-9, now)  # its age: on time or late (deadline_hook)
            self._realtime_queue.append((t_apply, kind, value, stamp))

    # -- lockstep ------------------------------------------------------------------------------------
    def _commands_due(self, t_ns: int) -> int:
        """How many offboard commands act by t (the i-th acts from i * period + command_delay_s)."""
        delay_ns = int(round(self.settings.command_delay_s * 1e9))
        period_ns = int(round(topics.OFFBOARD_PERIOD_S * 1e9))
        if t_ns < delay_ns:
            return 0
        return (t_ns - delay_ns) // period_ns + 1

    def _try_lockstep(self, stamp: int) -> None:
        paired = self._pairer.paired
        while True:
            if self._last_tick_ns is not None and stamp <= self._last_tick_ns:
                self._imu.pop(stamp, None)
                self._rotor.pop(stamp, None)
                if stamp == self._last_tick_ns and self._last_msgs:
                    for publisher, m in self._last_msgs:  # the plant republished a stalled step
                        publisher.publish(m)
                return
            if stamp not in self._imu or stamp not in self._rotor:
                return
            due = self._commands_due(stamp)
            if len(paired) < due:
                return
            if self._references is not None and any(
                    not self._setpoint_ready(paired[i][0]) for i in range(self._applied, due)):
                return
            period_ns = int(round(topics.OFFBOARD_PERIOD_S * 1e9))
            delay_ns = int(round(self.settings.command_delay_s * 1e9))
            while self._applied < due:
                i = self._applied
                command_stamp, f, w = paired[i]
                if f is not None:
                    self.onboard.set_command((i * period_ns + delay_ns) * 1e-9, f, w)
                    if self._references is not None:
                        self._apply_setpoint(command_stamp)
                self._applied += 1
            omega, speeds = self._imu.pop(stamp), self._rotor.pop(stamp)
            self._tick(stamp, omega, speeds)
            if stamp % int(1e9 / topics.STATUS_RATE_HZ) == 0:
                self._publish_status(stamp)
            if not self._imu:
                return
            stamp = min(self._imu)

    # -- realtime --------------------------------------------------------------------------------------
    def _realtime_loop(self) -> None:
        """Ticks every 1/rate_hz s of monotonic time; a tick started over half a period late is a
        missed deadline, and after a stall of more than 10 periods the schedule restarts from now."""
        next_t = time.perf_counter()
        while not self._stop.is_set() and self.context.ok():
            period = 1.0 / self.onboard.params.rate_hz
            now = time.perf_counter()
            if now < next_t:
                time.sleep(next_t - now)
                continue
            late = now - next_t
            if late > 0.5 * period:
                self.missed_deadlines += 1
            if late > 10 * period:
                self.missed_deadlines += int(late / period) - 1
                next_t = now
            if self._last_wall is not None:
                self._periods.append(now - self._last_wall)
            self._last_wall = now
            previous_tick_ns = self._last_tick_ns
            with self._lock:
                try:
                    self._on_timer()
                except Exception as error:  # noqa: BLE001 -- the loop must not die; say why and go on
                    if not self.context.ok() or self._stop.is_set():
                        return  # shutting down (SIGINT): publishing fails from here on
                    self.get_logger().error(f"rate loop tick failed: {error}", throttle_duration_sec=1.0)
            if previous_tick_ns is not None and late <= 0.5 * period:
                self.deadline.tick(now)  # deadline_hook: a tick on time, from the first with inputs
            next_t += period

    def _on_timer(self) -> None:
        period = 1.0 / self.onboard.params.rate_hz
        if self._latest_imu is None or self._latest_rotor is None:
            return
        # Onboard time: the stamp of the newest gyro sample (the 100 Hz /clock is too coarse to stamp
        # 500 Hz outputs).  No new sample since the last tick (the simulation runs slower than
        # real time): nothing new to answer, the tick is skipped.  New is by arrival, not by stamp:
        # a stream that was followed again after an outlier stamp ticks at once.
        now = self._latest_imu_ns
        if self._imu_seq == self._ticked_seq:
            self.skipped_ticks += 1
            return
        self._ticked_seq = self._imu_seq
        if self._last_tick_ns is not None and now <= self._last_tick_ns:
            # The stream was followed back from an outlier stamp (at most input.max_sensor_lead_s
            # ahead): the onboard time never goes back (the allocator's hysteresis runs on it), it
            # waits at the outlier's time, 1 ns a tick, until the gyro stamps pass it.
            now = self._last_tick_ns + 1
        if self.deadline.hold:  # DEGRADED: the safe command, not the offboard ones (deadline_hook)
            self._realtime_queue.clear()
            hold = getattr(self, "_rt_thrust", None)  # as OnboardRateLoop's safe hold: last thrust, zero body rate
            self.onboard.set_command(now * 1e-9, hold if hold is not None else
                                     np.array([0.0, 0.0, self.vehicle.hover_thrust_N]), np.zeros(3))
        if self._realtime_queue:
            due = [c for c in self._realtime_queue if c[0] <= now * 1e-9 + 1e-9]
            self._realtime_queue = [c for c in self._realtime_queue if c[0] > now * 1e-9 + 1e-9]
            for t_apply, kind, value, stamp in due:
                self._rt_times[kind] = t_apply
                if kind == "thrust":
                    self._rt_thrust = value
                else:
                    self._rt_omega = value
                thrust = getattr(self, "_rt_thrust", None)
                if thrust is not None:
                    # Each input keeps its own staleness clock: the command is as old as its older
                    # part, so a controller that stops holds safe even while the other one talks.
                    t_thrust = self._rt_times["thrust"]
                    t_omega = self._rt_times.get("omega", t_thrust)
                    older = "cmd/thrust" if t_thrust <= t_omega else "cmd/angular_velocity"
                    self.onboard.set_command(min(t_thrust, t_omega), thrust, getattr(self, "_rt_omega", None),
                                             stale_reason=f"{older} stale: none for longer than command_timeout_s "
                                                          f"({self.onboard.params.command_timeout_s:g} s)")
                    if kind == "thrust" and self._references is not None:
                        self._apply_setpoint(stamp)
        self._tick(now, self._latest_imu, self._latest_rotor)
        if self._last_compute > period:
            self.missed_deadlines += 1

    # -- the tick --------------------------------------------------------------------------------------
    def _tick(self, t_ns: int, omega, speeds) -> None:
        t = t_ns * 1e-9
        self._apply_pending()
        if not self._initialised:
            # Hover until the first offboard command (the runner starts the same way).
            self._initialised = True
            self.onboard.set_command(t, np.array([0.0, 0.0, self.vehicle.hover_thrust_N]), np.zeros(3))
            if speeds is not None:
                # The rotors are already spinning (the plant starts at hover, a vehicle may be idling):
                # eq. 70's short-term objective starts from the thrusts they produce, as the runner's
                # prime() with its initial allocation, not from zero.
                w = np.asarray(speeds, dtype=float)
                self.onboard.prime(self.vehicle.rotor.thrust_coefficient * w * np.abs(w))
        # A dropped gyro sample: the last good rate for a few ticks, then safe hold (no rate feedback).
        omega, gyro_lost = self._gyro.sample(omega)
        if gyro_lost != self.onboard._hold_reason:
            self.onboard.hold(gyro_lost)
        if omega is None:
            omega = np.zeros(3)
        if speeds is None:
            speeds = np.zeros(self._n)
        dt = 1.0 / self.onboard.params.rate_hz
        if not self.lockstep and self._last_tick_ns is not None:  # realtime: the elapsed time, bounded
            dt = min(max((t_ns - self._last_tick_ns) * 1e-9, 0.5 * dt), 5.0 * dt)
        start = time.perf_counter()
        try:
            result = self.onboard.step(t, omega, speeds, dt)
        except ValueError as error:
            self.inputs.reject(f"tick at {t:.3f} s ({error})")
            result = self.onboard.last_result
        compute = time.perf_counter() - start
        self._last_compute = compute
        self._computes.append(compute)
        self._last_tick_ns = t_ns
        if self.onboard.status.safe_hold != self._safe_hold_reported:
            self._safe_hold_reported = self.onboard.status.safe_hold
            if self._safe_hold_reported:
                self.get_logger().warning(f"SAFE HOLD at t = {t:.3f} s: {self.onboard.status.reason}")
            else:
                self.get_logger().info(f"safe hold left at t = {t:.3f} s: offboard commands are back")
            self._publish_status(t_ns)  # the transition itself, stamped with its tick
        if self.onboard.status.fault_rotor and not self._fault_reported:
            # The detection itself, stamped with its tick: the trajectory node turns to the fault attitude
            # on it (a fixed time after fault_detected_s), so it must not wait for the next 10 Hz status.
            self._publish_status(t_ns)
        if result is None or not np.all(np.isfinite(result.rotor_speed)):
            self.inputs.reject(f"non-finite allocation at {t:.3f} s; holding the last rotor command")
            result = self._last_good_result
            if result is None:
                return
        else:
            self._last_good_result = result
        msgs = ((self.pub_rotor, convert.rotor_command_msg(t, result)),
                (self.pub_wrench, convert.wrench_msg(t, result.wrench)))
        start = time.perf_counter()
        for publisher, m in msgs:
            publisher.publish(m)
        self._publish_times.append(time.perf_counter() - start)
        self._last_msgs = msgs

    def _publish_status(self, t_ns: int, stale_sensors: str = "") -> None:
        from omni_msgs.msg import RateLoopStatus

        s = self.onboard.status
        msg = RateLoopStatus()
        msg.header.stamp = convert.to_time(t_ns, is_ns=True)
        msg.ticks = int(s.ticks)
        msg.missed_deadlines = int(self.missed_deadlines)
        msg.rejected_inputs = int(s.rejected_inputs)
        msg.safe_hold = bool(s.safe_hold) or bool(stale_sensors)
        # A dropped rotor: in the fault fields, and named in the reason while nothing holds.
        msg.reason = str(stale_sensors or s.reason or self.onboard.fault_message)
        msg.fault_rotor = int(s.fault_rotor)
        msg.fault_kind = str(s.fault_kind)
        msg.fault_source = str(s.fault_source)
        msg.fault_detected_s = float(s.fault_detected_s)
        if self.onboard.fault_message and not self._fault_reported:
            self._fault_reported = True
            self.get_logger().warning(self.onboard.fault_message)
            self.inputs.diagnostics.publish()   # the rotor faults status at once, not at the next second
        msg.compute_time_s = float(self._last_compute)
        self.deadline.fill(msg)
        self.pub_status.publish(msg)

    def after_start_up(self) -> None:
        self.deadline.after_start_up()

    def _publish_status_now(self) -> None:
        self.deadline.check()
        if self._last_tick_ns is None:
            return
        # Realtime: a sensor stream that stopped stops the ticks too; the status says which.
        stale = self._steady_watchdog.reason(time.monotonic())
        self._publish_status(self._last_tick_ns, stale)

    def close(self) -> None:
        stop = getattr(self, "_stop", None)
        if stop is not None:
            stop.set()
            self._thread.join(timeout=1.0)
        path = self.settings.stats_file
        if path:
            with open(path, "w") as f:
                json.dump({"periods_s": self._periods, "compute_s": self._computes, "publish_s": self._publish_times,
                           "missed_deadlines": self.missed_deadlines, "ticks": self.onboard.status.ticks,
                       "skipped_ticks": self.skipped_ticks,
                           "rejected_inputs": self.onboard.status.rejected_inputs,
                           "rejected_by_reason": dict(self.inputs.counter.by_reason)}, f)


def main(args: list[str] | None = None) -> int:
    return run_node(RateLoopNode, "rate_loop", args)


if __name__ == "__main__":
    raise SystemExit(main())
