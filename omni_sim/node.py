"""The plant node: the simulated vehicle, its motors and the mocap system; the graph's clock.

A thin wrapper of :class:`omni_sim.plant.Plant` and the sensors of :mod:`omni_sim.sensors`.
Every plant step is 1 ms (``topics.PLANT_STEP_S``).  At step ``k`` (sim time ``t_k``) the node
publishes ``/clock`` = t_k (every ``1000 / clock_rate_hz`` steps, 10 by default: every node with
use_sim_time wakes up for each clock message, and the computations run on message stamps, not
on the clock), then the outputs due at t_k: ``imu`` and ``rotor/state`` every
second step (500 Hz), ``mocap/pose`` when the mocap sensor delivers a sample (stamp = capture
time), ``sim/ground_truth`` every fifth step (200 Hz).  It then advances to t_{k+1} with the
last rotor speed command.

Time modes (parameter ``time_mode``):

* ``lockstep``: at every rate-loop step (k even) the plant does not advance until the
  ``rotor/command`` stamped t_k has arrived -- the rate loop's answer to ``imu`` at t_k.  No
  step depends on wall-clock timing, so two runs publish identical data.  The pose captured at
  t = 0 is delivered at t = 0 (the mocap system was running before the simulation started),
  so the offboard chain produces a command for every offboard tick from the first one.  If the
  awaited command does not come within a second of wall time the node republishes the step's
  outputs (subscribers drop duplicates by stamp) and says what it waits for.
* ``realtime``: a thread steps the plant against the monotonic clock (times
  ``realtime_factor``), with whatever rotor command arrived last.

In both modes the first step waits until every node of the graph (and ``wait_for_nodes``)
subscribes where it must (topics.LOCKSTEP_SUBSCRIBERS), plus ``start_settle_s``.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from omni_ros import convert, tf, topics
from omni_ros.node_main import run_node
from omni_ros.ros_params import NodeParameters
from omni_model.params import ParameterError, spec, validate
from omni_ros.deadline import RealtimeParams, apply_realtime
from omni_model.rotation import quat_to_matrix
from omni_model.faults import RotorFault, parse_fault
from omni_sim.plant import Plant, PlantParams
from omni_sim.sensors import Gyro, GyroParams, MocapParams, MocapSensor


@dataclass(frozen=True)
class PlantNodeParams:
    """How the plant node runs (the physics is in PlantParams)."""

    end_time_s: float = spec("stop advancing at this simulation time; 0 runs for ever (raising it later "
                             "resumes the run)", "s", 0.0, 1e6, default=0.0)
    realtime_factor: float = spec("simulation speed against wall time in realtime mode", "", 0.01, 100.0,
                                  default=1.0)
    max_catch_up_s: float = spec(
        "realtime: the most simulated time the plant integrates at once after falling behind the wall clock; "
        "beyond, the rest is dropped (the simulation stalled, not the vehicle: integrating a 2 s SIGSTOP of "
        "the plant in one burst flew the vehicle 2 s open loop on commands the rate loop never saw the "
        "states for)", "s", 0.001, 10.0, default=0.1)
    seed: int = spec("seed of the sensor noise generators", "", 0, 2**31 - 1, default=0)
    wait_for_nodes: str = spec("comma-separated names of further nodes (recorder, monitor) that must "
                               "be up (in this namespace or the root one) before the run starts", default="")
    start_settle_s: float = spec("wall time to wait after the graph is connected before the first "
                                 "step (endpoint discovery settles; late samples would be missed by recorders)",
                                 "s", 0.0, 10.0, default=0.5)
    clock_rate_hz: float = spec("rate of /clock messages (a divisor of the 1 kHz step rate); every node with "
                                "use_sim_time wakes up for each one; the graph's computations run on stamps, so 100 Hz is plenty", "Hz", 1.0, 1000.0, default=100.0)
    stall_report_s: float = spec("lockstep: wall time without progress before the node says what it waits "
                                 "for and republishes the step's outputs", "s", 0.1, 60.0, default=1.0)
    faults: str = spec("rotor faults in the plant, comma-separated rotor:N:KIND[=VALUE]@T (KIND: stop, "
                       "stuck=F_N, efficiency=X, no-reverse; T in s of simulated time; omni_model.faults); "
                       "settable at runtime (omni fault); '' none", default="")

    def __post_init__(self) -> None:
        validate(self, "plant node: ")
        try:
            self.fault_records()
        except ValueError as error:
            raise ParameterError(f"faults = {self.faults!r}: {error}") from None

    def fault_records(self) -> tuple[RotorFault, ...]:
        """The faults of ``faults``, parsed (ValueError naming a bad one)."""
        return tuple(parse_fault(text) for text in self.faults.split(",") if text.strip())


def parameter_layout() -> tuple[list[tuple[str, type]], list[str]]:
    """(prefix, dataclass) groups and choice parameters this node declares (for the typo check)."""
    return ([("plant.", PlantParams), ("mocap.", MocapParams), ("gyro.", GyroParams), ("", PlantNodeParams),
             ("realtime.", RealtimeParams)], ["time_mode", "scenario"])


def hover_rotor_speeds(vehicle, quaternion: np.ndarray, thrust_efficacy: float = 1.0) -> np.ndarray:
    """Rotor speeds that hold the vehicle at rest in ``quaternion`` (the allocator's hover solution).

    ``thrust_efficacy``: the plant's true/modelled thrust (§VI-B, 0.858 in profile paper): the
    rotors spin up to deliver the hover force the plant actually produces, as the runner starts
    (its compensated allocation), instead of starting 14 % short of it.
    """
    from omni_allocator.allocation import ControlAllocator

    if not (math.isfinite(thrust_efficacy) and thrust_efficacy > 0.0):
        raise ValueError(f"thrust_efficacy = {thrust_efficacy!r}; allowed: finite > 0")
    force_body = quat_to_matrix(quaternion).T @ (-vehicle.mass_kg * vehicle.gravity_world) / thrust_efficacy
    wrench = np.concatenate([force_body, np.zeros(3)])
    allocator = ControlAllocator(vehicle)
    return np.asarray(allocator.allocate(wrench, np.zeros(vehicle.rotor_count), 0.0).rotor_speed, dtype=float)


class PlantNode(Node):
    def __init__(self) -> None:
        super().__init__("plant")
        from omni_position_ctrl.trajectory import SCENARIOS, make_scenario

        self.parameters = NodeParameters(self)
        self.vehicle = self.parameters.declare_vehicle()
        plant_params = self.parameters.declare("plant", PlantParams, "plant.", on_change=self._on_plant_params)
        mocap_params = self.parameters.declare("mocap", MocapParams, "mocap.", read_only=True)
        gyro_params = self.parameters.declare("gyro", GyroParams, "gyro.", read_only=True)
        self.node_params = self.parameters.declare("node", PlantNodeParams, on_change=self._on_node_params)
        self.time_mode = self.parameters.declare_choice(
            "time_mode", "lockstep", topics.TIME_MODES, "lockstep: wait for the rate loop each step; "
            "realtime: free-running against wall time", read_only=True)
        scenario = self.parameters.declare_choice(
            "scenario", "hover", tuple(SCENARIOS), "scenario whose start state the plant starts in",
            read_only=True)
        # SCHED_FIFO below the rate loop's (omni_allocator.deadline_hook): the plant catches up after a late
        # wake-up (it integrates the elapsed time), a late rate-loop tick stays late.
        self.realtime = self.parameters.declare("realtime", RealtimeParams, "realtime.", read_only=True,
                                                defaults={"priority": 55})
        self.parameters.check_unknown_overrides()
        self.lockstep = self.time_mode == "lockstep"
        self.realtime_substeps = 0  # realtime: plant steps integrated while catching up with the wall clock
        self.realtime_dropped_s = 0.0  # realtime: simulated time dropped beyond max_catch_up_s (a stalled plant)

        self.plant = Plant(self.vehicle, plant_params, self._checked_faults(self.node_params))
        rng = np.random.default_rng(self.node_params.seed)
        self.mocap = MocapSensor.from_params(mocap_params, np.random.default_rng(rng.integers(2**31)))
        self.gyro = Gyro.from_params(gyro_params, np.random.default_rng(rng.integers(2**31)))
        start = make_scenario(scenario).start_state()
        self.state = self.plant.make_state(start.position_m, start.quaternion, start.velocity_m_s,
                                           start.angular_velocity_rad_s,
                                           hover_rotor_speeds(self.vehicle, start.quaternion,
                                                              plant_params.thrust_efficacy))
        self.command = np.array(self.state.rotor_speed_rad_s, dtype=float)
        self.step_index = 0
        self.rejected = 0
        self._last_gyro = np.array(self.state.angular_velocity_rad_s)
        self._awaiting: int | None = None  # lockstep: stamp (ns) of the rotor command we wait for
        self._pending: dict[int, np.ndarray] = {}
        self._step_msgs: list[tuple[object, object]] = []
        self._last_progress = time.monotonic()
        self._finished = False
        self._first_pose_sent = False
        self._connected_at: float | None = None

        lock = self.lockstep
        self.pub_clock = self.create_publisher(Clock, "/clock", topics.qos("/clock", lock))
        self.pub_pose = self._publisher("mocap/pose")
        self.pub_imu = self._publisher("imu")
        self.pub_rotor = self._publisher("rotor/state")
        self.pub_truth = self._publisher("sim/ground_truth")
        # The ground truth as a frame of its own (world -> base_link_truth) and the rotors' static frames.
        from builtin_interfaces.msg import Time

        self._tf = tf.TfBroadcaster(self)
        self._truth_frame = tf.truth_frame(self.get_namespace())
        self._tf.send_static(tf.rotor_transforms(Time(), self.vehicle.geometry.positions_m, self.vehicle.geometry.normals,
                                                 self.get_namespace()))
        self.create_subscription(topics.msg_class(topics.topic("rotor/command").msg_type), "rotor/command",
                                 self._on_command, topics.qos("rotor/command", lock))
        from omni_msgs.srv import InjectFault

        self.create_service(InjectFault, f"~/{topics.INJECT_FAULT_SERVICE}", self._on_inject_fault)
        self._wall_start = time.monotonic()
        self._report_timer = self.create_timer(5.0, self._report)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if self.lockstep:
            self._stall_timer = self.create_timer(0.25, self._check_stall)
        # Both modes start once the whole graph listens: before that nobody would fly the vehicle.
        self._start_timer = self.create_timer(0.05, self._start_when_ready)
        self.get_logger().info(
            f"plant up: {self.vehicle.name}, {self.vehicle.rotor_count} rotors, scenario {scenario}, "
            f"{self.time_mode}, rotor model {plant_params.rotor_model}")

    def _publisher(self, name: str):
        spec = topics.topic(name)
        return self.create_publisher(topics.msg_class(spec.msg_type), name, topics.qos(name, self.lockstep))

    # -- parameters ------------------------------------------------------------------
    def _checked_faults(self, params: PlantNodeParams) -> tuple[RotorFault, ...]:
        """The node's faults, or none with the reason logged when one names a rotor the vehicle lacks."""
        faults = params.fault_records()
        for fault in faults:
            try:
                fault.check_rotor_count(self.vehicle.rotor_count)
            except ValueError as error:
                self.get_logger().error(f"faults = {params.faults!r} ignored: {error}")
                return ()
        return faults

    def _on_inject_fault(self, request, response):
        """``inject_fault`` (omni_msgs/srv/InjectFault): one fault added to ``faults``, or "clear".  Refused with
        the reason (the spec, or a rotor the vehicle lacks) before the parameter is touched; the parameter
        set runs the same checks as ``ros2 param set`` does."""
        spec = request.spec.strip()
        response.accepted = False
        if spec == "clear":
            specs = ""
        else:
            try:
                fault = parse_fault(spec)
                fault.check_rotor_count(self.vehicle.rotor_count)
            except ValueError as error:
                response.message = f"spec {spec!r} refused: {error}"
                response.faults = self.node_params.faults
                return response
            specs = ",".join(x for x in (self.node_params.faults, fault.spec_text()) if x)
        result = self.set_parameters([Parameter("faults", value=specs)])[0]
        response.accepted = bool(result.successful)
        response.message = (f"faults = {specs!r} from t = {self.t_s:.3f} s" if result.successful
                            else f"faults = {specs!r} refused: {result.reason}")
        response.faults = self.node_params.faults
        return response

    def _on_node_params(self, params: PlantNodeParams) -> None:
        if params.faults != self.node_params.faults:
            faults = self._checked_faults(params)
            self.plant = Plant(self.vehicle, self.plant.params, faults)
            self.get_logger().info(f"rotor faults: {', '.join(f.spec_text() for f in faults) or 'none'} "
                                   f"(at t = {self.t_s:.3f} s)")
        self.node_params = params
        if self._finished and (params.end_time_s == 0.0 or params.end_time_s > self.t_s + 1e-9):
            # end_time_s raised after the plant stopped there: go on (a deterministic pause point,
            # e.g. for a parameter change at an exact simulation time).
            self._finished = False
            self.get_logger().info(f"resuming at t = {self.t_s:.3f} s (end_time_s = {params.end_time_s:g} s)")
            if self.lockstep and self._start_timer.is_canceled():
                self._advance_lockstep()

    def _on_plant_params(self, params: PlantParams) -> None:
        self.plant = Plant(self.vehicle, params, self.plant.faults)  # the state carries over; takes effect next step

    # -- time ----------------------------------------------------------------------------
    @property
    def t_ns(self) -> int:
        return self.step_index * 1_000_000

    @property
    def t_s(self) -> float:
        return self.step_index * topics.PLANT_STEP_S

    # -- outputs ---------------------------------------------------------------------------
    def _outputs(self) -> list[tuple[object, object]]:
        """The messages due at the current step (clock first)."""
        k, t = self.step_index, self.t_s
        s = self.state
        out: list[tuple[object, object]] = []
        clock_every = max(1, int(round(topics.PLANT_RATE_HZ / self.node_params.clock_rate_hz)))
        if k % clock_every == 0:
            clock = Clock()
            clock.clock = convert.to_time(self.t_ns, is_ns=True)
            out.append((self.pub_clock, clock))
        reading = self.gyro.poll(t, s.angular_velocity_rad_s)
        if reading is not None:
            self._last_gyro = reading
        if k % 2 == 0:
            out.append((self.pub_imu, convert.imu_msg(t, self._last_gyro)))
            out.append((self.pub_rotor, convert.rotor_state_msg(
                t, s.rotor_speed_rad_s, self.plant.rotor_thrust(s), s.rotor_open_loop)))
        samples = self.mocap.poll(t, s.position_m, s.quaternion)
        if not self._first_pose_sent:
            self._first_pose_sent = True
            if not any(abs(x.capture_time_s - t) < 1e-9 for x in samples):
                samples.insert(0, self.mocap.measure(t, s.position_m, s.quaternion))
        for sample in samples:
            out.append((self.pub_pose, convert.pose_msg(sample.capture_time_s, sample.position_m,
                                                        sample.quaternion)))
        if k % 5 == 0:
            out.append((self.pub_truth, convert.odometry_msg(t, s.rigid_body())))
        if k % int(round(topics.PLANT_RATE_HZ / topics.TF_RATE_HZ)) == 0:
            truth = tf.transform(convert.to_time(t), topics.WORLD_FRAME, self._truth_frame, s.position_m, s.quaternion)
            out.append((self._tf.publisher, self._tf.message([truth])))
        return out

    def _publish_step(self) -> None:
        self._step_msgs = self._outputs()
        for publisher, msg in self._step_msgs:
            publisher.publish(msg)

    def _advance_one(self) -> None:
        self.state = self.plant.step(self.state, self.command, topics.PLANT_STEP_S)
        self.step_index += 1

    def _at_end(self) -> bool:
        end = self.node_params.end_time_s
        if end > 0.0 and self.t_s >= end - 1e-9:
            if not self._finished:
                self._finished = True
                # The last clock, whatever clock_rate_hz: watchers wait for the end time.
                clock = Clock()
                clock.clock = convert.to_time(self.t_ns, is_ns=True)
                self.pub_clock.publish(clock)
                wall = time.monotonic() - self._wall_start
                self.get_logger().info(f"end_time_s reached at t = {self.t_s:.3f} s ({wall:.1f} s wall)")
            return True
        return False

    # -- lockstep -----------------------------------------------------------------------------
    def _start_when_ready(self) -> None:
        missing = topics.missing_subscribers(self, self.get_namespace())
        wanted = [n.strip() for n in self.node_params.wait_for_nodes.split(",") if n.strip()]
        if wanted:
            ns = self.get_namespace().rstrip("/")
            # In this namespace or the root one (a recorder is often started without one).
            present = {name for name, namespace in self.get_node_names_and_namespaces()
                       if namespace.rstrip("/") in (ns, "")}
            missing += [f"node {n}" for n in wanted if n not in present]
            # A node being visible is not its readers being there: wait until each also reads the clock.
            clock_readers = {info.node_name for info in self.get_subscriptions_info_by_topic(self.pub_clock.topic_name)}
            missing += [f"{self.pub_clock.topic_name} <- {n}" for n in wanted if n in present and n not in clock_readers]
        if not missing and self._connected_at is None:
            self._connected_at = time.monotonic()
        if missing or time.monotonic() - self._connected_at < self.node_params.start_settle_s:
            if missing:
                self._connected_at = None
            if missing and time.monotonic() - self._last_progress > 5.0:
                self._last_progress = time.monotonic()
                self.get_logger().info(f"lockstep: waiting for the graph: {', '.join(missing)}")
            return
        self._start_timer.cancel()
        self._wall_start = time.monotonic()
        if not self.lockstep:
            self._thread = threading.Thread(target=self._realtime_loop, name="plant-realtime", daemon=True)
            self._thread.start()
            self.get_logger().info("realtime started: the whole graph is connected")
            return
        self._publish_step()
        self._awaiting = self.t_ns
        self._last_progress = time.monotonic()
        self.get_logger().info("lockstep started: the whole graph is connected")

    def _on_command(self, msg) -> None:
        decoded = convert.rotor_speeds_from_command(msg, self.vehicle.rotor_count)
        if decoded is None:
            self.rejected += 1
            self.get_logger().warning(
                f"rotor/command dropped (non-finite or {len(msg.speed_cmd_rad_s)} entries; "
                f"{self.rejected} so far)", throttle_duration_sec=1.0)
            return
        if not self.lockstep:
            self.command = decoded[1]
            return
        stamp = convert.time_ns(msg.header.stamp)
        if stamp < self.t_ns:
            return  # a duplicate answer to a republished step
        self._pending[stamp] = decoded[1]
        self._advance_lockstep()

    def _advance_lockstep(self) -> None:
        """Step while the command each step needs is there (event driven: never blocks)."""
        while True:
            if self._awaiting is not None:
                if self._awaiting not in self._pending:
                    return
                self.command = self._pending.pop(self._awaiting)
                self._awaiting = None
                self._last_progress = time.monotonic()
            if self._at_end():
                return
            self._advance_one()
            self._publish_step()
            if self.step_index % 2 == 0:
                self._awaiting = self.t_ns

    def _check_stall(self) -> None:
        if self._awaiting is None or self._finished:
            return
        idle = time.monotonic() - self._last_progress
        if idle >= self.node_params.stall_report_s:
            self.get_logger().warning(
                f"lockstep: waiting {idle:.1f} s for rotor/command stamped {self._awaiting * 1e-9:.3f} s; "
                "republishing the step's outputs")
            for publisher, msg in self._step_msgs:
                publisher.publish(msg)
            self._last_progress = time.monotonic()

    # -- realtime -------------------------------------------------------------------------------
    def _realtime_loop(self) -> None:
        """Simulated time = wall time x realtime_factor, always: the plant integrates the true elapsed
        time in 1 ms steps.  After a late wake-up (a loaded machine) it integrates every step it owes
        (sim time never slows down: a late rate loop is a late controller, as on a vehicle), publishing
        each mocap sample and ground-truth state on the way but the sampled streams (``/clock``,
        ``imu``, ``rotor/state``) once, at the newest step: an older gyro sample is worth nothing to a
        loop that ticks on the newest."""
        dt = topics.PLANT_STEP_S
        self._wall_start = time.monotonic()
        base_wall, base_step, factor = time.perf_counter(), self.step_index, self.node_params.realtime_factor
        self._publish_step()
        sampled = (self.pub_clock, self.pub_imu, self.pub_rotor)
        last_idle_clock = -math.inf
        while not self._stop.is_set() and self.context.ok():
            if self.node_params.realtime_factor != factor:  # a new factor applies from now on
                base_wall, base_step, factor = time.perf_counter(), self.step_index, self.node_params.realtime_factor
            due = base_step + int((time.perf_counter() - base_wall) * factor / dt)
            behind = due - self.step_index
            most = max(1, int(round(self.node_params.max_catch_up_s / dt)))
            if behind > most:
                # The simulation itself stalled (SIGSTOP, a starved process): go on from now, counted.
                self.realtime_dropped_s += (behind - most) * dt
                self.get_logger().warning(
                    f"realtime: the plant fell {behind * dt:.3f} s behind the wall clock at t = {self.t_s:.3f} s; "
                    f"integrating max_catch_up_s = {most * dt:g} s of it and going on from now "
                    f"({self.realtime_dropped_s:.3f} s dropped so far)", throttle_duration_sec=1.0)
                base_wall = time.perf_counter()
                base_step = self.step_index + most
                behind = most
            try:
                newest: dict = {}
                for _ in range(max(0, behind)):
                    if self._at_end():
                        break
                    self._advance_one()
                    self._step_msgs = self._outputs()
                    for publisher, msg in self._step_msgs:
                        if publisher in sampled:
                            newest[publisher] = msg
                        else:
                            publisher.publish(msg)
                if behind > 1:
                    self.realtime_substeps += behind - 1
                for publisher in sampled:
                    if publisher in newest:
                        publisher.publish(newest[publisher])
            except Exception:  # noqa: BLE001 -- a publish after the context shut down (SIGINT) ends the loop
                if not self.context.ok() or self._stop.is_set():
                    return
                raise
            if self._finished:
                # At end_time_s: idle (never spin), and repeat the last clock every 0.2 s -- in realtime
                # /clock is best effort, and a watcher waiting for the end time must not miss it.
                # Simulated time stands still while paused: raised again, end_time_s resumes from the
                # wall time of the resume (rebased here on every idle pass), not by integrating the
                # pause in one burst of steps (a jump of the clock by the pause's length).
                if time.perf_counter() - last_idle_clock >= 0.2:
                    clock = Clock()
                    clock.clock = convert.to_time(self.t_ns, is_ns=True)
                    self.pub_clock.publish(clock)
                    last_idle_clock = time.perf_counter()
                self._stop.wait(0.005)
                base_wall, base_step = time.perf_counter(), self.step_index
                continue
            last_idle_clock = -math.inf
            next_wall = base_wall + (self.step_index - base_step + 1) * dt / factor
            delay = next_wall - time.perf_counter()
            if delay > 0:
                time.sleep(delay)

    def _report(self) -> None:
        wall = time.monotonic() - self._wall_start
        if wall > 0 and not self._finished:
            self.get_logger().info(f"t = {self.t_s:.2f} s, {self.t_s / wall:.2f}x real time")

    def after_start_up(self) -> None:
        """Once the process is up: real-time scheduling of its threads (realtime mode, where permitted)."""
        if not self.lockstep:
            note = apply_realtime(self.realtime, "plant")
            if note:
                self.get_logger().info(note)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)


def main(args: list[str] | None = None) -> int:
    return run_node(PlantNode, "plant", args)


if __name__ == "__main__":
    raise SystemExit(main())
