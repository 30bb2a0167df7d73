"""The plant (omni_sim.plant) and motor controller (omni_sim.motor_control) against seed 000 §IV-V and seed 003."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from omni_model import default_vehicle_file, load_vehicle, params_file
from omni_model.rotation import quat_to_matrix, rotation_angle
from omni_model.vehicle import replace_section
from omni_sim.motor_control import MotorControlGains, MotorController
from omni_sim.plant import PerfectPlant, Plant, PlantParams, PlantState, load_plant_params, plant_params_for_profile

DT = 0.001  # s, the runner's plant rate (1 kHz)
TAU_MOT_S = 0.032  # Table IV
TAU_MOT_INT_S = 0.199  # Table IV
FIG10_GAIN = 80.3  # (rad/s)/V, Fig. 10
FIG10_TAU_S = 0.081  # s, Fig. 10
W_LIM = 178.0  # rad/s, §III-B
THRUST_EFFICACY = 0.858  # §VI-B
TORQUE_EFFICACY = 0.805  # §VI-B


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle(default_vehicle_file())


def hover_speeds(vehicle) -> np.ndarray:
    """Rotor speeds of B^+ m g for the identity attitude (eq. 73, 79)."""
    thrusts = vehicle.wrench_map_pinv @ np.array([0.0, 0.0, vehicle.mass_kg * vehicle.body.gravity_m_s2, 0, 0, 0])
    return vehicle.thrust_to_speed(thrusts)


def run(plant, state, command, steps, dt=DT):
    trace = []
    for _ in range(steps):
        state = plant.step(state, command, dt)
        trace.append(state)
    return state, trace


# ----------------------------------------------------------------------------- rigid body
@pytest.mark.parametrize("plant_class", [Plant, PerfectPlant])
def test_zero_input_conserves_energy_and_angular_momentum(vehicle, plant_class):
    weightless = replace_section(vehicle, "body", gravity_m_s2=0.0)
    plant = plant_class(weightless)
    v0 = np.array([0.3, -0.2, 0.1])
    state = plant.make_state(position_m=(1.0, 2.0, 3.0), velocity_m_s=v0, angular_velocity_rad_s=(2.0, -1.5, 3.0))
    j = weightless.inertia

    def energy(s):
        w = s.angular_velocity_rad_s
        return 0.5 * weightless.mass_kg * s.velocity_m_s @ s.velocity_m_s + 0.5 * w @ j @ w

    def momentum_world(s):
        return quat_to_matrix(s.quaternion) @ (j @ s.angular_velocity_rad_s)

    e0, l0 = energy(state), momentum_world(state)
    final, _ = run(plant, state, np.zeros(8), 3000)
    assert np.all(final.rotor_speed_rad_s == 0.0)
    assert abs(energy(final) - e0) / e0 < 1e-10
    assert np.linalg.norm(momentum_world(final) - l0) / np.linalg.norm(l0) < 1e-10
    np.testing.assert_allclose(final.position_m, np.array([1.0, 2.0, 3.0]) + 3.0 * v0, atol=1e-12)
    # the motion is a real tumble (not a trivial rotation about a principal axis)
    assert rotation_angle(final.quaternion, state.quaternion) > 0.5


def test_hover_at_nominal_input_stays_put(vehicle):
    plant = Plant(vehicle)
    speeds = hover_speeds(vehicle)
    state = plant.make_state(position_m=(0.0, 0.0, 1.0), rotor_speed_rad_s=speeds)
    final, trace = run(plant, state, speeds, 5000)
    assert max(np.linalg.norm(s.position_m - (0.0, 0.0, 1.0)) for s in trace[::50]) < 1e-6
    assert rotation_angle(final.quaternion, state.quaternion) < 1e-6
    np.testing.assert_allclose(plant.wrench(final), [0, 0, vehicle.mass_kg * 9.81, 0, 0, 0], atol=1e-9)


def test_quaternion_stays_unit_while_tumbling(vehicle):
    plant = Plant(vehicle)
    rng = np.random.default_rng(3)
    state = plant.make_state(angular_velocity_rad_s=(5.0, -3.0, 4.0), rotor_speed_rad_s=hover_speeds(vehicle))
    for k in range(40):
        command = rng.uniform(300.0, 1000.0, 8) * rng.choice([-1.0, 1.0], 8)
        state, _ = run(plant, state, command, 25)
        assert abs(np.linalg.norm(state.quaternion) - 1.0) < 1e-12


def test_rotor_spin_up_reaction_keeps_total_angular_momentum(vehicle):
    """Eq. 54 with the J_rot dW/dt n_i term: with (almost) no aerodynamics, J w + sum J_rot h_i W_i n_i stays zero."""
    silent = replace_section(vehicle, "rotor", thrust_coefficient=1e-15, torque_coefficient=0.0)
    silent = replace_section(silent, "body", gravity_m_s2=0.0)
    plant = Plant(silent)
    state = plant.make_state()
    command = np.zeros(8)
    command[0] = 800.0
    final, _ = run(plant, state, command, 600)
    assert final.rotor_speed_rad_s[0] > 700.0
    total = silent.inertia @ final.angular_velocity_rad_s + silent.rotor_angular_momentum(final.rotor_speed_rad_s)
    assert np.linalg.norm(silent.inertia @ final.angular_velocity_rad_s) > 1e-3  # the body did counter-rotate
    assert np.linalg.norm(total) < 1e-9
    # ... and without the reaction term the body does not counter-rotate
    no_reaction = Plant(silent, PlantParams(rotor_reaction_torque=False))
    final_nr, _ = run(no_reaction, no_reaction.make_state(), command, 600)
    assert np.linalg.norm(final_nr.angular_velocity_rad_s) < 1e-6  # only the 1e-15 thrust acts


def test_external_disturbance_accelerates_the_body(vehicle):
    weightless = replace_section(vehicle, "body", gravity_m_s2=0.0)
    plant = Plant(weightless, PlantParams(disturbance_force_world_N=(0.892, 0.0, 0.0)))
    final, _ = run(plant, plant.make_state(), np.zeros(8), 1000)
    np.testing.assert_allclose(final.velocity_m_s, [1.0, 0.0, 0.0], atol=1e-9)  # a = F / m = 1 m/s^2 for 1 s
    spin = plant.step(plant.make_state(), np.zeros(8), 0.01, disturbance=(0, 0, 0, 0.0116, 0, 0))
    np.testing.assert_allclose(spin.angular_velocity_rad_s, [0.01, 0.0, 0.0], rtol=1e-9)


# ----------------------------------------------------------------------------- interface
def test_step_is_pure_and_substeps_large_dt(vehicle):
    plant = Plant(vehicle)
    state = plant.make_state(rotor_speed_rad_s=hover_speeds(vehicle), velocity_m_s=(0.1, 0, 0))
    before = state.copy()
    one = plant.step(state, hover_speeds(vehicle) * 1.1, 0.01)
    for field in dataclasses.fields(PlantState):
        np.testing.assert_array_equal(getattr(state, field.name), getattr(before, field.name))
    ten = state
    for _ in range(10):
        ten = plant.step(ten, hover_speeds(vehicle) * 1.1, 0.001)
    np.testing.assert_allclose(one.position_m, ten.position_m, atol=1e-12)
    np.testing.assert_allclose(one.rotor_speed_rad_s, ten.rotor_speed_rad_s, atol=1e-9)
    assert one.time_s == pytest.approx(0.01)


@pytest.mark.parametrize("dt", [0.0, -0.001, float("nan"), 2.0])
def test_bad_dt_is_refused_with_its_range(vehicle, dt):
    plant = Plant(vehicle)
    with pytest.raises(ValueError, match="dt"):
        plant.step(plant.make_state(), np.zeros(8), dt)


def test_bad_params_are_refused():
    with pytest.raises(ValueError, match="rotor_model"):
        PlantParams(rotor_model="propeller")
    with pytest.raises(ValueError, match="integration_step_s"):
        PlantParams(integration_step_s=0.002)  # integration must stay >= 1 kHz
    with pytest.raises(ValueError, match="tau_mot_int_s"):
        MotorControlGains(tau_mot_s=0.2, tau_mot_int_s=0.1)


def test_shipped_sim_params_are_profile_paper():
    params = load_plant_params(params_file("sim.yaml"))
    assert params == plant_params_for_profile("paper")
    assert params.thrust_efficacy == pytest.approx(THRUST_EFFICACY)
    assert params.torque_efficacy == pytest.approx(TORQUE_EFFICACY)


def test_efficacy_scales_the_wrench(vehicle):
    ideal = Plant(vehicle, plant_params_for_profile("ideal"))
    paper = Plant(vehicle, plant_params_for_profile("paper"))
    speeds = np.array([700.0, -500.0, 300.0, 900.0, -800.0, 600.0, 400.0, -300.0])
    state = ideal.make_state(rotor_speed_rad_s=speeds)
    w_ideal = ideal.wrench(state)
    np.testing.assert_allclose(w_ideal, vehicle.wrench_map @ vehicle.speed_to_thrust(speeds), rtol=1e-12)
    np.testing.assert_allclose(paper.wrench(state)[:3], THRUST_EFFICACY * w_ideal[:3], rtol=1e-12)
    np.testing.assert_allclose(paper.wrench(state)[3:], TORQUE_EFFICACY * w_ideal[3:], rtol=1e-12)
    # and the body feels it: hover speeds of the ideal model sink in profile paper
    hover = hover_speeds(vehicle)
    # (from 1 m up: at z = 0 the ground would hold it)
    final, _ = run(paper, paper.make_state(position_m=(0.0, 0.0, 1.0), rotor_speed_rad_s=hover), hover, 200)
    assert final.velocity_m_s[2] == pytest.approx(-(1 - THRUST_EFFICACY) * 9.81 * 0.2, rel=1e-3)


# ----------------------------------------------------------------------------- motors
def test_motor_gains_eq_82_83():
    gains = MotorControlGains()
    assert gains.k_p == pytest.approx(TAU_MOT_INT_S / (TAU_MOT_S * (TAU_MOT_INT_S - TAU_MOT_S)))
    assert gains.k_i == pytest.approx(1.0 / (TAU_MOT_S * (TAU_MOT_INT_S - TAU_MOT_S)))


def test_motor_voltage_saturates_and_integral_does_not_wind_up(vehicle):
    controller = MotorController(vehicle.motor)
    u, integral, saturated = controller.voltage(1200.0, 200.0, 0.0, DT)
    assert saturated and u == vehicle.motor.battery_voltage_V and integral == 0.0
    u, integral, saturated = controller.voltage(200.0, 1000.0, 0.0, DT)
    assert saturated and u == 0.0 and integral == 0.0
    u, integral, saturated = controller.voltage(600.0, 600.0, 0.0, DT)
    assert not saturated and u == pytest.approx(vehicle.motor.steady_state_voltage(600.0))  # eq. 49 feed-forward


def test_open_loop_motor_response_matches_fig10(vehicle):
    """Eq. 47-49 at mid voltage: first order with Fig. 10's gain 80.3 (rad/s)/V and time constant 0.081 s."""
    plant = Plant(vehicle)
    u0, du, h = 7.0, 0.1, 1e-4  # V (middle of Fig. 10's 3-11 V offsets), V, s

    def steady_speed(u):
        return float(np.roots([vehicle.motor.cu2, vehicle.motor.cu1, vehicle.motor.cu0 - u]).max())

    w = steady_speed(u0)
    assert plant.motor_speed_derivative(w, u0) == pytest.approx(0.0, abs=1e-9)
    trace = []
    for _ in range(5000):
        w += h * plant.motor_speed_derivative(w, u0 + du)
        trace.append(w)
    trace = np.array(trace)
    assert (trace[-1] - steady_speed(u0)) / du == pytest.approx(FIG10_GAIN, rel=0.05)
    rise = (trace - steady_speed(u0)) / (trace[-1] - steady_speed(u0))
    tau = h * (np.argmax(rise >= 1 - math.exp(-1)) + 1)
    assert tau == pytest.approx(FIG10_TAU_S, rel=0.1)


def test_closed_loop_motor_step_matches_eq_80_to_83(vehicle):
    """Without the Fig. 10 delay the loop is exactly W' = k_p e + k_i int e (eq. 81 in eq. 47)."""
    undelayed = replace_section(vehicle, "motor", delay_s=0.0)
    plant = Plant(undelayed)
    w0, w1 = 400.0, 600.0
    state = plant.make_state(rotor_speed_rad_s=np.full(8, w0))
    _, trace = run(plant, state, np.full(8, w1), 800)
    measured = (np.array([s.rotor_speed_rad_s[0] for s in trace]) - w0) / (w1 - w0)
    # the same linear loop, unit step, integrated finely
    gains = MotorControlGains()
    y, z, h = 0.0, 0.0, 1e-5
    exact = []
    for i in range(int(0.8 / h)):
        e = 1.0 - y
        z += e * h
        y += h * (gains.k_p * e + gains.k_i * z)
        if (i + 1) % 100 == 0:
            exact.append(y)
    assert np.max(np.abs(measured - np.array(exact))) < 0.01
    t63 = DT * (np.argmax(measured >= 1 - math.exp(-1)) + 1)
    assert t63 == pytest.approx(TAU_MOT_S, rel=0.3)  # ~first order with tau_mot (eq. 80)


def test_closed_loop_motor_step_with_delay_is_about_tau_mot(vehicle):
    plant = Plant(vehicle)
    state = plant.make_state(rotor_speed_rad_s=np.full(8, 400.0))
    _, trace = run(plant, state, np.full(8, 600.0), 1000)
    measured = (np.array([s.rotor_speed_rad_s[0] for s in trace]) - 400.0) / 200.0
    t63 = DT * (np.argmax(measured >= 1 - math.exp(-1)) + 1)
    assert 0.7 * TAU_MOT_S <= t63 <= 1.3 * TAU_MOT_S
    assert measured[-1] == pytest.approx(1.0, abs=2e-3)
    assert np.max(measured) < 1.2


def test_integral_removes_a_motor_gain_mismatch(vehicle):
    plant = Plant(vehicle, PlantParams(motor_voltage_gain_scale=0.8))
    state = plant.make_state(rotor_speed_rad_s=np.full(8, 600.0))
    final, _ = run(plant, state, np.full(8, 700.0), 2000)
    np.testing.assert_allclose(final.rotor_speed_rad_s, 700.0, atol=0.5)


def test_reversal_takes_the_documented_time_without_thrust_control(vehicle):
    params = PlantParams()
    plant = Plant(vehicle, params)
    start = np.full(8, 400.0)
    runs = {}
    for magnitude in (400.0, 900.0):
        state = plant.make_state(rotor_speed_rad_s=start)
        _, trace = run(plant, state, np.full(8, -magnitude), 1500)
        runs[magnitude] = trace
    trace = runs[400.0]
    speed = np.array([s.rotor_speed_rad_s[0] for s in trace])
    open_loop = np.array([s.rotor_open_loop[0] for s in trace])
    first = int(np.argmax(open_loop))
    last = len(open_loop) - int(np.argmax(open_loop[::-1]))
    band_s = (last - first) * DT
    assert band_s == pytest.approx(2 * W_LIM / params.reversal_acceleration_rad_s2, abs=2 * DT)
    # braking above the band: 0 V along eq. 47 after the Fig. 10 delay (the old voltage still acts meanwhile)
    w, t, h = 400.0, vehicle.motor.delay_s, 1e-5
    while w > W_LIM:
        w += h * plant.motor_speed_derivative(w, 0.0)
        t += h
    assert first * DT == pytest.approx(t, abs=2 * DT)
    # in the band the speed ramps at the open-loop rate and passes through zero
    ramp = np.diff(speed[first + 1:last - 1]) / DT
    np.testing.assert_allclose(ramp, -params.reversal_acceleration_rad_s2, rtol=1e-9)
    # no thrust control: the commanded magnitude changes nothing until the band is left
    other = np.array([s.rotor_speed_rad_s[0] for s in runs[900.0]])
    np.testing.assert_array_equal(speed[:last], other[:last])
    band_thrust = np.abs(vehicle.speed_to_thrust(speed[first:last]))
    assert np.all(band_thrust <= vehicle.rotor.thrust_coefficient * W_LIM**2 * 1.01)
    # after it, closed loop in the new direction
    assert speed[-1] == pytest.approx(-400.0, abs=1.0)
    assert other[-1] < -850.0


def test_spin_up_from_rest_goes_through_the_open_loop_band(vehicle):
    plant = Plant(vehicle)
    state = plant.make_state()
    final, trace = run(plant, state, np.full(8, -300.0), 1200)
    speed = np.array([s.rotor_speed_rad_s[0] for s in trace])
    assert speed[100] == pytest.approx(-0.101 * PlantParams().reversal_acceleration_rad_s2, rel=0.02)
    assert final.rotor_speed_rad_s[0] == pytest.approx(-300.0, abs=1.0)
    stopped, _ = run(plant, final, np.zeros(8), 3000)  # command 0: motor off, spins down along eq. 47
    assert np.all(np.abs(stopped.rotor_speed_rad_s) < 1.0)


def test_motor_without_open_loop_band_reverses_through_zero():
    lee = load_vehicle(params_file("hexarotor_lee.yaml"))  # min_closed_loop_speed_rad_s = 0
    plant = Plant(lee)
    final, _ = run(plant, plant.make_state(rotor_speed_rad_s=np.full(6, 300.0)), np.full(6, -300.0), 1500)
    np.testing.assert_allclose(final.rotor_speed_rad_s, -300.0, atol=1.0)


# ----------------------------------------------------------------------------- seed 003 variants
def test_td_model_thrust_follows_seed003_eq2():
    lee = load_vehicle(params_file("hexarotor_lee.yaml"))
    alpha = 0.1
    plant = Plant(lee, PlantParams(rotor_model="td", rotor_time_constant_s=alpha))
    f0 = np.array([1.0, 2.0, -1.0, 0.5, 3.0, -2.0])
    f1 = np.array([4.0, -2.0, 1.0, 0.5, 0.0, -6.0])
    state = plant.make_state(rotor_speed_rad_s=lee.thrust_to_speed(f0))
    _, trace = run(plant, state, lee.thrust_to_speed(f1), 300)
    for k in (0, 49, 99, 299):
        t = (k + 1) * DT
        expected = f1 + (f0 - f1) * math.exp(-t / alpha)
        np.testing.assert_allclose(plant.rotor_thrust(trace[k]), expected, atol=1e-9)


def test_dcmd_model_speed_is_first_order():
    lee = load_vehicle(params_file("hexarotor_lee.yaml"))
    plant = Plant(lee, PlantParams(rotor_model="dcmd", rotor_time_constant_s=0.1))
    state = plant.make_state(rotor_speed_rad_s=np.full(6, 300.0))
    final, _ = run(plant, state, np.full(6, -500.0), 100)
    np.testing.assert_allclose(final.rotor_speed_rad_s, -500.0 + 800.0 * math.exp(-1.0), rtol=1e-9)


def test_perfect_plant_rotors_follow_commands_at_once(vehicle):
    plant = PerfectPlant(vehicle)
    command = np.array([700.0, -500.0, 300.0, 900.0, -800.0, 600.0, 100.0, -30.0])
    state = plant.step(plant.make_state(), command, DT)
    np.testing.assert_array_equal(state.rotor_speed_rad_s, command)


def test_energy_is_the_rotor_mechanical_power_of_app_b(vehicle):
    plant = Plant(vehicle)
    speeds = hover_speeds(vehicle)
    final, _ = run(plant, plant.make_state(rotor_speed_rad_s=speeds), speeds, 1000)
    power = vehicle.rotor.torque_coefficient * np.abs(speeds) ** 3  # eq. 94, P ~ Omega^3
    np.testing.assert_allclose(plant.rotor_power_W(final), power, rtol=1e-9)
    assert final.energy_J == pytest.approx(power.sum() * 1.0, rel=1e-9)
