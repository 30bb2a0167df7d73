"""The closed loop flown through the MAVLink link, ROS-free and in simulated time.

Same vehicle, plant, sensors, observer and controllers as :func:`omni_harness.runner.run` (the "topics"
flight: commands handed over in memory after ``latency_s - mocap_delay_s``), but every offboard
command goes the way it goes on the real vehicle:

    OffboardController (50 Hz) -> OffboardBridge -> MAVLink 2 bytes -> LinkModel (uplink: latency,
    loss, baud) -> FlightComputer (mode/arm, failsafe) -> OnboardRateLoop (500 Hz) -> Plant (1 kHz)

and the FC's HEARTBEAT / COMMAND_ACK / telemetry come back over the downlink.  The link's one-way
latency defaults to ``latency_s - mocap_delay_s`` of the profile, so pose capture to command on board
is the paper's 39 ms as in the topics flight (and the observer predicts by that horizon).

Start-up follows the real sequence: the vehicle rests at the trajectory's start pose with the
rotors at the hover solution (held, as on a stand; the plant is not integrated) until the FC is
armed in OFFBOARD; the trajectory clock starts ``warmup_s`` after the run starts.  Metrics are over
the trajectory only, with the same :func:`omni_harness.metrics.summarize` as the topics flight.

``cut_commands_at_s`` stops the offboard commands at that trajectory time (the bridge then stops
streaming, the FC fails safe): the record shows the FC mode and the time of the safe state.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from omni_mavlink import dialect
from omni_mavlink.bridge import BridgeParams, OffboardBridge
from omni_mavlink.endpoint import EndpointParams
from omni_mavlink.frames import default_thrust_scale
from omni_mavlink.link_model import LinkModel, LinkModelParams


@dataclass
class LinkFlightResult:
    metrics: dict
    record: dict
    events: list = field(default_factory=list)


class _Shifted:
    """A trajectory whose clock starts at ``offset_s`` (holding its start before)."""

    def __init__(self, trajectory: Any, offset_s: float) -> None:
        self.inner = trajectory
        self.offset_s = float(offset_s)
        self.duration_s = trajectory.duration_s + offset_s

    def sample(self, t: float):
        ref = self.inner.sample(min(max(0.0, t - self.offset_s), self.inner.duration_s))
        return dataclasses.replace(ref, time_s=t)


def run_link_flight(config: Any = None, link: LinkModelParams | None = None, downlink: LinkModelParams | None = None,
                    bridge: dict | None = None, endpoint: dict | None = None, warmup_s: float = 2.0,
                    cut_commands_at_s: float | None = None, extra_s: float = 0.0) -> LinkFlightResult:
    """Fly ``config`` (an omni_harness.runner.SimConfig) through the MAVLink link; see the module docstring."""
    from omni_allocator.allocation import ControlAllocator
    from omni_allocator.rate import OnboardRateLoop, RateLoopParams
    from omni_harness import metrics as metrics_mod
    from omni_harness import runner
    from omni_harness.start import hover_start
    from omni_harness.vehicle_side import flight_computer
    from omni_sim.plant import Plant
    from omni_sim.sensors import Gyro, MocapSensor

    config = config or runner.SimConfig(scenario="figure8", profile="paper")
    trajectory, law, profile, vehicle = runner.resolve(config)
    config = runner.with_node_parameters(config, trajectory)
    if law != "cascaded":
        raise ValueError(f"law {law!r}: the MAVLink link carries thrust + body rates (cascaded law only)")
    rng = np.random.default_rng(config.seed)
    mod = dialect.load()
    scale = default_thrust_scale(vehicle)
    bp = BridgeParams(thrust_scale_N=scale, **{"auto_offboard": True, **(bridge or {})})  # simulation: start-up intent
    ep = EndpointParams(thrust_scale_N=scale, **(endpoint or {}))
    link_latency = profile.latency_s - profile.mocap_delay_s
    up = LinkModel(link or LinkModelParams(latency_s=link_latency, seed=config.seed))
    down = LinkModel(downlink or dataclasses.replace(up.params, seed=config.seed + 1))
    mav_b = dialect.new_mavlink(bp.system_id, bp.component_id)
    mav_f = dialect.new_mavlink(ep.system_id, ep.component_id)
    mav_b_rx = dialect.new_mavlink(bp.system_id, bp.component_id)
    mav_f_rx = dialect.new_mavlink(ep.system_id, ep.component_id)
    br = OffboardBridge(bp, mod)
    fc = flight_computer(ep, mod, vehicle.body.mass_kg, vehicle.body.gravity_m_s2)

    plant = Plant(vehicle, runner.plant_params_for(profile, config.plant_overrides))
    allocator = ControlAllocator(vehicle, config.allocator_epsilon, config.allocator_hysteresis_s,
                                 profile.thrust_efficacy, profile.torque_efficacy)
    onboard = OnboardRateLoop(vehicle, allocator, config.rate_gains, law, None,
                              RateLoopParams(rate_hz=float(config.rate_loop_hz)))
    perfect = profile.perfect_state
    observer = None if perfect else runner._make_observer(profile, vehicle)
    mocap = None if perfect else MocapSensor(config.mocap_hz, profile.mocap_position_noise_m,
                                             profile.mocap_attitude_noise_rad, profile.mocap_delay_s, rng)
    gyro = None if perfect else Gyro(config.rate_loop_hz, profile.gyro_noise_rad_s, rng=rng)
    shifted = _Shifted(trajectory, warmup_s)
    offboard = runner.OffboardController(vehicle, law, config.position_gains, config.attitude_gains, None,
                                         observer, link_latency)

    rest, _, init = hover_start(vehicle, plant, allocator, onboard, trajectory.start_state(),
                                trajectory.sample(0.0).acceleration_m_s2)
    state = rest

    base_hz = config.plant_rate_hz
    base_dt = 1.0 / base_hz
    div_rate = base_hz // config.rate_loop_hz
    div_off = base_hz // config.offboard_hz
    div_rec = base_hz // config.record_hz
    duration = float(config.duration_s if config.duration_s is not None else trajectory.duration_s)
    n_ticks = int(round((warmup_s + duration + extra_s) * base_hz))
    rec: dict[str, list] = {k: [] for k in ("t", "p", "q", "p_ref", "q_ref", "mode", "speed_cmd")}
    armed_at = math.nan
    safe_at = math.nan
    cut_t = None if cut_commands_at_s is None else warmup_s + cut_commands_at_s
    rotor_cmd = init.rotor_speed.copy()
    wall0 = time.perf_counter()
    diverged = ""
    for tick in range(n_ticks + 1):
        t = tick * base_dt
        # Offboard side: poses, commands, bridge, uplink.
        if mocap is not None:
            for s in mocap.poll(t, state.position_m, state.quaternion):
                offboard.on_pose(s.capture_time_s, s.position_m, s.quaternion)
                br.set_pose(t, s.capture_time_s, s.position_m, s.quaternion)
        ready = observer is None or observer.initialized
        if tick % div_off == 0 and ready and (cut_t is None or t < cut_t):
            cmd = offboard.tick(t, shifted, state if perfect else None, div_off * base_dt)
            br.set_rates_thrust(t, cmd.thrust_body_N, cmd.omega_cmd_rad_s)
        for msg in br.tick(t):
            up.push(t, msg.pack(mav_b))
        for data in up.pop(t):
            for msg in mav_f_rx.parse_buffer(data) or []:
                if msg.get_type() not in ("BAD_DATA",) and not msg.get_type().startswith("UNKNOWN"):
                    fc.handle(msg, t)
        # Flight computer at the rate-loop rate.
        if tick % div_rate == 0:
            fc_cmd = fc.command(t, state)
            if fc.armed and math.isnan(armed_at):
                armed_at = t
            if cut_t is not None and t >= cut_t and math.isnan(safe_at) and fc.mode != "OFFBOARD":
                safe_at = t
            if fc_cmd.motors_on:
                onboard.set_command(t, fc_cmd.thrust_body_N, fc_cmd.omega_cmd_rad_s)
                omega_meas = state.angular_velocity_rad_s if gyro is None else gyro.measure(state.angular_velocity_rad_s)
                result = onboard.step(t, omega_meas, state.rotor_speed_rad_s, div_rate * base_dt)
                rotor_cmd = result.rotor_speed
                offboard.saturation_feedback(bool(result.saturated))
            for msg in fc.outgoing(t, state, rotor_speed_rad_s=state.rotor_speed_rad_s,
                                   battery_voltage_V=vehicle.motor.battery_voltage_V):
                down.push(t, msg.pack(mav_f))
        for data in down.pop(t):
            for msg in mav_b_rx.parse_buffer(data) or []:
                if msg.get_type() != "BAD_DATA" and not msg.get_type().startswith("UNKNOWN"):
                    br.handle(msg, t)
        if tick % div_rec == 0 and t >= warmup_s - 1e-9:
            ref = shifted.sample(t)
            rec["t"].append(t - warmup_s)
            rec["p"].append(state.position_m.copy())
            rec["q"].append(state.quaternion.copy())
            rec["p_ref"].append(ref.position_m.copy())
            rec["q_ref"].append(ref.quaternion.copy())
            rec["mode"].append(fc.mode)
            rec["speed_cmd"].append(np.array(rotor_cmd, dtype=float))
            if not state.is_finite() or np.linalg.norm(state.position_m - ref.position_m) > config.max_position_error_m:
                if cut_t is None:
                    diverged = f"t = {t - warmup_s:.2f} s: state not finite or position error too large"
                    break
        if tick == n_ticks:
            break
        # Plant: held at rest until armed (a stand), frozen again after a landing disarm.
        if fc.armed:
            state = plant.step(state, rotor_cmd, base_dt)
        elif not math.isnan(armed_at):
            state = dataclasses.replace(state, velocity_m_s=np.zeros(3), angular_velocity_rad_s=np.zeros(3))
    wall = time.perf_counter() - wall0
    record = {k: (np.array(v) if k != "mode" else v) for k, v in rec.items()}
    in_traj = record["t"] <= duration + 1e-9
    m = metrics_mod.summarize(record["t"][in_traj], record["p_ref"][in_traj], record["p"][in_traj],
                              record["q_ref"][in_traj], record["q"][in_traj], record["speed_cmd"][in_traj],
                              getattr(state, "energy_J", 0.0), wall, float(record["t"][-1]) if len(record["t"]) else 0.0)
    m.update({
        "scenario": config.scenario, "profile": profile.name, "link_latency_s": up.params.latency_s,
        "link_loss": up.params.loss, "link_baud": up.params.baud, "armed_at_s": armed_at - warmup_s,
        "uplink_frames": up.frames_in, "uplink_lost": up.frames_lost + up.frames_overflow,
        "uplink_bytes_per_s": up.bytes_in / max(1e-9, n_ticks * base_dt),
        "setpoints_sent": br.counters["setpoints_sent"], "setpoints_received": fc.counters["setpoints"],
        "bridge_state": br.state, "fc_mode": fc.mode, "fc_armed": fc.armed, "diverged": bool(diverged),
        "latency_estimate_s": br.fc.link_latency_s,
    })
    if diverged:
        m["divergence_reason"] = diverged
    if cut_t is not None:
        m["cut_at_s"] = cut_commands_at_s
        m["safe_state_after_s"] = safe_at - cut_t
    events = [("bridge",) + e for e in br.drain_events()] + [("fc",) + e for e in fc.events]
    return LinkFlightResult(m, record, events)
