"""The trajectory node: the scenario's full-state reference on ``reference/setpoint`` at 50 Hz.

A thin wrapper of :func:`omni_position_ctrl.trajectory.make_scenario`.  Setpoints are sampled
on the 50 Hz grid of simulation time (stamps k * 20 ms, trajectory time = stamp - start_time_s,
held at the end) and published up to ``lookahead_s`` ahead of the clock: the controllers take
the reference at the time their command acts (the odometry stamp, 29-39 ms ahead), so the
stream must lead the clock.  The stamps do not depend on when the node runs, so the stream is
the same in every lockstep run.

What moves the stream on: in lockstep (with ``use_sim_time``), the arrival of each ``/clock``
message, through a subscription of its own, so the setpoints published are a function of the
clock messages received -- the same in the graph and in ``omni replay --rerun``, which feeds the
recorded clock.  A timer on simulation time is not: rclpy skips or merges its ticks when
``/clock`` jumps, and a re-run published the last setpoints or not depending on how its spins
fell.  In realtime (or on wall time) a timer of half the period does it.

Start of the trajectory (``start_mode``):

* ``clock`` (default): trajectory time = stamp - ``start_time_s``, an absolute time on the node's
  clock -- simulation seconds with ``use_sim_time``, or wall-clock epoch seconds (e.g.
  ``1.8e9``) without it;
* ``node_start``: trajectory time = stamp - (origin + ``start_time_s``), ``start_time_s`` relative to
  the origin, the node's clock when it first reads non-zero: the node's start on wall time (an
  external flight computer, ``omni launch --link mavlink --fc-url``: there is no ``/clock``), the
  first ``/clock`` message with simulation time.  Nothing is published before the origin is known.

After a rotor failure (``fault_attitude`` margin, the default): the first ``rate_loop/status`` that names a
failed rotor turns the reference's attitude to the one of most torque margin with the rotors left
(omni_model.fault_attitude, what ``omni sim`` flies).  The turn starts at the first setpoint stamp at
least ``lookahead_s`` + two periods after the status's ``fault_detected_s`` (the rate loop publishes the
status on the detection tick): a time the stream has not reached yet when the status arrives within two
periods, and one that depends on the detection only, so every lockstep run and ``omni replay --rerun``
turn at the same stamp.  A status that comes later turns the first setpoint not yet published (logged).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rclpy.node import Node

from omni_ros import convert, topics
from omni_ros.node_main import run_node
from omni_ros.ros_params import NodeParameters
from omni_model.fault_attitude import FAULT_ATTITUDE, fault_reference, fault_turn_index
from omni_model.params import spec, validate
from omni_position_ctrl.trajectory import SCENARIOS, make_scenario

START_MODES = ("clock", "node_start")


@dataclass(frozen=True)
class TrajectoryNodeParams:
    lookahead_s: float = spec("setpoints are published this far ahead of the clock (> the prediction horizon)",
                              "s", 0.02, 1.0, default=0.1)
    # Up to 4e9 s: wall-clock epoch seconds (until 2096) are valid absolute start times (start_mode clock).
    start_time_s: float = spec("time at which the trajectory starts (before it: its start): on the node's clock "
                               "(sim s, or epoch s on wall time) with start_mode clock, after the node's start "
                               "with start_mode node_start", "s", 0.0, 4e9, default=0.0)
    seed: int = spec("seed of random scenarios (hover-attitudes)", "", 0, 2**31 - 1, default=0)

    def __post_init__(self) -> None:
        validate(self, "trajectory.")


def parameter_layout() -> tuple[list[tuple[str, type]], list[str]]:
    return [("", TrajectoryNodeParams)], ["scenario", "time_mode", "start_mode", "fault_attitude"]


class TrajectoryNode(Node):
    def __init__(self) -> None:
        super().__init__("trajectory")
        self.parameters = NodeParameters(self)
        self.scenario_name = self.parameters.declare_choice("scenario", "hover", tuple(SCENARIOS),
                                                            "the scenario flown", read_only=True)
        self.time_mode = self.parameters.declare_choice("time_mode", "lockstep", topics.TIME_MODES,
                                                        "lockstep | realtime (only the QoS differs)",
                                                        read_only=True)
        self.start_mode = self.parameters.declare_choice(
            "start_mode", "clock", START_MODES,
            "clock: start_time_s is a time on the node's clock; node_start: start_time_s after the node's "
            "first non-zero clock reading (wall time: the node's start)", read_only=True)
        self.fault_attitude = self.parameters.declare_choice(
            "fault_attitude", "margin", FAULT_ATTITUDE,
            "after rate_loop/status names a failed rotor: margin (turn to the attitude of most torque margin "
            "with the rotors left) or keep (fly the scenario's attitude)", read_only=True)
        self.settings = self.parameters.declare("node", TrajectoryNodeParams,
                                                on_change=lambda p: setattr(self, "settings", p))
        vehicle = self.parameters.declare_vehicle()
        self.parameters.check_unknown_overrides()
        self.scenario = make_scenario(self.scenario_name, seed=self.settings.seed)
        # What is sampled: the scenario, or the scenario whose attitude turns once a rotor is reported failed
        # (omni_model.fault_attitude.fault_reference, the same choice as omni_harness.runner).
        self.trajectory = fault_reference(self.scenario, vehicle, self.fault_attitude) or self.scenario
        self._rotor_count = vehicle.rotor_count
        self._fault_engage_index: int | None = None   # the setpoint index the turn starts at
        self._fault_rotor = 0
        lock = self.time_mode == "lockstep"
        self.publisher = self.create_publisher(topics.msg_class(topics.topic("reference/setpoint").msg_type),
                                               "reference/setpoint", topics.qos("reference/setpoint", lock))
        if self.trajectory is not self.scenario:
            status = topics.topic("rate_loop/status")
            self.create_subscription(topics.msg_class(status.msg_type), status.name, self._on_status,
                                     topics.qos(status.name, lock))
        self._next_index = 0
        self._period_ns = int(round(topics.OFFBOARD_PERIOD_S * 1e9))
        self._origin_s: float | None = 0.0 if self.start_mode == "clock" else None
        self._publish_until(self.get_clock().now().nanoseconds)
        use_sim_time = bool(self.get_parameter("use_sim_time").value)
        if lock and use_sim_time:
            from rosgraph_msgs.msg import Clock

            # The lockstep QoS of /clock (transient local, topics.qos): a subscription that matches
            # the plant's clock late still gets the clocks before, so the stream never waits for a
            # clock that was published before it listened (the plant would wait for it for ever).
            self.create_subscription(Clock, "/clock", self._on_clock, topics.qos("/clock", True))
        else:
            self.create_timer(topics.OFFBOARD_PERIOD_S / 2, self._on_timer)  # ROS (simulation) time
        self.get_logger().info(f"trajectory up: {self.scenario_name}, {self.trajectory.duration_s:.1f} s, "
                               f"start_mode {self.start_mode}")

    def _on_timer(self) -> None:
        self._publish_until(self.get_clock().now().nanoseconds)

    def _on_clock(self, msg) -> None:
        self._publish_until(convert.time_ns(msg.clock))

    def _on_status(self, msg) -> None:
        """The first status naming a failed rotor fixes the setpoint the turn starts at (module docstring)."""
        if self._fault_rotor or msg.fault_rotor <= 0:
            return
        # A status that cannot be the rate loop's is refused, and the stream keeps the scenario's attitude:
        # the rotor must be one of the vehicle's, the detection a finite time no later than the status.
        stamp_s = convert.time_ns(msg.header.stamp) * 1e-9
        problem = ""
        if msg.fault_rotor > self._rotor_count:
            problem = f"fault_rotor = {msg.fault_rotor}; allowed range [1, {self._rotor_count}]"
        elif not (math.isfinite(msg.fault_detected_s) and 0.0 <= msg.fault_detected_s <= stamp_s + 1e-9):
            problem = (f"fault_detected_s = {msg.fault_detected_s!r} s; allowed range [0, {stamp_s:.3f}] s "
                       f"(the status's stamp)")
        if problem:
            self.get_logger().warning(f"rate_loop/status refused: {problem}", throttle_duration_sec=1.0)
            return
        self._fault_rotor = int(msg.fault_rotor)
        index = fault_turn_index(msg.fault_detected_s, self.settings.lookahead_s, self._period_ns)
        if index < self._next_index:
            self.get_logger().warning(
                f"rotor {self._fault_rotor} fault reported late (detected at {msg.fault_detected_s:.3f} s): the "
                f"turn starts at {self._next_index * self._period_ns * 1e-9:.3f} s instead of {index * self._period_ns * 1e-9:.3f} s")
            index = self._next_index
        self._fault_engage_index = index
        self.get_logger().info(f"rotor {self._fault_rotor} failed ({msg.fault_kind}, detected at "
                               f"{msg.fault_detected_s:.3f} s): turning to its fault attitude from "
                               f"{index * self._period_ns * 1e-9:.3f} s")

    def _publish_until(self, now_ns: int) -> None:
        if self._origin_s is None:
            if now_ns <= 0:
                return  # node_start on simulation time: no /clock yet
            self._origin_s = now_ns * 1e-9
            self.get_logger().info(f"trajectory starts {self.settings.start_time_s:g} s after t = "
                                   f"{self._origin_s:.3f} s (start_mode node_start)")
        horizon = now_ns + int(round(self.settings.lookahead_s * 1e9))
        start = self._origin_s + self.settings.start_time_s
        if horizon - self._next_index * self._period_ns > 10 * 1_000_000_000:
            # Far behind the clock (wall time without use_sim_time, or a jump): skip to now.
            self._next_index = now_ns // self._period_ns
        while self._next_index * self._period_ns <= horizon:
            stamp_s = self._next_index * self._period_ns * 1e-9
            t = min(max(stamp_s - start, 0.0), self.trajectory.duration_s)
            if self._next_index == self._fault_engage_index:
                engaged = self.trajectory.engage(t, self._fault_rotor)
                self.get_logger().info(f"fault attitude: {engaged['angle_rad']:.2f} rad turn in "
                                       f"{engaged['slew_s']:.2f} s, torque margin {engaged['margin_at_start_N_m']:.3f}"
                                       f" -> {engaged['margin_N_m']:.3f} N m")
                for verdict in getattr(self.trajectory, "verdicts", ()):   # hover-attitudes: what is not flown
                    if not verdict.accepted:
                        self.get_logger().warning(f"attitude {verdict.index} (due at {verdict.due_s:.1f} s) "
                                                  f"declined: {verdict.reason}")
            ref = self.trajectory.sample(t)
            self.publisher.publish(convert.full_state_msg(ref, stamp_s))
            self._next_index += 1


def main(args: list[str] | None = None) -> int:
    return run_node(TrajectoryNode, "trajectory", args)


if __name__ == "__main__":
    raise SystemExit(main())
