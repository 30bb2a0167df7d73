"""The attitude to fly at with one rotor failed (omni_model.fault_attitude), ROS-free (tier a).

The closed form of the torque margin is checked against an independent LP over the rotor thrusts, the plan
against a brute-force search of the sphere, the slew against the kinematics eq. 50.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog

from omni_model.fault_attitude import (FaultAttitudeParams, FaultAttitudeReference, attitude_with_direction_up,
                                           fault_attitude_plan, reduced_set_rows, span_margin, sphere_directions)
from omni_model import design, load_vehicle, params_file
from omni_model.rotation import (quat_conjugate, quat_exp, quat_log, quat_multiply, quat_to_matrix,
                                 random_quaternion, rotation_angle)
from omni_position_ctrl.trajectory import make_scenario

VEHICLE = load_vehicle(params_file("vehicle.yaml"))
F_MIN, F_MAX = VEHICLE.rotor.f_min_N, VEHICLE.rotor.f_max_N
HOVER_N = VEHICLE.hover_thrust_N
UP = np.array([0.0, 0.0, 1.0])


def _torque_reachable(rotor: int, force: np.ndarray, torque: np.ndarray, signs: np.ndarray) -> bool:
    """Whether thrusts of the seven rotors left make (force, torque): |f_j| <= f_max - 2 f_min in the free
    group (V_conv, eq. 16), the pinned rotors of ``signs`` within [f_min, f_max] -- an LP feasibility."""
    b = design.reduced_wrench_map(VEHICLE.wrench_map, (rotor,))
    keep = [i for i in range(8) if i != rotor - 1]
    own = next(g for g in VEHICLE.null_space_groups if rotor - 1 in g)
    pinned = [i for i in own if i != rotor - 1]
    bound = F_MAX - 2.0 * F_MIN
    bounds = []
    for i in keep:
        if i in pinned:
            s = signs[pinned.index(i)]
            bounds.append((F_MIN, F_MAX) if s > 0 else (-F_MAX, -F_MIN))
        else:
            bounds.append((-bound, bound))
    res = linprog(np.zeros(7), A_eq=b, b_eq=np.concatenate((force, torque)), bounds=bounds, method="highs")
    return res.status == 0


@pytest.mark.parametrize("rotor", [1, 4, 6])
def test_torque_margin_is_the_inradius_an_independent_lp_finds(rotor):
    rows = reduced_set_rows(VEHICLE, rotor)
    rng = np.random.default_rng(rotor)
    checked = 0
    for _ in range(40):
        d = rng.normal(size=3)
        force = HOVER_N * d / np.linalg.norm(d)
        signs = np.where(rows.pinned_thrust(force)[0] >= 0.0, 1.0, -1.0)
        margin = float(rows.margin(force)[0])
        if margin <= 0.01:
            # t = 0 is outside (or on the edge of) the set: the LP finds no thrusts for the zero torque
            if margin < -1e-6:
                assert not _torque_reachable(rotor, force, np.zeros(3), signs)
            continue
        checked += 1
        # every torque of the ball is reachable ...
        for _ in range(6):
            u = rng.normal(size=3)
            assert _torque_reachable(rotor, force, (margin - 1e-6) * u / np.linalg.norm(u), signs)
        # ... and just beyond it, along the nearest facet's normal, it is not
        pinned = rows.pinned
        normals = np.vstack([signs[:, None] * pinned[:, 3:], -signs[:, None] * pinned[:, 3:], rows.free[:, 3:]])
        slack = np.concatenate((F_MAX - signs * (pinned[:, :3] @ force), signs * (pinned[:, :3] @ force) - F_MIN,
                                2.0 * rows.free_bound_N - rows.free[:, :3] @ force))
        nearest = int(np.argmin(slack / np.linalg.norm(normals, axis=1)))
        n = normals[nearest] / np.linalg.norm(normals[nearest])
        assert not _torque_reachable(rotor, force, (margin + 1e-3) * n, signs)
    assert checked >= 20


@pytest.mark.parametrize("rotor", range(1, 9))
def test_plan_is_no_worse_than_a_brute_force_search_of_the_sphere(rotor):
    plan = fault_attitude_plan(VEHICLE, rotor)
    dirs = sphere_directions(100_000)
    brute = span_margin(plan.rows, plan.thrusts_N, dirs)
    assert plan.best_margin_N_m >= float(brute.max()) - 1e-9
    # every planned direction lies in the region of its sign pattern, and its margin is what the rows say
    for signs, d, m in zip(plan.signs, plan.directions, plan.margins_N_m):
        assert np.array_equal(plan.signs_at(HOVER_N * d), signs)
        assert m == pytest.approx(plan.margin(HOVER_N * d), abs=1e-12)
        inside = np.all(np.where(plan.rows.pinned_thrust(dirs) >= 0.0, 1.0, -1.0) == signs, axis=1)
        assert m >= float(brute[inside].max()) - 1e-9
    # with one rotor out the best attitude holds far more than the 0.17 N m guaranteed at every attitude
    worst, _ = design.worst_thrust_direction(design.reduced_wrench_map(VEHICLE.wrench_map, (rotor,)),
                                             design.convex_thrust_bound(F_MIN, F_MAX), HOVER_N, samples=200)
    assert plan.best_margin_N_m > 2.0 * worst


def test_the_identity_attitude_leaves_no_margin_with_a_rotor_out():
    # the cube upright: every pinned group passes a rotor through its f_min hole at hover (the reason the
    # attitude has to change at all)
    for rotor in range(1, 9):
        assert fault_attitude_plan(VEHICLE, rotor).margin(HOVER_N * UP) < 0.0


def test_target_picks_the_pattern_the_force_demands_so_no_pinned_rotor_reverses_on_the_way():
    plan = fault_attitude_plan(VEHICLE, 3)
    rng = np.random.default_rng(5)
    for _ in range(50):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        d, m, signs = plan.target(HOVER_N * u)
        assert np.array_equal(signs, plan.signs_at(HOVER_N * u))
        # the great-circle arc from u to d (the slew's path) keeps the pinned signs all the way
        angle = math.acos(float(np.clip(u @ d, -1.0, 1.0)))
        for s in np.linspace(0.0, 1.0, 21):
            v = math.sin((1 - s) * angle) * u + math.sin(s * angle) * d
            assert np.array_equal(plan.signs_at(HOVER_N * v / np.linalg.norm(v)), signs)


def test_attitude_with_direction_up_points_it_up_by_the_least_rotation():
    rng = np.random.default_rng(2)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        target = attitude_with_direction_up(q, d)
        assert quat_to_matrix(target) @ d == pytest.approx(UP, abs=1e-12)
        least = math.acos(float(np.clip((quat_to_matrix(q) @ d) @ UP, -1.0, 1.0)))
        assert rotation_angle(q, target) == pytest.approx(least, abs=1e-9)


def test_reference_is_the_trajectory_until_engaged_then_slews_smoothly_to_the_plan_and_holds():
    base = make_scenario("figure8")
    reference = FaultAttitudeReference(base, VEHICLE)
    for t in (0.0, 4.9):
        a, b = reference.sample(t), base.sample(t)
        assert np.array_equal(a.quaternion, b.quaternion) and np.array_equal(a.position_m, b.position_m)
    t0 = 5.04
    engaged = reference.engage(t0, 4)
    start, base0 = reference.sample(t0), base.sample(t0)
    assert rotation_angle(start.quaternion, base0.quaternion) < 1e-12
    assert start.angular_velocity_rad_s == pytest.approx(base0.angular_velocity_rad_s, abs=1e-12)
    # the body rate is the one eq. 50 gives for the reference's own attitude
    for t in np.linspace(t0 + 0.05, t0 + engaged["slew_s"] - 0.05, 7):
        h = 1e-5
        q1, q2 = reference.sample(t - h).quaternion, reference.sample(t + h).quaternion
        numeric = quat_log(quat_multiply(quat_conjugate(q1), q2)) / (2 * h)
        assert reference.sample(t).angular_velocity_rad_s == pytest.approx(numeric, abs=1e-6)
    # then at rest with the planned direction up, the position the figure's own
    end = reference.sample(t0 + engaged["slew_s"] + 1.0)
    assert np.allclose(end.angular_velocity_rad_s, 0.0) and np.allclose(end.angular_acceleration_rad_s2, 0.0)
    assert quat_to_matrix(end.quaternion) @ engaged["direction_body"] == pytest.approx(UP, abs=1e-9)
    assert np.array_equal(end.position_m, base.sample(t0 + engaged["slew_s"] + 1.0).position_m)
    assert reference.engage(9.0, 2) is engaged        # once only


@pytest.mark.parametrize("call, named", [
    (lambda: reduced_set_rows(VEHICLE, 9), "[1, 8]"),
    (lambda: reduced_set_rows(VEHICLE, 0), "[1, 8]"),
    (lambda: fault_attitude_plan(VEHICLE, 3, thrust_N=-1.0), "(0, inf) N"),
    (lambda: fault_attitude_plan(VEHICLE, 3, thrust_span=1.5), "[0, 1)"),
    (lambda: FaultAttitudeParams(slew_rate_rad_s=0.0), "[0.05, 10] rad/s"),
    (lambda: FaultAttitudeParams(min_slew_s=-1.0), "(0, 30] s"),
    (lambda: sphere_directions(2), ">= 4"),
])
def test_bad_input_is_refused_naming_the_value_and_the_allowed_range(call, named):
    with pytest.raises(ValueError) as error:
        call()
    assert named in str(error.value)


# -- hover-attitudes with a rotor failed --------------------------------------------------------------------
MASS, G = VEHICLE.body.mass_kg, VEHICLE.body.gravity_m_s2


def _way(plan, q_from, q_to, count=200):
    """The pinned thrusts and margins along the shortest rotation, densely (an independent walk of the way)."""
    rotation = quat_log(quat_multiply(quat_conjugate(q_from), q_to))
    out = []
    for s in np.linspace(0.0, 1.0, count + 1):
        q = quat_multiply(q_from, quat_exp(s * rotation))
        force = MASS * G * quat_to_matrix(q).T @ UP
        out.append((plan.rows.pinned_thrust(force)[0], force))
    return out


def test_hover_attitude_verdicts_accept_only_ways_that_keep_the_pinned_rotors_and_say_why_not():
    from omni_model.fault_attitude import hover_attitude_verdict

    plan = fault_attitude_plan(VEHICLE, 3)
    start = attitude_with_direction_up(np.array([1.0, 0.0, 0.0, 0.0]), plan.directions[0])
    rng = np.random.default_rng(4)
    reasons = set()
    accepted = 0
    for index in range(60):
        target = random_quaternion(rng)
        verdict = hover_attitude_verdict(plan, start, target, MASS, G, 0.1, index)
        way = _way(plan, start, target)
        signs = np.sign(way[0][0])
        # what a dense walk of the way finds: a reversal, the f_min hole or f_max of a pinned rotor
        broken = any(np.any(x * signs < 0.0) or np.any(np.abs(x) < F_MIN) or np.any(np.abs(x) > F_MAX)
                     for x, _ in way[1:])
        if verdict.accepted:
            accepted += 1
            assert not broken, index
            assert verdict.margin_N_m >= 0.1 and verdict.reason == ""
        else:
            assert verdict.reason
            reasons.add(verdict.reason.split(" ")[2] if verdict.reason.startswith("rotor") else "margin")
    assert accepted >= 1 and len(reasons) >= 2, reasons


def test_hover_attitudes_with_rotor_1_stopped_hold_the_planned_attitude_and_decline_the_others():
    from omni_harness.runner import SimConfig, run

    m = run(SimConfig(scenario="hover-attitudes", profile="paper", faults=("rotor:1:stop@3.5",),
                      fault_detection="esc", duration_s=40.0)).metrics
    assert not m["diverged"], m.get("divergence_reason")
    assert m["max_position_error_after_fault_m"] < 0.15          # measured 0.10 m
    declined = m["fault_attitudes_declined"]
    assert len(declined) >= 3 and all(d["reason"] for d in declined)


def test_the_fault_turn_starts_lookahead_and_two_periods_after_the_detection_on_the_setpoint_grid():
    from omni_model.fault_attitude import fault_turn_index

    period_ns = 20_000_000
    # 1.018 + 0.1 + 0.04 = 1.158 s: the next stamp of the 50 Hz grid, 1.16 s
    assert fault_turn_index(1.018, 0.1, period_ns) == 58
    # a time on the grid is its own stamp: 1.04 + 0.1 + 0.04 = 1.18 s
    assert fault_turn_index(1.04, 0.1, period_ns) == 59
    for detected_s in (0.0, 0.123, 5.026, 99.999):
        index = fault_turn_index(detected_s, 0.25, period_ns)
        turn_s = index * period_ns * 1e-9
        assert detected_s + 0.25 + 0.04 - 1e-9 <= turn_s < detected_s + 0.25 + 0.06
