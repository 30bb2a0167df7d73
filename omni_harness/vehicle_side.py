"""The vehicle side of the MAVLink flights: the emulated flight computer with its failsafe hold law,
and the simulated vehicle behind it (rate loop + allocator + plant + sensors).

Used by the fc_endpoint executable (omni_mavlink.fc_endpoint) and the ROS-free link flight
(omni_harness.sim_link); the FC core itself (omni_mavlink.endpoint) imports no controller.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from omni_allocator.allocation import ControlAllocator
from omni_allocator.rate import OnboardRateLoop, RateLoopParams
from omni_attitude_ctrl.attitude import AttitudeController
from omni_harness import runner
from omni_harness.start import hover_start
from omni_mavlink.endpoint import EndpointParams, FlightComputer, specific_force_body
from omni_model.loop_rates import PLANT_STEP_S
from omni_model.state import RigidBodyState
from omni_position_ctrl.position import PositionController
from omni_position_ctrl.trajectory import make_scenario
from omni_sim.plant import Plant
from omni_sim.sensors import Gyro, MocapSensor


def flight_computer(params: EndpointParams, module: Any, mass_kg: float, gravity_m_s2: float = 9.81,
                    start_time_s: float = 0.0) -> FlightComputer:
    """The FC core with the stack's own cores as its failsafe hold law (PositionController eq. 57,
    AttitudeController eq. 65, default gains) on the FC's state estimate."""
    return FlightComputer(params, module, PositionController(None, mass_kg, gravity_m_s2), AttitudeController(None),
                          start_time_s=start_time_s)


class SimulatedVehicle:
    """Rate loop + allocator + plant + mocap sensor of the vehicle behind the emulated FC (fc_endpoint --sim plant)."""

    def __init__(self, vehicle: Any, scenario: str, profile_name: str, seed: int) -> None:
        profile = runner.PROFILES[profile_name]
        trajectory = make_scenario(scenario, seed=seed)
        rng = np.random.default_rng(seed)
        self.vehicle = vehicle
        self.plant = Plant(vehicle, runner.plant_params_for(profile, {}))
        self.allocator = ControlAllocator(vehicle, 0.95, 0.75, profile.thrust_efficacy, profile.torque_efficacy)
        self.loop = OnboardRateLoop(vehicle, self.allocator, None, "cascaded", None, RateLoopParams())
        self.mocap = MocapSensor(200.0, profile.mocap_position_noise_m, profile.mocap_attitude_noise_rad,
                                 profile.mocap_delay_s, rng)
        self.gyro = Gyro(500.0, profile.gyro_noise_rad_s, rng=rng)
        start = trajectory.start_state()
        # At rest on a stand until armed: the start pose, no motion.
        self.state, _, init = hover_start(vehicle, self.plant, self.allocator, self.loop,
                                          RigidBodyState(start.position_m, quaternion=start.quaternion))
        self.rotor_cmd = init.rotor_speed.copy()
        self.accel = np.array([0.0, 0.0, vehicle.body.gravity_m_s2])

    def poll_mocap(self, t_s: float) -> list:
        """Mocap samples delivered by ``t_s`` (sim time), the pose taken from the state at ``t_s``."""
        return self.mocap.poll(t_s, self.state.position_m, self.state.quaternion)

    def tick(self, t: float, fc_cmd: Any, armed: bool, dt: float, t_s: float) -> list:
        """One rate-loop tick from ``t`` (FC time; ``t_s`` the same instant in sim time) to ``t + dt``.

        The rate loop runs on the state at ``t``; the plant then advances in 1 ms steps (the topics
        graph's PLANT_STEP_S) with the mocap polled after each inner step, so captures fall on the
        sensor's own 5 ms grid.  Returns the mocap samples delivered inside the tick (after ``t_s``).
        """
        # The gyro samples every tick, motors on or not: its noise sequence stays tied to the time (a
        # lockstep flight armed a few ticks later still sees the same noise at the same instant).
        omega = self.gyro.measure(self.state.angular_velocity_rad_s)
        if fc_cmd.motors_on:
            self.loop.set_command(t, fc_cmd.thrust_body_N, fc_cmd.omega_cmd_rad_s)
            result = self.loop.step(t, omega, self.state.rotor_speed_rad_s, dt)
            self.rotor_cmd = result.rotor_speed
        else:
            self.rotor_cmd = np.zeros(self.vehicle.rotor_count)
        prev = self.state
        n = max(1, int(round(dt / PLANT_STEP_S)))
        h = dt / n
        samples: list = []
        for i in range(n):
            if armed:  # before arming (and after a landing) the vehicle rests on its stand
                self.state = self.plant.step(self.state, self.rotor_cmd, h)
            if i < n - 1:
                samples += self.poll_mocap(t_s + (i + 1) * h)
        self.accel = specific_force_body(prev, self.state, dt, self.vehicle.body.gravity_m_s2)
        return samples
