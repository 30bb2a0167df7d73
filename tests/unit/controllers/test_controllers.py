"""Controllers of seed 000 (eq. 56-68) and seed 003 (eq. 8-12, 21), against the paper's values and invariants.

The closed-loop checks use a small rigid-body integrator written here (force and torque
applied exactly), so they test the control laws alone, without allocator or plant.
"""

import math

import numpy as np
import pytest

from omni_allocator.geometric import GeometricAttitudeController
from omni_allocator.rate import AngularVelocityController, RateGains
from omni_attitude_ctrl.attitude import AttitudeController, AttitudeGains
from omni_model import load_vehicle, default_vehicle_file
from omni_model.geometric_law import FilteredDerivative, GeometricGains, check_gain_conditions
from omni_model.rotation import (
    IDENTITY_QUAT,
    quat_from_axis_angle,
    quat_integrate,
    quat_log,
    quat_to_matrix,
    rotation_angle,
)
from omni_model.state import Reference, RigidBodyState
from omni_position_ctrl.geometric import GeometricPositionController
from omni_position_ctrl.position import PositionController, PositionGains

G = 9.81
MASS = 0.892  # Table I
TAU_POS, TAU_POS_I, ZETA = 0.325, 1.33, 1.0  # Table IV
TAU_ATT, TAU_ATT_I, TAU_OMEGA = 0.39, 1.5, 0.044  # Table IV


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle(default_vehicle_file())


def hover_ref(p=(0.0, 0.0, 1.0), q=IDENTITY_QUAT, w=(0.0, 0.0, 0.0)):
    return Reference(0.0, np.array(p, float), np.zeros(3), np.zeros(3), np.array(q, float), np.array(w, float),
                     np.zeros(3))


# -- position, eq. 56-60 ----------------------------------------------------------------------

def test_position_gains_are_eq_58_to_60_of_table_iv():
    k_p, k_i, k_d = PositionGains().pid()
    assert k_p == pytest.approx(1 / TAU_POS**2 + 2 * ZETA / (TAU_POS * TAU_POS_I))
    assert k_i == pytest.approx(1 / (TAU_POS**2 * TAU_POS_I))
    assert k_d == pytest.approx(2 * ZETA / TAU_POS + 1 / TAU_POS_I)
    # The closed loop s^3 + k_d s^2 + k_p s + k_i has a double pole at -1/tau and one at -1/tau_i.
    roots = np.sort(np.roots([1.0, k_d, k_p, k_i]).real)
    assert roots == pytest.approx(np.sort([-1 / TAU_POS, -1 / TAU_POS, -1 / TAU_POS_I]), rel=1e-3)


def test_set_gains_recomputes_the_pid_gains_at_once():
    controller = PositionController(PositionGains(), MASS, G)
    controller.set_gains(PositionGains(tau_pos_s=0.5, tau_pos_i_s=2.0, zeta_pos=0.7))
    assert controller.k_i == pytest.approx(1 / (0.25 * 2.0))
    assert controller.k_d == pytest.approx(2 * 0.7 / 0.5 + 0.5)


def test_thrust_is_returned_in_the_body_frame():
    controller = PositionController(PositionGains(), MASS, G)
    q = quat_from_axis_angle([1.0, 0.5, -0.2], 2.0)
    state = RigidBodyState(np.array([0.0, 0.0, 1.0]), np.zeros(3), q, np.zeros(3))
    thrust = controller.update(state, hover_ref(), 0.02)
    # On the reference, eq. 57 is m R(q) g: gravity compensation expressed in body axes.
    assert thrust == pytest.approx(quat_to_matrix(q).T @ np.array([0.0, 0.0, MASS * G]))
    assert np.linalg.norm(thrust) == pytest.approx(MASS * G)


def test_position_integral_freezes_while_saturated_and_is_clamped():
    gains = PositionGains(integral_limit_m_s2=0.5)
    controller = PositionController(gains, MASS, G)
    state = RigidBodyState(np.zeros(3), np.zeros(3), IDENTITY_QUAT.copy(), np.zeros(3))
    ref = hover_ref(p=(1.0, 0.0, 0.0))
    controller.saturation_feedback(True)
    for _ in range(50):
        controller.update(state, ref, 0.02)
    assert np.all(controller.integral == 0.0)
    controller.saturation_feedback(False)
    for _ in range(500):
        controller.update(state, ref, 0.02)
    # 10 s of a 1 m error would integrate to 10 m s; the clamp keeps k_i * integral at 0.5 m/s^2.
    assert controller.k_i * controller.integral[0] == pytest.approx(0.5)


def test_position_controller_rejects_bad_dt():
    controller = PositionController(PositionGains(), MASS, G)
    with pytest.raises(ValueError, match="dt"):
        controller.update(RigidBodyState(), hover_ref(), 0.0)


# -- attitude, eq. 61-67 ----------------------------------------------------------------------

def test_attitude_gains_are_eq_66_67():
    k_p, k_i = AttitudeGains().pi()
    assert k_p == pytest.approx(2 / TAU_ATT + 2 / TAU_ATT_I)
    assert k_i == pytest.approx(2 / (TAU_ATT * TAU_ATT_I))


@pytest.mark.parametrize("angle", [0.9 * math.pi, 1.1 * math.pi])
def test_attitude_command_turns_the_short_way(angle):
    controller = AttitudeController(AttitudeGains(integral_limit_rad_s=0.0))
    q_des = quat_from_axis_angle([1.0, 0.0, 0.0], angle)
    omega = controller.update(IDENTITY_QUAT.copy(), hover_ref(q=q_des), 0.02)
    # 0.9 pi: rotate positively about x; 1.1 pi: the shorter way is -0.9 pi, negatively.
    assert np.sign(omega[0]) == (1.0 if angle < math.pi else -1.0)
    assert abs(omega[1]) < 1e-12 and abs(omega[2]) < 1e-12


def test_attitude_feed_forward_is_the_reference_rate_in_body_axes():
    controller = AttitudeController(AttitudeGains(integral_limit_rad_s=0.0))
    w_des = np.array([0.3, -0.2, 0.5])
    q_des = quat_from_axis_angle([0.0, 0.0, 1.0], 0.4)
    # On the reference: omega_cmd = omega_des exactly.
    assert controller.update(q_des, hover_ref(q=q_des, w=w_des), 0.02) == pytest.approx(w_des)
    # Off it: the feed-forward is R(q_err)^-1 omega_des, i.e. omega_des rotated into the current body frame.
    q = IDENTITY_QUAT.copy()
    omega = controller.update(q, hover_ref(q=q_des, w=w_des), 0.02)
    q_err = controller.last_error
    feedback = controller.k_p * q_err[1:] + controller.k_i * controller.integral
    assert omega - feedback == pytest.approx(quat_to_matrix(q_des) @ w_des)


def test_attitude_loop_never_rotates_the_long_way_round():
    """Kinematic closed loop (perfect rate tracking) from targets either side of pi: it turns < pi.

    Turning the long way from an error e < pi would first raise the error to pi; the error
    must instead never exceed its initial value, and the first command points along the shorter
    rotation (the rotation vector of log(q^-1 q_des)).
    """
    rng = np.random.default_rng(4)
    for k in range(20):
        axis = rng.normal(size=3)
        angle = math.pi * (rng.uniform(0.9, 0.98) if k % 2 else rng.uniform(1.02, 1.1))
        q_des = quat_from_axis_angle(axis, angle)
        shortest = rotation_angle(IDENTITY_QUAT, q_des)
        controller = AttitudeController(AttitudeGains())
        q = IDENTITY_QUAT.copy()
        worst = 0.0
        first = None
        for _ in range(400):  # 8 s at 50 Hz
            omega = controller.update(q, hover_ref(q=q_des), 0.02)
            first = omega if first is None else first
            q = quat_integrate(q, omega, 0.02)
            worst = max(worst, rotation_angle(q, q_des))
        assert rotation_angle(q, q_des) < 0.01
        assert worst <= shortest + 1e-9 < math.pi
        short_axis = quat_log(q_des)
        assert np.dot(first, short_axis) / (np.linalg.norm(first) * np.linalg.norm(short_axis)) > 0.999


# -- angular velocity, eq. 68 -----------------------------------------------------------------

def test_rate_torque_is_eq_68_with_rotor_momentum(vehicle):
    controller = AngularVelocityController(vehicle, RateGains())
    omega = np.array([0.5, -0.3, 0.8])
    rotor_speed = np.array([600.0, -500.0, 400.0, -700.0, 650.0, -450.0, 550.0, -600.0])
    cmd = np.array([0.1, 0.2, -0.1])
    j = vehicle.inertia
    h = vehicle.rotor_angular_momentum(rotor_speed)
    expected = j @ (cmd - omega) / TAU_OMEGA + np.cross(omega, j @ omega + h)
    assert controller.torque(cmd, omega, rotor_speed) == pytest.approx(expected)


def test_rate_loop_responds_like_a_first_order_system(vehicle):
    controller = AngularVelocityController(vehicle, RateGains(rotor_momentum=False))
    j = vehicle.inertia
    omega = np.zeros(3)
    cmd = np.array([1.0, -0.5, 0.25])
    dt = 1e-4
    for _ in range(int(round(TAU_OMEGA / dt))):
        torque = controller.torque(cmd, omega)
        omega = omega + dt * np.linalg.solve(j, torque - np.cross(omega, j @ omega))
    # After one time constant the response reached 1 - 1/e of the step on every axis.
    assert omega == pytest.approx(cmd * (1 - math.exp(-1)), rel=2e-3)


# -- cascaded closed loop on an exact rigid body ----------------------------------------------

def _rigid_body_step(state, force_body, torque_body, mass, inertia, dt):
    r = quat_to_matrix(state.quaternion)
    acc = r @ force_body / mass + np.array([0.0, 0.0, -G])
    w = state.angular_velocity_rad_s
    w_dot = np.linalg.solve(inertia, torque_body - np.cross(w, inertia @ w))
    return RigidBodyState(state.position_m + dt * state.velocity_m_s + 0.5 * dt * dt * acc,
                          state.velocity_m_s + dt * acc, quat_integrate(state.quaternion, w, dt), w + dt * w_dot)


def test_cascaded_laws_track_a_step_in_position_and_attitude(vehicle):
    position = PositionController(PositionGains(), vehicle.mass_kg, G)
    attitude = AttitudeController(AttitudeGains())
    rate = AngularVelocityController(vehicle, RateGains(rotor_momentum=False))
    q_des = quat_from_axis_angle([0.3, 1.0, 0.2], 2.5)
    ref = hover_ref(p=(0.5, -0.3, 1.2), q=q_des)
    state = RigidBodyState(np.array([0.0, 0.0, 1.0]), np.zeros(3), IDENTITY_QUAT.copy(), np.zeros(3))
    dt = 0.002
    thrust = omega_cmd = None
    for k in range(int(6.0 / dt)):
        if k % 10 == 0:  # offboard at 50 Hz, onboard at 500 Hz
            thrust = position.update(state, ref, 0.02)
            omega_cmd = attitude.update(state.quaternion, ref, 0.02)
        torque = rate.torque(omega_cmd, state.angular_velocity_rad_s)
        state = _rigid_body_step(state, thrust, torque, vehicle.mass_kg, vehicle.inertia, dt)
    assert np.linalg.norm(state.position_m - ref.position_m) < 0.01
    assert rotation_angle(state.quaternion, q_des) < 0.01


# -- seed 003, eq. 8-12 and 21 ----------------------------------------------------------------

LEE_MASS, LEE_J = 1.0, np.diag([0.03, 0.03, 0.03])  # seed 003 §V


def test_seed_003_gains_satisfy_eq_12_and_21():
    assert check_gain_conditions(GeometricGains(), LEE_MASS, LEE_J) == []


def test_violated_gain_conditions_are_named():
    problems = check_gain_conditions(GeometricGains(k_v=0.3), LEE_MASS, LEE_J)
    assert any("eq. 12" in p and "k_v > c1 + 1/4" in p for p in problems)
    problems = check_gain_conditions(GeometricGains(c2=0.2), LEE_MASS, LEE_J)
    assert len(problems) == 1 and "eq. 21" in problems[0] and "lambda_min(J)" in problems[0]
    problems = check_gain_conditions(GeometricGains(k_p=0.01, c1=0.5, k_v=1.0), LEE_MASS, LEE_J)
    assert any("eq. 12: k_p >" in p for p in problems)


def test_geometric_errors_vanish_on_the_reference():
    controller = GeometricAttitudeController(LEE_J, GeometricGains())
    q = quat_from_axis_angle([1.0, 2.0, 0.5], 1.0)
    w = np.array([1.0, 0.0, 0.0])
    moment = controller.moment(q, w, q, w, np.zeros(3), 0.002)
    assert controller.e_R == pytest.approx(np.zeros(3), abs=1e-12)
    assert controller.e_omega == pytest.approx(np.zeros(3), abs=1e-12)
    # Eq. 10 with zero errors and J isotropic: w x J w = 0 and the J([w]^ w_d) term vanishes.
    assert moment == pytest.approx(np.zeros(3), abs=1e-12)


def test_geometric_attitude_error_is_eq_10_sign():
    controller = GeometricAttitudeController(LEE_J, GeometricGains(rotor_compensation=False))
    q = quat_from_axis_angle([0.0, 0.0, 1.0], 0.2)  # yawed +0.2 rad past the reference
    moment = controller.moment(q, np.zeros(3), IDENTITY_QUAT.copy(), np.zeros(3), np.zeros(3), 0.002)
    assert controller.e_R == pytest.approx([0.0, 0.0, math.sin(0.2)])
    assert moment[2] == pytest.approx(-math.sin(0.2))  # -k_R e_R turns it back


def test_rotor_compensation_adds_alpha_times_the_causal_derivative():
    gains_on = GeometricGains(alpha_s=0.1, derivative_filter_s=0.0)
    gains_off = GeometricGains(alpha_s=0.1, rotor_compensation=False)
    on = GeometricPositionController(gains_on, LEE_MASS, G)
    off = GeometricPositionController(gains_off, LEE_MASS, G)
    assert gains_off.effective_alpha_s == 0.0
    dt = 0.02
    for k in range(10):
        # The reference moves at 0.5 m/s in x: F_d changes by k_p * 0.5 N/s, so F_cmd leads by alpha of it.
        ref = Reference(k * dt, np.array([0.5 * k * dt, 0.0, 1.0]), np.zeros(3), np.zeros(3), IDENTITY_QUAT.copy(),
                        np.zeros(3), np.zeros(3))
        state = RigidBodyState(np.array([0.0, 0.0, 1.0]), np.zeros(3), IDENTITY_QUAT.copy(), np.zeros(3))
        f_on = on.update(state, ref, dt)
        f_off = off.update(state, ref, dt)
    assert f_off == pytest.approx(off.last_force_desired)
    assert f_on - f_off == pytest.approx([0.1 * 3.0 * 0.5, 0.0, 0.0], abs=1e-9)


def test_filtered_derivative_is_causal_and_converges_to_the_slope():
    d = FilteredDerivative(1, 0.01)
    assert d.update(np.array([5.0]), 0.002)[0] == 0.0  # no history: no derivative
    for k in range(1, 200):
        value = d.update(np.array([5.0 + 2.0 * k * 0.002]), 0.002)[0]
    assert value == pytest.approx(2.0, rel=1e-6)
    with pytest.raises(ValueError, match="tau_s"):
        FilteredDerivative(3, -1.0)


# -- the onboard loop (OnboardRateLoop): safety and reversal handling -------------------------

def _onboard(vehicle, **params):
    from omni_allocator.allocation import ControlAllocator
    from omni_allocator.rate import OnboardRateLoop, RateLoopParams

    allocator = ControlAllocator(vehicle)
    loop = OnboardRateLoop(vehicle, allocator, RateGains(), "cascaded", None, RateLoopParams(**params))
    hover = allocator.allocate(np.array([0.0, 0.0, vehicle.hover_thrust_N, 0.0, 0.0, 0.0]),
                               np.zeros(vehicle.rotor_count), 0.0)
    allocator.reset()
    loop.prime(hover.rotor_thrust)
    return loop, hover


def test_onboard_loop_rejects_non_finite_commands_and_holds_when_stale(vehicle):
    loop, hover = _onboard(vehicle, command_timeout_s=0.1)
    assert loop.set_command(0.0, [0.0, 0.0, vehicle.hover_thrust_N], [0.1, 0.0, 0.0])
    assert not loop.set_command(0.002, [math.nan, 0.0, 9.0], [0.0, 0.0, 0.0])
    assert loop.status.rejected_inputs == 1
    result = loop.step(0.002, np.zeros(3), hover.rotor_speed, 0.002)
    assert loop.last_wrench_cmd[2] == pytest.approx(vehicle.hover_thrust_N)  # the last good command
    assert not loop.status.safe_hold
    loop.step(0.5, np.zeros(3), result.rotor_speed, 0.002)
    assert loop.status.safe_hold and "command_timeout_s" in loop.status.reason


def test_onboard_loop_moves_a_reversing_rotors_share_to_the_others(vehicle):
    loop, hover = _onboard(vehicle, reaction_lead_s=0.0)
    wrench = np.array([0.0, 0.0, vehicle.hover_thrust_N, 0.0, 0.0, 0.0])
    loop.set_command(0.0, wrench[:3], np.zeros(3))
    sign = np.sign(hover.rotor_speed[0])
    w_lim = vehicle.motor.min_closed_loop_speed_rad_s
    # Rotor 1 is caught reversing: open-loop commutation through the band at 1500 rad/s^2, against
    # the sign of its command, so its thrust does not follow the command.
    before = hover.rotor_speed.copy()
    before[0] = sign * 0.5 * w_lim
    loop.step(0.0, np.zeros(3), before, 0.002)
    speeds = before.copy()
    speeds[0] = before[0] - sign * 1500.0 * 0.002
    result = loop.step(0.002, np.zeros(3), speeds, 0.002)
    assert loop.uncontrolled[0] and not any(loop.uncontrolled[1:])
    # What the rotors make: rotor 1 its actual thrust, the others their corrected commands, less the
    # reaction torque of rotor 1's spin-up (eq. 54).
    made = result.rotor_thrust.copy()
    made[0] = vehicle.speed_to_thrust(speeds[0])
    reaction = (vehicle.rotor.inertia_kg_m2 * vehicle.geometry.handedness[0] * vehicle.geometry.normals[0]
                * (speeds[0] - before[0]) / 0.002)
    produced = vehicle.wrench_map @ made - np.concatenate((np.zeros(3), reaction))
    # Without compensation the other rotors would keep their hover thrusts (the allocation of the
    # command with rotor 1 assumed to follow it).
    uncorrected = hover.rotor_thrust.copy()
    uncorrected[0] = made[0]
    error_without = vehicle.wrench_map @ uncorrected - np.concatenate((np.zeros(3), reaction)) - loop.last_wrench_cmd
    error_with = produced - loop.last_wrench_cmd
    # Losing rotor 1's 1.9 N would leave a ~2 N force error; the others make up all but what the
    # f_min clip of one of them (rotor 4, pushed towards zero) leaves.
    assert np.linalg.norm(error_without[:3]) > 1.5
    assert np.linalg.norm(error_with) < 0.05 * np.linalg.norm(error_without)
    # No rotor was made to reverse by the correction.
    assert np.all(np.sign(result.rotor_thrust[1:]) == np.sign(hover.rotor_thrust[1:]))
