"""``fc_endpoint``: a process that plays the Pixhawk-class flight computer on a MAVLink link.

It embeds the :class:`omni_mavlink.endpoint.FlightComputer` protocol core, the onboard 500 Hz loop
(:class:`omni_allocator.rate.OnboardRateLoop` with the allocator) and -- with ``--sim plant`` (the
default) -- the simulated vehicle (:class:`omni_sim.plant.Plant` at 1 kHz) with its motion-capture
sensor.  Design choice: the endpoint owns the whole vehicle side (FC + physics), because on the real
system that side is one box behind the radio; the offboard graph only sees what a real vehicle
gives it: MAVLink on the link and, with ``--ros``, the motion-capture pose on ``mocap/pose`` (stamp =
capture time) plus ``sim/ground_truth`` for evaluation.  In link mode the graph runs on wall time.

``--sim none`` runs the protocol only (no physics: the state stays at rest) -- for link tests.

Before arming and after a failsafe landing the vehicle rests at its pose (a stand: not integrated),
with the rotors at the hover solution before the first arming.

Stdout: one JSON object per line -- ``{"event": ...}`` on mode changes, failsafes, refusals, and
``{"status": ...}`` twice per second (mode, armed, setpoint thrust, counters).  Exit code 2 with a
one-line error for bad input (URL, port, key file, vehicle file).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from typing import Any

import numpy as np

from omni_mavlink import dialect
from omni_mavlink.endpoint import EndpointParams, FlightComputer, specific_force_body
from omni_mavlink.frames import default_thrust_scale
from omni_mavlink.link import Link, LinkError, load_signing_key


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--url", default="udpin:127.0.0.1:14540",
                        help="link URL (udpin:HOST:PORT, udpout:HOST:PORT, serial:DEVICE[:BAUD])")
    parser.add_argument("--vehicle", default=None, help="vehicle params file (default params/vehicle.yaml)")
    parser.add_argument("--scenario", default="figure8",
                        help="start pose from this scenario's start state (omni_position_ctrl.trajectory)")
    parser.add_argument("--profile", default="paper", help="sim profile (omni_sim.runner.PROFILES)")
    parser.add_argument("--sim", choices=("plant", "none"), default="plant")
    parser.add_argument("--ros", action="store_true", help="publish mocap/pose and sim/ground_truth")
    parser.add_argument("--namespace", default="/omni")
    parser.add_argument("--signing-key", default=None, help="MAVLink 2 signing key file (both ends)")
    parser.add_argument("--system-id", type=int, default=1)
    parser.add_argument("--companion-system", type=int, default=1)
    parser.add_argument("--setpoint-timeout", type=float, default=0.5, help="s, offboard loss -> failsafe hold")
    parser.add_argument("--hold", type=float, default=2.0, help="s, failsafe hold before descending")
    parser.add_argument("--heartbeat-rate", type=float, default=1.0, help="Hz")
    parser.add_argument("--refuse-arm", default="", help="refuse arming with this reason (tests)")
    parser.add_argument("--duration", type=float, default=0.0, help="s, stop after this long (0 = run)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rate-factor", type=float, default=1.0,
                        help="vehicle (sim) seconds per wall second; < 1 slows the whole flight down on a busy "
                             "machine (scale the link emulator's latency by 1/factor to keep it in sim time)")


class _Sim:
    """Rate loop + allocator + plant + mocap sensor of the vehicle behind the FC."""

    def __init__(self, vehicle: Any, scenario: str, profile_name: str, seed: int) -> None:
        from omni_allocator.allocation import ControlAllocator
        from omni_allocator.rate import OnboardRateLoop, RateLoopParams
        from omni_model.rotation import quat_to_matrix
        from omni_position_ctrl.trajectory import make_scenario
        from omni_sim import runner
        from omni_sim.plant import Plant
        from omni_sim.sensors import Gyro, MocapSensor

        profile = runner.PROFILES[profile_name]
        trajectory = make_scenario(scenario, seed=seed)
        rng = np.random.default_rng(seed)
        self.vehicle = vehicle
        self.plant = Plant(vehicle, runner.plant_params_for(profile, trajectory, {}))
        self.allocator = ControlAllocator(vehicle, 0.95, 0.75, profile.thrust_efficacy, profile.torque_efficacy)
        self.loop = OnboardRateLoop(vehicle, self.allocator, None, "cascaded", None, RateLoopParams())
        self.mocap = MocapSensor(200.0, profile.mocap_position_noise_m, profile.mocap_attitude_noise_rad,
                                 profile.mocap_delay_s, rng)
        self.gyro = Gyro(500.0, profile.gyro_noise_rad_s, rng=rng)
        start = trajectory.start_state()
        f0 = vehicle.body.mass_kg * (quat_to_matrix(start.quaternion).T @ np.array([0, 0, vehicle.body.gravity_m_s2]))
        init = self.allocator.allocate(np.concatenate((f0, np.zeros(3))), np.zeros(vehicle.rotor_count), 0.0)
        self.allocator.reset()
        self.state = self.plant.make_state(start.position_m, start.quaternion, rotor_speed_rad_s=init.rotor_speed)
        self.loop.reset()
        self.loop._last_thrust = init.rotor_thrust.copy()
        self.rotor_cmd = init.rotor_speed.copy()
        self.prev = None
        self.accel = np.array([0.0, 0.0, vehicle.body.gravity_m_s2])

    def tick(self, t: float, fc_cmd: Any, armed: bool, dt: float) -> None:
        if fc_cmd.motors_on:
            self.loop.set_command(t, fc_cmd.thrust_body_N, fc_cmd.omega_cmd_rad_s)
            omega = self.gyro.measure(self.state.angular_velocity_rad_s)
            result = self.loop.step(t, omega, self.state.rotor_speed_rad_s, dt)
            self.rotor_cmd = result.rotor_speed
        else:
            self.rotor_cmd = np.zeros(self.vehicle.rotor_count)
        prev = self.state
        if armed:
            # Two 1 kHz plant steps per 500 Hz tick (the plant substeps at <= 1 ms internally).
            self.state = self.plant.step(self.state, self.rotor_cmd, dt)
        self.accel = specific_force_body(prev, self.state, dt, self.vehicle.body.gravity_m_s2)


class _Ros:
    """mocap/pose, sim/ground_truth and /clock publishers (rclpy imported only here).

    The endpoint is the graph's clock in link mode: ``/clock`` = seconds since the endpoint started,
    advancing in real time (one message per 500 Hz tick), so the offboard nodes keep use_sim_time and
    the trajectory's ``start_time_s`` means the same as in the topics graph.
    """

    def __init__(self, namespace: str) -> None:
        import rclpy
        from rclpy.node import Node

        from omni_bringup import convert, topics

        rclpy.init()
        self.rclpy = rclpy
        self.convert = convert
        self.node = Node("fc_endpoint", namespace=namespace)
        self.pose_pub = self.node.create_publisher(topics.msg_class(topics.topic("mocap/pose").msg_type),
                                                   "mocap/pose", topics.qos("mocap/pose", lockstep=False))
        self.truth_pub = self.node.create_publisher(topics.msg_class(topics.topic("sim/ground_truth").msg_type),
                                                    "sim/ground_truth", topics.qos("sim/ground_truth", lockstep=False))
        clock_cls = topics.msg_class(topics.topic("/clock").msg_type)
        self.clock_msg = clock_cls()
        self.clock_pub = self.node.create_publisher(clock_cls, "/clock", topics.qos("/clock", lockstep=False))
        self._truth_t = -1.0

    def clock(self, t_sim: float) -> None:
        self.clock_msg.clock = self.convert.to_time(t_sim)
        self.clock_pub.publish(self.clock_msg)

    def publish(self, samples: list, state: Any, t_sim: float) -> None:
        # Sample capture times are sim times (seconds since the endpoint started); ground truth at 100 Hz.
        for s in samples:
            self.pose_pub.publish(self.convert.pose_msg(s.capture_time_s, s.position_m, s.quaternion))
        if samples and t_sim - self._truth_t >= 0.0099:
            self._truth_t = t_sim
            self.truth_pub.publish(self.convert.odometry_msg(t_sim, state.rigid_body()))

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def _emit(kind: str, payload: dict) -> None:
    print(json.dumps({kind: payload}), flush=True)


def run(args: argparse.Namespace) -> int:
    from omni_model import default_vehicle_file, load_vehicle
    from omni_model.state import RigidBodyState

    try:
        vehicle = load_vehicle(args.vehicle or default_vehicle_file())
        key = load_signing_key(args.signing_key) if args.signing_key else None
        params = EndpointParams(thrust_scale_N=default_thrust_scale(vehicle), system_id=args.system_id,
                                companion_system=args.companion_system, setpoint_timeout_s=args.setpoint_timeout,
                                hold_s=args.hold, heartbeat_rate_hz=args.heartbeat_rate,
                                refuse_arm_reason=args.refuse_arm)
        link = Link(args.url, params.system_id, params.component_id, signing_key=key)
    except (LinkError, ValueError, OSError) as error:
        print(f"fc_endpoint: error: {error}", file=sys.stderr)
        return 2
    mod = dialect.load()
    t0 = time.monotonic()
    fc = FlightComputer(params, mod, vehicle.body.mass_kg, vehicle.body.gravity_m_s2, start_time_s=t0)
    sim = _Sim(vehicle, args.scenario, args.profile, args.seed) if args.sim == "plant" else None
    ros = _Ros(args.namespace) if args.ros else None
    rest = RigidBodyState(position_m=np.zeros(3))
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("now", True))
    signal.signal(signal.SIGINT, lambda *_: stop.__setitem__("now", True))
    print(f"fc_endpoint up: {link.url} (port {link.local_port}, sim {args.sim}{', ros' if ros else ''})", flush=True)
    _emit("event", {"t": 0.0, "text": f"flight computer on {link.url}" + (" (signed)" if key else ""),
                    "port": link.local_port})
    dt = 0.002
    next_tick = t0
    next_status = t0
    n_events = 0
    late_ticks = 0
    skipped_s = 0.0
    max_catch_up_s = 0.02
    max_ticks = int(max_catch_up_s / dt) + 1
    r = float(args.rate_factor)
    if not 0.05 <= r <= 1.0:
        print(f"fc_endpoint: error: --rate-factor {r} outside 0.05..1", file=sys.stderr)
        return 2

    def vehicle_time(wall: float) -> float:
        # The vehicle's clock (FC core, plant, mocap, /clock): wall time scaled by the rate factor.
        return t0 + r * (wall - t0)

    try:
        while not stop["now"]:
            now = vehicle_time(time.monotonic())
            if args.duration and (now - t0) / r > args.duration:
                break
            if now < next_tick:
                link.wait((next_tick - now) / r)
                now = vehicle_time(time.monotonic())
            for msg in link.receive():
                fc.handle(msg, now)
            # The vehicle's time advances with the wall clock: after a stall of this process the missed
            # 2 ms ticks are run at once (up to max_catch_up_s), so plant time, mocap stamps and /clock stay
            # on the wall clock -- physics does not pause because a computer was busy.
            ticks = 0
            while now >= next_tick and ticks < max_ticks:
                t_k = next_tick
                next_tick += dt
                ticks += 1
                state = sim.state if sim is not None else rest
                if ros is not None and (ticks == 1 or now < next_tick):
                    ros.clock(t_k - t0)  # during a catch-up burst only the first and last ticks
                cmd = fc.command(t_k, state)
                if sim is not None:
                    sim.tick(t_k, cmd, fc.armed, dt)
                    samples = sim.mocap.poll(t_k - t0, sim.state.position_m, sim.state.quaternion)
                    if ros is not None:
                        ros.publish(samples, sim.state, t_k - t0)
                    out = fc.outgoing(t_k, sim.state, sim.accel, sim.state.angular_velocity_rad_s,
                                      vehicle.motor.battery_voltage_V, sim.state.rotor_speed_rad_s)
                else:
                    out = fc.outgoing(t_k, rest, np.array([0.0, 0.0, 9.81]), np.zeros(3),
                                      vehicle.motor.battery_voltage_V, np.zeros(vehicle.rotor_count))
                for m in out:
                    link.send(m)
            if ticks > 1:
                late_ticks += ticks - 1
            if now - next_tick > max_catch_up_s:
                skipped_s += now - next_tick
                next_tick = now  # beyond the catch-up budget: skip (counted)
            for t_ev, text in fc.events[n_events:]:
                _emit("event", {"t": round(t_ev - t0, 4), "text": text, "mode": fc.mode, "armed": fc.armed})
            n_events = len(fc.events)
            if now >= next_status:
                next_status = now + 0.5
                st = sim.state if sim is not None else rest
                _emit("status", {
                    "t": round(now - t0, 3), "mode": fc.mode, "armed": fc.armed,
                    "setpoint_thrust_N": [round(float(x), 4) for x in fc._sp_thrust_frd * np.array([1, -1, -1])],
                    "position_m": [round(float(x), 4) for x in st.position_m],
                    "frames_received": link.frames_received, "frames_bad": link.frames_bad,
                    "frames_unknown": link.frames_unknown, "frames_rejected_signature": link.frames_rejected_signature,
                    "late_ticks": late_ticks, "skipped_s": round(skipped_s, 3), **fc.counters, "link_error": link.last_error})
    finally:
        link.close()
        if ros is not None:
            ros.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fc_endpoint", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
