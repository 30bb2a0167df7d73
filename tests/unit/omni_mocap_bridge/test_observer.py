"""The Luenberger observer and latency prediction (seed 000 §VI-A) and the simulated sensors (omni_sim.sensors)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omni_model import params_file
from omni_model.rotation import quat_exp, quat_multiply, quat_normalize, quat_to_matrix, rotation_angle
from omni_mocap_bridge.observer import LuenbergerObserver, ObserverParams, load_observer_params
from omni_sim.sensors import BufferedNormals, Gyro, MocapSensor

MASS_KG = 0.892  # Table I
G = 9.81
LATENCY_S = 0.039  # §VI-A closed-loop latency
MOCAP_HZ = 200.0  # §VI-A
CONTROL_HZ = 50.0  # §VI-A off-board controllers
MOCAP_DELAY_S = 0.010  # transport delay of a pose, bridged by its capture stamp
RADIUS_M = 1.0
CIRCLE_RATE_RAD_S = 1.0  # 1 m/s on the circle, like §VI-C's figure of eight
SPIN_AXIS = np.array([math.sqrt(2.0), math.sqrt(3.0), -1.0]) / math.sqrt(6.0)  # §VI-C body axis
SPIN_RATE_RAD_S = 0.4


def truth(t: float):
    """Analytic trajectory: a horizontal circle while rotating about a body axis at a constant rate."""
    c, s = math.cos(CIRCLE_RATE_RAD_S * t), math.sin(CIRCLE_RATE_RAD_S * t)
    p = np.array([RADIUS_M * c, RADIUS_M * s, 1.0])
    v = RADIUS_M * CIRCLE_RATE_RAD_S * np.array([-s, c, 0.0])
    a = -RADIUS_M * CIRCLE_RATE_RAD_S**2 * np.array([c, s, 0.0])
    omega = SPIN_RATE_RAD_S * SPIN_AXIS
    q = quat_normalize(quat_multiply(quat_exp(np.array([0.3, -0.2, 0.5])), quat_exp(omega * t)))
    thrust_body = quat_to_matrix(q).T @ (MASS_KG * (a - np.array([0.0, 0.0, -G])))
    return p, v, q, omega, thrust_body


def fly(observer, sensor, duration_s, dt=0.001, on_control=None):
    """Feed poses (as delivered) and commands (sent at 50 Hz, acting LATENCY_S later) to the observer."""
    steps = int(round(duration_s / dt))
    control_every = int(round(1.0 / (CONTROL_HZ * dt)))
    for k in range(steps + 1):
        t = k * dt
        p, _, q, _, _ = truth(t)
        for sample in sensor.poll(t, p, q):
            observer.update_pose(sample.capture_time_s, sample.position_m, sample.quaternion)
        if k % control_every == 0:
            # the command sent now is the one the vehicle needs when it acts, LATENCY_S from now
            _, _, _, omega, thrust = truth(t + LATENCY_S)
            observer.record_command(t, thrust, omega)
            if on_control is not None and observer.initialized:
                on_control(t)


def test_prediction_matches_the_truth_better_than_the_raw_estimate():
    observer = LuenbergerObserver(ObserverParams(prediction_horizon_s=LATENCY_S), MASS_KG, G)
    sensor = MocapSensor(MOCAP_HZ, 0.0005, 0.002, MOCAP_DELAY_S, np.random.default_rng(7))
    errors = {"pred_p": [], "raw_p": [], "pred_q": [], "raw_q": [], "pred_v": []}

    def compare(t):
        if t < 1.0:
            return  # initial convergence
        p, v, q, _, _ = truth(t + LATENCY_S)
        predicted = observer.predict(t)
        raw = observer.raw_estimate()
        errors["pred_p"].append(np.linalg.norm(predicted.position_m - p))
        errors["raw_p"].append(np.linalg.norm(raw.position_m - p))
        errors["pred_v"].append(np.linalg.norm(predicted.velocity_m_s - v))
        errors["pred_q"].append(rotation_angle(predicted.quaternion, q))
        errors["raw_q"].append(rotation_angle(raw.quaternion, q))

    fly(observer, sensor, 4.0, on_control=compare)
    rms = {key: float(np.sqrt(np.mean(np.square(value)))) for key, value in errors.items()}
    # the raw estimate lags by the pose delay plus the horizon: ~5 cm at 1 m/s
    assert rms["raw_p"] > 0.04
    assert rms["pred_p"] < 0.1 * rms["raw_p"]
    assert rms["pred_p"] < 0.003
    assert rms["pred_q"] < 0.3 * rms["raw_q"]
    assert rms["pred_v"] < 0.05
    assert observer.rejected_poses == 0


def test_dropout_coasts_flags_stale_and_recovers():
    params = ObserverParams(prediction_horizon_s=LATENCY_S, stale_after_s=0.1)
    observer = LuenbergerObserver(params, MASS_KG, G)
    sensor = MocapSensor(MOCAP_HZ, 0.0005, 0.002, 0.0, np.random.default_rng(11), dropouts=[(2.0, 2.5)])
    log = []

    def check(t):
        estimate = observer.estimate(t)
        assert estimate.is_finite()
        p, _, q, _, _ = truth(t)
        log.append((t, observer.is_stale(t), np.linalg.norm(estimate.position_m - p),
                    rotation_angle(estimate.quaternion, q)))

    fly(observer, sensor, 3.5, on_control=check)
    stale = {round(t, 3): s for t, s, _, _ in log}
    assert not stale[1.9] and not stale[2.08]
    assert stale[2.12] and stale[2.48]
    assert not stale[2.52]
    during = [e for t, _, e, _ in log if 2.0 <= t < 2.5]
    after = [(e, a) for t, _, e, a in log if t >= 3.0]
    assert max(during) < 0.02  # coasting on the commanded model
    assert max(e for e, _ in after) < 0.003 and max(a for _, a in after) < 0.01


def test_non_finite_and_stale_poses_are_rejected_without_corrupting_the_state():
    observer = LuenbergerObserver(ObserverParams(), MASS_KG, G)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    assert observer.update_pose(0.0, [0.0, 0.0, 1.0], q)
    assert observer.update_pose(0.005, [0.0, 0.0, 1.0], q)
    before = observer.raw_estimate()
    assert not observer.update_pose(0.010, [float("nan"), 0.0, 1.0], q)
    assert not observer.update_pose(0.010, [0.0, 0.0, 1.0], [float("inf"), 0, 0, 0])
    assert not observer.update_pose(0.010, [0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0])
    assert not observer.update_pose(0.004, [5.0, 0.0, 1.0], q)  # older than the last pose
    assert not observer.record_command(0.01, [0.0, float("nan"), 8.0], [0, 0, 0])
    assert observer.rejected_poses == 4 and observer.rejected_commands == 1
    after = observer.raw_estimate()
    np.testing.assert_array_equal(before.position_m, after.position_m)
    np.testing.assert_array_equal(before.quaternion, after.quaternion)
    assert observer.estimate_time_s == 0.005


def test_quaternion_sign_of_the_pose_does_not_matter():
    observer = LuenbergerObserver(ObserverParams(), MASS_KG, G)
    q = quat_exp(np.array([0.0, 0.0, 3.0]))  # close to pi: the two signs are far apart as 4-vectors
    for k in range(20):
        observer.update_pose(k / MOCAP_HZ, [0.0, 0.0, 1.0], q if k % 2 else -q)
        assert rotation_angle(observer.raw_estimate().quaternion, q) < 1e-9
    assert np.linalg.norm(observer.raw_estimate().angular_velocity_rad_s) < 1e-6


def test_error_decays_at_the_configured_bandwidth():
    bandwidth = 20.0
    observer = LuenbergerObserver(ObserverParams(position_bandwidth_rad_s=bandwidth,
                                                 attitude_bandwidth_rad_s=bandwidth), MASS_KG, G)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    observer.update_pose(0.0, [0.1, 0.0, 1.0], quat_exp(np.array([0.1, 0.0, 0.0])))  # wrong first pose
    errors = {}
    for k in range(1, 201):
        t = k / MOCAP_HZ
        observer.update_pose(t, [0.0, 0.0, 1.0], q)
        errors[k] = (abs(observer.raw_estimate().position_m[0]), rotation_angle(observer.raw_estimate().quaternion, q))
    # the error dynamics of the sampled double integrator: e_k+1 = (I - L C) A e_k with a double pole at exp(-w T)
    period = 1.0 / MOCAP_HZ
    z = math.exp(-bandwidth * period)
    l1, l2 = 1.0 - z * z, (1.0 - z) ** 2 / period
    m = (np.eye(2) - np.outer([l1, l2], [1.0, 0.0])) @ np.array([[1.0, period], [0.0, 1.0]])
    np.testing.assert_allclose(np.linalg.eigvals(m), [z, z], atol=1e-6)
    e = np.array([0.1, 0.0])
    for k in range(1, 201):
        e = m @ e
        assert errors[k][0] == pytest.approx(abs(e[0]), abs=1e-12)
        assert errors[k][1] == pytest.approx(abs(e[0]), rel=0.05, abs=1e-5)  # small-angle attitude, same poles
    assert errors[200][0] < 1e-4 * 0.1  # converged after 1 s, but not deadbeat:
    assert max(errors[k][0] for k in range(20, 40)) > 1e-3 * 0.1


def test_observer_before_any_pose_is_stale_and_says_so():
    observer = LuenbergerObserver(ObserverParams(), MASS_KG, G)
    assert observer.is_stale(0.0) and not observer.initialized
    with pytest.raises(RuntimeError, match="no pose"):
        observer.predict(0.0)


def test_shipped_observer_params_use_the_paper_latency():
    assert load_observer_params(params_file("sim.yaml")).prediction_horizon_s == LATENCY_S
    with pytest.raises(ValueError, match="prediction_horizon_s"):
        ObserverParams(prediction_horizon_s=-0.01)


# ----------------------------------------------------------------------------- sensors
def test_mocap_is_200_hz_delayed_and_deterministic_given_the_seed():
    def samples(seed):
        sensor = MocapSensor(MOCAP_HZ, 0.001, 0.003, 0.012, np.random.default_rng(seed))
        out = []
        for k in range(10001):
            t = k * 1e-4
            p, _, q, _, _ = truth(t)
            for sample in sensor.poll(t, p, q):
                out.append((t, sample))
        return out

    first, again, other = samples(1), samples(1), samples(2)
    assert len(first) == pytest.approx(MOCAP_HZ * (1.0 - 0.012), abs=2)
    assert all(t - s.capture_time_s == pytest.approx(0.012, abs=1.1e-4) for t, s in first)
    for (_, a), (_, b) in zip(first, again):
        np.testing.assert_array_equal(a.position_m, b.position_m)
        np.testing.assert_array_equal(a.quaternion, b.quaternion)
    assert not np.array_equal(first[0][1].position_m, other[0][1].position_m)
    position_noise = np.array([s.position_m - truth(s.capture_time_s)[0] for _, s in first])
    assert np.std(position_noise) == pytest.approx(0.001, rel=0.15)
    angles = [rotation_angle(s.quaternion, truth(s.capture_time_s)[2]) for _, s in first]
    assert np.sqrt(np.mean(np.square(angles))) == pytest.approx(0.003 * math.sqrt(3.0), rel=0.15)


def test_gyro_bias_noise_and_rate():
    gyro = Gyro(1000.0, 0.01, (0.02, -0.01, 0.0), np.random.default_rng(5))
    readings = [r for k in range(20000) if (r := gyro.poll(k * 1e-4, np.array([1.0, 0.0, -1.0]))) is not None]
    assert len(readings) == 2000
    readings = np.array(readings)
    np.testing.assert_allclose(readings.mean(axis=0), [1.02, -0.01, -1.0], atol=0.002)
    assert readings.std(axis=0) == pytest.approx([0.01] * 3, rel=0.1)
    again = Gyro(1000.0, 0.01, (0.02, -0.01, 0.0), np.random.default_rng(5))
    np.testing.assert_array_equal(again.measure(np.array([1.0, 0.0, -1.0])), readings[0])


def test_sensors_sharing_buffered_normals_get_the_numbers_they_would_draw_themselves():
    """The runner's block-drawn noise (BufferedNormals) is the same noise, sample for sample."""
    def readings(rng):
        mocap = MocapSensor(MOCAP_HZ, 3e-4, 2e-3, 0.0, rng)
        gyro = Gyro(500.0, 5e-3, rng=rng)
        out = []
        for k in range(3000):  # 2 ms ticks: gyro every tick, mocap every 5 ms; crosses several blocks
            t = 0.002 * k
            p, _, q, w, _ = truth(t)
            out.append(gyro.measure(w))
            out.extend(np.concatenate((s.position_m, s.quaternion)) for s in mocap.poll(t, p, q))
        return out

    direct = readings(np.random.default_rng(9))
    buffered = readings(BufferedNormals(np.random.default_rng(9), block=50))
    assert len(direct) == len(buffered) > 3000
    for a, b in zip(direct, buffered):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="block"):
        BufferedNormals(np.random.default_rng(0), block=0)
