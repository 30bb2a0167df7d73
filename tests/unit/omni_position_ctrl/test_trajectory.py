"""Scenario trajectories: analytic derivatives, and the shapes seed 000 §VI and seed 003 §V describe."""

import math

import numpy as np
import pytest

from omni_model.rotation import quat_conjugate, quat_log, quat_multiply, rotation_angle
from omni_position_ctrl.trajectory import SCENARIOS, FigureEight, make_scenario

DT = 1e-3


def _samples(trajectory, t0=0.0, t1=None):
    t1 = trajectory.duration_s if t1 is None else t1
    times = np.arange(t0, t1, DT)
    refs = [trajectory.sample(t) for t in times]
    arrays = {name: np.array([getattr(r, name) for r in refs]) for name in (
        "position_m", "velocity_m_s", "acceleration_m_s2", "quaternion", "angular_velocity_rad_s",
        "angular_acceleration_rad_s2")}
    return times, arrays


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_scenario_has_consistent_analytic_derivatives(name):
    options = {"count": 3} if name == "hover-attitudes" else {}
    trajectory = make_scenario(name, **options)
    _, s = _samples(trajectory, 0.0, min(trajectory.duration_s, 12.0))
    assert all(np.all(np.isfinite(v)) for v in s.values())
    assert np.allclose(np.linalg.norm(s["quaternion"], axis=1), 1.0)
    # v = p', a = v' (central differences, interior points).
    assert np.max(np.abs(np.gradient(s["position_m"], DT, axis=0) - s["velocity_m_s"])[2:-2]) < 1e-4
    assert np.max(np.abs(np.gradient(s["velocity_m_s"], DT, axis=0) - s["acceleration_m_s2"])[2:-2]) < 2e-3
    # omega satisfies eq. 50: q(t + dt) = q(t) (x) exp(omega dt) to first order; omega_dot = omega'.
    q = s["quaternion"]
    rates = np.array([quat_log(quat_multiply(quat_conjugate(q[k]), q[k + 1])) / DT for k in range(len(q) - 1)])
    mid = 0.5 * (s["angular_velocity_rad_s"][1:] + s["angular_velocity_rad_s"][:-1])
    assert np.max(np.abs(rates - mid)) < 1e-5
    w_dot = np.gradient(s["angular_velocity_rad_s"], DT, axis=0)
    assert np.max(np.abs(w_dot - s["angular_acceleration_rad_s2"])[2:-2]) < 2e-3


def test_unknown_scenario_lists_the_valid_ones():
    with pytest.raises(ValueError, match="valid: hover, hover-attitudes, figure8, flip-x, lee-circle"):
        make_scenario("figure9")


def test_figure8_matches_section_vi_c():
    traj = FigureEight()
    assert traj.loop_s == pytest.approx(15.71, abs=5e-3)
    times, s = _samples(traj)
    p, v, a = s["position_m"], s["velocity_m_s"], s["acceleration_m_s2"]
    assert np.all(p[:, 1] == 0.0) and np.all(v[:, 1] == 0.0)  # the inertial xz plane
    # Starts and ends at rest, on the centre of the figure.
    assert np.linalg.norm(v[0]) == 0.0 and np.linalg.norm(v[-1]) < 1e-9
    assert p[0] == pytest.approx(traj.centre)
    # Cruise: about 1 m/s.
    cruise = (times > traj.warp.lead_s + traj.warp.ramp_s + 0.1) & (times < traj.warp.end_s - traj.warp.ramp_s - 0.1)
    speed = np.linalg.norm(v[cruise], axis=1)
    assert 0.98 < speed.min() and speed.max() < 1.02
    # Two arcs of radius 1.2 m around (+-d, centre): a quarter of the loop is exactly on each circle.
    rel = p[cruise][:, [0, 2]] - traj.centre[[0, 2]]
    on_right = np.abs(np.linalg.norm(rel - [traj.d, 0.0], axis=1) - 1.2) < 1e-9
    on_left = np.abs(np.linalg.norm(rel + [traj.d, 0.0], axis=1) - 1.2) < 1e-9
    assert on_right.mean() > 0.3 and on_left.mean() > 0.3
    # Continuous nominal thrust m (a + g): no jump of acceleration between consecutive ms (C2 joins).
    assert np.max(np.linalg.norm(np.diff(a, axis=0), axis=1)) < 5e-3
    # Rotation about the body axis (sqrt2, sqrt3, -1)/sqrt6 at 0.4 rad/s: one full turn per loop.
    w = s["angular_velocity_rad_s"][cruise]
    axis = np.array([math.sqrt(2), math.sqrt(3), -1.0]) / math.sqrt(6)
    assert w == pytest.approx(np.outer(np.full(len(w), 0.4), axis))
    end = traj.sample(traj.duration_s)
    assert rotation_angle(end.quaternion, s["quaternion"][0]) < 1e-6  # 0.4 rad/s * 5 pi s = 2 pi


def test_flip_x_rotates_by_pi_about_body_x_at_0_6_rad_s_in_place():
    traj = make_scenario("flip-x")
    times, s = _samples(traj)
    assert np.all(s["position_m"] == s["position_m"][0]) and np.all(s["velocity_m_s"] == 0.0)
    w = s["angular_velocity_rad_s"]
    assert np.all(w[:, 1:] == 0.0) and w[:, 0].max() == pytest.approx(0.6)
    assert np.all(w[times < 1.0] == 0.0)  # Fig. 17: the rotation starts at t = 1 s
    final = traj.sample(traj.duration_s).quaternion
    assert rotation_angle(final, s["quaternion"][0]) == pytest.approx(math.pi, abs=1e-9)
    assert np.sum(w[:, 0]) * DT == pytest.approx(math.pi, abs=2e-3)


def test_hover_attitudes_are_seedable_shortest_and_held():
    a = make_scenario("hover-attitudes", seed=3, count=8)
    b = make_scenario("hover-attitudes", seed=3, count=8)
    c = make_scenario("hover-attitudes", seed=4, count=8)
    assert all(np.array_equal(x, y) for x, y in zip(a.attitudes, b.attitudes))
    assert not all(np.array_equal(x, y) for x, y in zip(a.attitudes, c.attitudes))
    assert len(make_scenario("hover-attitudes").attitudes) == 100
    for seg, target in zip(a.segments, a.attitudes):
        assert seg.angle_rad <= math.pi + 1e-12  # the shortest rotation
        held = a.sample(seg.start_s + seg.rotate_s + 0.5 * seg.hold_s)
        # Equal to the target up to the rounding of one log/exp pair per segment (~1e-15 rad).
        assert rotation_angle(held.quaternion, target) < 1e-12
        assert np.all(held.angular_velocity_rad_s == 0.0)
        # In place: the position reference never moves.
        mid = a.sample(seg.start_s + 0.5 * seg.rotate_s)
        assert np.array_equal(mid.position_m, a.position) and np.all(mid.velocity_m_s == 0.0)


def test_hover_attitudes_turn_at_a_capped_rate_with_smooth_angular_acceleration():
    # The default angle profile: quintic ramps (1 s) to a 0.4 rad/s cruise rate and back, so the body
    # rate never exceeds 0.4 rad/s and omega_dot (the nominal torque) is continuous with continuous slope.
    traj = make_scenario("hover-attitudes", seed=1, count=3)
    assert traj.profile == "cruise"
    times, s = _samples(traj)
    rate = np.linalg.norm(s["angular_velocity_rad_s"], axis=1)
    acc = np.linalg.norm(s["angular_acceleration_rad_s2"], axis=1)
    assert rate.max() == pytest.approx(0.4, abs=1e-9)
    assert acc.max() == pytest.approx(1.875 * 0.4, rel=1e-3)   # S'(1/2) peak / ramp_s
    assert np.max(np.abs(np.diff(s["angular_acceleration_rad_s2"], axis=0))) < 1e-2  # no torque steps
    for seg in traj.segments:
        assert seg.rotate_s == pytest.approx(max(seg.angle_rad / 0.4 + 1.0, 2.0))
        mid = (times > seg.start_s + 1.0) & (times < seg.start_s + seg.rotate_s - 1.0)
        if seg.angle_rad > 0.4:
            assert rate[mid] == pytest.approx(np.full(mid.sum(), 0.4))  # cruising
    # Angles the two ramps cover at a lower rate: two ramps at angle / ramp_s, no cruise.
    short = make_scenario("hover-attitudes", seed=1, count=2, peak_rate_rad_s=5.0)
    for seg in short.segments:
        assert seg.rotate_s == pytest.approx(2.0)
        mid = short.sample(seg.start_s + 1.0)
        assert np.linalg.norm(mid.angular_velocity_rad_s) == pytest.approx(seg.angle_rad / 1.0)
        end = short.sample(seg.start_s + 2.0)
        assert np.all(end.angular_velocity_rad_s == 0.0)
    # About 20 % longer than the minimum-jerk profile at a 0.8 rad/s peak (the scenario before the cap).
    jerk = make_scenario("hover-attitudes", seed=1, profile="minimum-jerk", peak_rate_rad_s=0.8)
    cruise = make_scenario("hover-attitudes", seed=1)
    assert 1.1 < cruise.duration_s / jerk.duration_s < 1.3
    assert all(np.array_equal(x, y) for x, y in zip(cruise.attitudes, jerk.attitudes))


def test_hover_attitudes_minimum_jerk_profile_peaks_at_mid_rotation():
    traj = make_scenario("hover-attitudes", seed=2, count=3, profile="minimum-jerk", peak_rate_rad_s=0.8)
    times, s = _samples(traj)
    rate = np.linalg.norm(s["angular_velocity_rad_s"], axis=1)
    for seg in traj.segments:
        assert seg.rotate_s == pytest.approx(max(1.0, 1.875 * seg.angle_rad / 0.8))
        mid = traj.sample(seg.start_s + 0.5 * seg.rotate_s)
        assert np.linalg.norm(mid.angular_velocity_rad_s) == pytest.approx(1.875 * seg.angle_rad / seg.rotate_s)
    assert rate.max() <= 0.8 + 1e-9


def test_hover_attitudes_bad_options_name_the_value():
    with pytest.raises(ValueError, match="profile = 'bang-bang'; valid: cruise, minimum-jerk"):
        make_scenario("hover-attitudes", profile="bang-bang")
    with pytest.raises(ValueError, match="ramp_s = 0"):
        make_scenario("hover-attitudes", ramp_s=0)


def test_lee_circle_is_seed_003_section_v():
    traj = make_scenario("lee-circle")
    assert traj.vehicle_file == "hexarotor_lee.yaml" and traj.default_law == "geometric"
    times, s = _samples(traj)
    cruise = (times > 3.5) & (times < traj.duration_s - 3.5)
    p = s["position_m"][cruise]
    assert np.linalg.norm(p[:, :2], axis=1) == pytest.approx(np.ones(len(p)))  # radius 1 m
    assert np.all(p[:, 2] == 1.0)  # height 1 m
    v = s["velocity_m_s"][cruise]
    assert np.all(p[:, 0] * v[:, 1] - p[:, 1] * v[:, 0] > 0)  # counter-clockwise
    assert s["angular_velocity_rad_s"][cruise] == pytest.approx(np.tile([1.0, 0.0, 0.0], (len(p), 1)))
    abrupt = make_scenario("lee-circle", abrupt=True)
    assert np.all(abrupt.start_state().position_m == 0.0)  # seed 003: p(0) = 0, R(0) = I
