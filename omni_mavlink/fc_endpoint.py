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

from omni_harness import vehicle_side
from omni_mavlink import dialect
from omni_mavlink.endpoint import EndpointParams, FlightComputer
from omni_mavlink.frames import default_thrust_scale
from omni_mavlink.link import Link, LinkError, load_signing_key
from omni_mavlink.lockstep import LockstepParams, SetpointSchedule


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--url", default="udpin:127.0.0.1:14540",
                        help="link URL (udpin:HOST:PORT, udpout:HOST:PORT, serial:DEVICE[:BAUD])")
    parser.add_argument("--vehicle", default=None, help="vehicle params file (default params/vehicle.yaml)")
    parser.add_argument("--scenario", default="figure8",
                        help="start pose from this scenario's start state (omni_position_ctrl.trajectory)")
    parser.add_argument("--profile", default="paper", help="sim profile (omni_harness.runner.PROFILES)")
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
    parser.add_argument("--lockstep", action="store_true",
                        help="sim only: advance simulation time only as the offboard graph answers (each offboard "
                             "tick's SET_ATTITUDE_TARGET, placed by time_boot_ms = its stamp, acts --command-delay "
                             "after the tick); publishes with the lockstep QoS")
    parser.add_argument("--command-delay", type=float, default=None,
                        help="lockstep: s from an offboard tick to its command on board (default: the profile's "
                             "latency - mocap delay, 0.029 for paper)")
    parser.add_argument("--setpoint-wait", type=float, default=2.0,
                        help="lockstep: wall s to wait for a missing setpoint before giving it up (counted) when no "
                             "later one has come")
    parser.add_argument("--wait-for-nodes", default="",
                        help="lockstep: comma-separated nodes that must read sim/ground_truth before the start")
    parser.add_argument("--start-settle", type=float, default=0.5,
                        help="lockstep: wall s to wait after everything is connected (discovery settles)")
    parser.add_argument("--data-rate", type=float, default=0.0,
                        help="B/s the telemetry may use by default (PX4's MAV_x_RATE: a radio's share); the "
                             "default rates are scaled down to fit; 0 = not limited.  The companion's "
                             "MAV_CMD_SET_MESSAGE_INTERVAL still sets any rate")
    parser.add_argument("--max-rtf", type=float, default=0.0,
                        help="lockstep: simulation time runs at most this many times the wall clock once armed "
                             "(a radio's bytes are per wall second); 0 = as fast as the graph answers")
    parser.add_argument("--rate-factor", type=float, default=1.0,
                        help="vehicle (sim) seconds per wall second; < 1 slows the whole flight down on a busy "
                             "machine (scale the link emulator's latency by 1/factor to keep it in sim time)")



# Lockstep: who must be connected before the first step (the plant node's topics.LOCKSTEP_SUBSCRIBERS for
# the link graph, whose rate loop and plant are inside this process): topic -> subscribing nodes, and the
# trajectory publishing (a late trajectory would start the reference late).
LINK_LOCKSTEP_SUBSCRIBERS: dict[str, tuple[str, ...]] = {
    "mocap/pose": ("mocap_bridge",),
    "state/odometry": ("position_controller", "attitude_controller"),
    "reference/setpoint": ("position_controller", "attitude_controller"),
    "cmd/thrust": ("mocap_bridge", "mavlink_bridge"),
    "cmd/angular_velocity": ("mocap_bridge", "mavlink_bridge"),
}
LINK_LOCKSTEP_PUBLISHERS: dict[str, tuple[str, ...]] = {"reference/setpoint": ("trajectory",)}


class _Ros:
    """mocap/pose, sim/ground_truth and /clock publishers (rclpy imported only here).

    The endpoint is the graph's clock in link mode: ``/clock`` = its simulation time (seconds since it
    started; in wall mode advancing in real time, one message per 500 Hz tick; in lockstep every 10 ms
    of simulation time), so the offboard nodes keep use_sim_time and the trajectory's ``start_time_s``
    means the same as in the topics graph.  Lockstep publishes with the lockstep QoS (reliable,
    transient local: what the offboard nodes in lockstep subscribe with).
    """

    def __init__(self, namespace: str, lockstep: bool = False) -> None:
        import rclpy
        from rclpy.node import Node

        from omni_ros import convert, topics

        rclpy.init()
        self.rclpy = rclpy
        self.convert = convert
        self.namespace = namespace
        self.node = Node("fc_endpoint", namespace=namespace)
        self.pose_pub = self.node.create_publisher(topics.msg_class(topics.topic("mocap/pose").msg_type),
                                                   "mocap/pose", topics.qos("mocap/pose", lockstep=lockstep))
        self.truth_pub = self.node.create_publisher(topics.msg_class(topics.topic("sim/ground_truth").msg_type),
                                                    "sim/ground_truth", topics.qos("sim/ground_truth", lockstep=lockstep))
        clock_cls = topics.msg_class(topics.topic("/clock").msg_type)
        self.clock_msg = clock_cls()
        self.clock_pub = self.node.create_publisher(clock_cls, "/clock", topics.qos("/clock", lockstep=lockstep))
        self._truth_t = -1.0

    def clock(self, t_sim: float) -> None:
        self.clock_msg.clock = self.convert.to_time(t_sim)
        self.clock_pub.publish(self.clock_msg)

    def publish(self, samples: list, state: Any, t_sim: float | None) -> None:
        # Sample capture times are sim times (seconds since the endpoint started); ground truth at 100 Hz
        # (t_sim None: poses only).
        for s in samples:
            self.pose_pub.publish(self.convert.pose_msg(s.capture_time_s, s.position_m, s.quaternion))
        if t_sim is not None and t_sim - self._truth_t >= 0.0099:
            self._truth_t = t_sim
            self.truth_pub.publish(self.convert.odometry_msg(t_sim, state.rigid_body()))

    def missing(self, wait_for_nodes: list[str]) -> list[str]:
        """Links of the lockstep tables (and ``wait_for_nodes`` reading sim/ground_truth) not there yet."""
        ns = self.namespace.rstrip("/")
        out = []
        for name, subs in LINK_LOCKSTEP_SUBSCRIBERS.items():
            present = {i.node_name for i in self.node.get_subscriptions_info_by_topic(f"{ns}/{name}")}
            out += [f"{name} <- {n}" for n in subs if n not in present]
        for name, pubs in LINK_LOCKSTEP_PUBLISHERS.items():
            present = {i.node_name for i in self.node.get_publishers_info_by_topic(f"{ns}/{name}")}
            out += [f"{n} -> {name}" for n in pubs if n not in present]
        readers = {i.node_name for i in self.node.get_subscriptions_info_by_topic(f"{ns}/sim/ground_truth")}
        out += [f"sim/ground_truth <- {n}" for n in wait_for_nodes if n not in readers]
        return out

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def _emit(kind: str, payload: dict) -> None:
    print(json.dumps({kind: payload}), flush=True)


def run(args: argparse.Namespace) -> int:
    from omni_model import default_vehicle_file, load_vehicle

    try:
        vehicle = load_vehicle(args.vehicle or default_vehicle_file())
        key = load_signing_key(args.signing_key) if args.signing_key else None
        params = EndpointParams(thrust_scale_N=default_thrust_scale(vehicle), system_id=args.system_id,
                                companion_system=args.companion_system, setpoint_timeout_s=args.setpoint_timeout,
                                hold_s=args.hold, heartbeat_rate_hz=args.heartbeat_rate,
                                refuse_arm_reason=args.refuse_arm,
                                **_telemetry_rates(args.data_rate),
                                # Lockstep: the companion's 1 Hz heartbeat is wall time, ours sim time.
                                **({"companion_timeout_s": 60.0} if args.lockstep else {}))
        lock_params = None
        if args.lockstep:
            if args.sim != "plant":
                raise ValueError("--lockstep needs --sim plant (the simulated vehicle is what is stepped)")
            if args.rate_factor != 1.0:
                raise ValueError(f"--rate-factor {args.rate_factor:g} with --lockstep: lockstep runs as fast as "
                                 "the offboard graph answers; the rate factor is for wall mode")
            from omni_harness.runner import PROFILES

            prof = PROFILES[args.profile]
            delay = args.command_delay if args.command_delay is not None else \
                max(0.0, prof.latency_s - prof.mocap_delay_s)
            lock_params = LockstepParams(command_delay_s=delay, wait_timeout_s=args.setpoint_wait)
        link = Link(args.url, params.system_id, params.component_id, signing_key=key)
    except (LinkError, ValueError, OSError, KeyError) as error:
        print(f"fc_endpoint: error: {error}", file=sys.stderr)
        return 2
    r = float(args.rate_factor)
    if not 0.05 <= r <= 1.0:
        print(f"fc_endpoint: error: --rate-factor {r} outside 0.05..1", file=sys.stderr)
        link.close()
        return 2
    mod = dialect.load()
    t0 = 0.0 if args.lockstep else time.monotonic()
    fc = vehicle_side.flight_computer(params, mod, vehicle.body.mass_kg, vehicle.body.gravity_m_s2, start_time_s=t0)
    sim = (vehicle_side.SimulatedVehicle(vehicle, args.scenario, args.profile, args.seed) if args.sim == "plant"
           else None)
    ros = _Ros(args.namespace, lockstep=args.lockstep) if args.ros else None
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("now", True))
    signal.signal(signal.SIGINT, lambda *_: stop.__setitem__("now", True))
    mode = "lockstep" if args.lockstep else "wall time"
    print(f"fc_endpoint up: {link.url} (port {link.local_port}, sim {args.sim}{', ros' if ros else ''}, {mode})",
          flush=True)
    _emit("event", {"t": 0.0, "text": f"flight computer on {link.url}" + (" (signed)" if key else "")
                    + f", {mode}", "port": link.local_port})
    try:
        if args.lockstep:
            return _run_lockstep(args, link, fc, sim, ros, vehicle, stop, lock_params)
        return _run_wall(args, link, fc, sim, ros, vehicle, stop, t0, r)
    finally:
        link.close()
        if ros is not None:
            ros.close()


def _run_wall(args, link, fc, sim, ros, vehicle, stop, t0: float, r: float) -> int:
    """Wall-time mode (a real vehicle's way): the vehicle's time follows the monotonic clock x rate factor."""
    from omni_model.state import RigidBodyState

    rest = RigidBodyState(position_m=np.zeros(3))
    dt = 0.002
    next_tick = t0
    next_status = t0
    n_events = 0
    late_ticks = 0
    skipped_s = 0.0
    max_catch_up_s = 0.02
    max_ticks = int(max_catch_up_s / dt) + 1

    def vehicle_time(wall: float) -> float:
        # The vehicle's clock (FC core, plant, mocap, /clock): wall time scaled by the rate factor.
        return t0 + r * (wall - t0)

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
            if sim is not None:
                samples = sim.poll_mocap(t_k - t0)  # outputs at t_k from the state at t_k
                if ros is not None:
                    ros.publish(samples, sim.state, t_k - t0)
            cmd = fc.command(t_k, state)
            if sim is not None:
                samples = sim.tick(t_k, cmd, fc.armed, dt, t_k - t0)
                if ros is not None:
                    ros.publish(samples, sim.state, None)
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
        n_events = _emit_events(fc, n_events, t0)
        if now >= next_status:
            next_status = now + 0.5
            _emit_status(fc, link, sim.state if sim is not None else rest, now - t0,
                         {"late_ticks": late_ticks, "skipped_s": round(skipped_s, 3)})
    return 0


def _telemetry_rates(data_rate_Bps: float) -> dict:
    """Default telemetry rates scaled to ``data_rate_Bps`` as PX4 scales its streams to MAV_x_RATE."""
    if data_rate_Bps <= 0:
        return {}
    from omni_mavlink import budget
    from omni_mavlink import dialect

    mod = dialect.load()
    d = EndpointParams()
    fast = {"attitude_rate_hz": (d.attitude_rate_hz, "MAVLink_attitude_quaternion_message", 1),
            "imu_rate_hz": (d.imu_rate_hz, "MAVLink_highres_imu_message", 1),
            "esc_rate_hz": (d.esc_rate_hz, "MAVLink_esc_status_message", 2)}  # 8 ESCs: two frames
    need = sum(rate * budget.frame_bytes(mod, cls, False) * n for rate, cls, n in fast.values())
    factor = min(1.0, data_rate_Bps / need)
    return {key: rate * factor for key, (rate, _cls, _n) in fast.items()}


def _emit_events(fc: FlightComputer, n_events: int, t0: float) -> int:
    for t_ev, text in fc.events[n_events:]:
        _emit("event", {"t": round(t_ev - t0, 4), "text": text, "mode": fc.mode, "armed": fc.armed})
    return len(fc.events)


def _emit_status(fc: FlightComputer, link: Link, state: Any, t: float, extra: dict) -> None:
    _emit("status", {
        "t": round(t, 3), "mode": fc.mode, "armed": fc.armed,
        "setpoint_thrust_N": [round(float(x), 4) for x in fc._sp_thrust_frd * np.array([1, -1, -1])],
        "position_m": [round(float(x), 4) for x in state.position_m],
        "frames_received": link.frames_received, "frames_bad": link.frames_bad,
        "frames_unknown": link.frames_unknown, "frames_rejected_signature": link.frames_rejected_signature,
        **extra, **fc.counters, "link_error": link.last_error})


def _run_lockstep(args, link, fc, sim, ros, vehicle, stop, lock_params: LockstepParams) -> int:
    """Lockstep (sim only): simulation time advances past an offboard tick's command time only once that
    tick's SET_ATTITUDE_TARGET has come over the link (omni_mavlink.lockstep; module docstring)."""
    sched = SetpointSchedule(lock_params)
    dt = 0.002
    clock_every = 5  # /clock every 10 ms of sim time (100 Hz, as the topics plant's clock_rate_hz)
    wanted = [n.strip() for n in (args.wait_for_nodes or "").split(",") if n.strip()]

    def dispatch(t: float) -> None:
        for msg in link.receive():
            if msg.get_type() == "SET_ATTITUDE_TARGET":
                sched.offer(msg)  # applied when its tick's command acts on board
            else:
                fc.handle(msg, t)

    # 1. The graph and the link are up: every lockstep subscriber matched (ROS), the companion's
    #    HEARTBEAT heard on the link (the bridge then hears ours, sent here every 0.5 s), + settle.
    wall = time.monotonic()
    next_hb = wall
    next_report = wall + 5.0
    connected_at = None
    while not stop["now"]:
        now = time.monotonic()
        dispatch(0.0)
        if now >= next_hb:
            next_hb = now + 0.5
            link.send(fc.heartbeat())
        missing = ros.missing(wanted) if ros is not None else []
        if fc._companion_hb_t == -math.inf:
            missing.append("the companion's HEARTBEAT on the link")
        if missing:
            connected_at = None
            if now >= next_report:
                next_report = now + 5.0
                _emit("event", {"t": 0.0, "text": f"lockstep: waiting for {', '.join(missing)}"})
        elif connected_at is None:
            connected_at = now
        elif now - connected_at >= args.start_settle:
            break
        link.wait(0.02)
    _emit("event", {"t": 0.0, "text": "lockstep started: graph and link connected"})

    # 2. Step.  Until armed the vehicle's time is held to at most real time, so the bridge's wall-time
    #    sequence (pre-stream 1 s, OFFBOARD, ARM, each with its ACK) takes about as long in vehicle time
    #    (the vehicle rests on its stand meanwhile); from then on the tick rate is whatever the graph answers.
    wall0 = time.monotonic()
    next_status = wall0
    n_events = 0
    k = 0
    timeouts_reported = 0
    while not stop["now"]:
        t = k * dt
        if args.duration and time.monotonic() - wall0 > args.duration:
            break
        dispatch(t)
        rtf_cap = 1.0 if not fc.armed else args.max_rtf
        if rtf_cap > 0:
            ahead = t / rtf_cap - (time.monotonic() - wall0)
            if ahead > 0:
                link.wait(ahead)
                dispatch(t)
        state = sim.state
        if ros is not None:
            if k % clock_every == 0:
                ros.clock(t)
            ros.publish(sim.poll_mocap(t), state, t)
        else:
            sim.poll_mocap(t)
        # The setpoints of the ticks whose command acts by t (wait for the missing one).
        while not stop["now"]:
            frames, awaited = sched.release(t, time.monotonic(), strict=True)
            for f in frames:
                fc.handle(f, t)
            if awaited is None:
                break
            if ros is not None and k % clock_every:
                ros.clock(t)  # the trajectory publishes ahead of the clock: let it see where we wait
            link.wait(0.005)
            dispatch(t)
        if sched.counters["lost_timeout"] > timeouts_reported and timeouts_reported < 20:
            timeouts_reported = sched.counters["lost_timeout"]
            _emit("event", {"t": round(t, 4), "text": f"lockstep: no setpoint within {lock_params.wait_timeout_s:g} s "
                            f"(wall) for an offboard tick; gave it up ({timeouts_reported} so far)"})
        cmd = fc.command(t, state)
        samples = sim.tick(t, cmd, fc.armed, dt, t)
        if ros is not None:
            ros.publish(samples, sim.state, None)
        for m in fc.outgoing(t, sim.state, sim.accel, sim.state.angular_velocity_rad_s,
                             vehicle.motor.battery_voltage_V, sim.state.rotor_speed_rad_s):
            link.send(m)
        k += 1
        n_events = _emit_events(fc, n_events, 0.0)
        now = time.monotonic()
        if now >= next_status:
            next_status = now + 0.5
            _emit_status(fc, link, sim.state, k * dt, {
                "rtf": round(k * dt / max(1e-9, now - wall0), 3), "lockstep": dict(sched.counters),
                "lost_setpoints": sched.lost, "setpoint_wait_wall_s": round(sched.wait_wall_s, 3)})
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fc_endpoint", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
