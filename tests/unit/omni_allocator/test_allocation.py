"""Control allocation (seed 000 §V-E, eq. 69-79; saturation §V-G; Fig. 17 behaviour)."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from omni_allocator.allocation import AllocationResult, AllocatorParams, ControlAllocator
from omni_allocator.bench import _pattern_intervals, random_attainable_wrench, reference_allocate
from omni_model import ParameterError, load_vehicle, params_file
from omni_model.rotation import quat_from_axis_angle, quat_to_matrix

F_MIN_N = 0.15          # Table I
F_MAX_N = 6.25          # Table I
C_F = 4.721e-6          # Table II, N/(rad/s)^2
EPSILON = 0.95          # Table IV
TAU_HYST_S = 0.75       # Table IV
DT_S = 0.002            # 500 Hz rate loop (§VI-A)
TOL = 1e-9


@pytest.fixture(scope="module")
def cube():
    return load_vehicle(params_file("vehicle.yaml"))


@pytest.fixture(scope="module")
def hexa():
    return load_vehicle(params_file("hexarotor_lee.yaml"))


def cost(f, f_rot, eps=EPSILON):
    f = np.asarray(f)
    return float(np.sum((1 - eps) * np.abs(f) ** 1.5 + eps * (f - f_rot) ** 2))


class SignBook:
    """The test's own record of commanded directions and reversal times (not the allocator's)."""

    def __init__(self, n):
        self.sign = [0.0] * n
        self.reversal = [-math.inf] * n

    def start(self, f_rot):
        if all(s == 0.0 for s in self.sign):
            self.sign = [1.0 if f > 0 else (-1.0 if f < 0 else 0.0) for f in f_rot]

    def record(self, thrust, t):
        reversed_now = []
        for i, f in enumerate(thrust):
            s = 1.0 if f > 0 else -1.0
            if s != self.sign[i]:
                if self.sign[i] != 0.0:
                    self.reversal[i] = t
                    reversed_now.append(i)
                self.sign[i] = s
        return reversed_now


def test_vehicle_has_the_paper_values(cube):
    assert cube.rotor.f_min_N == F_MIN_N and cube.rotor.f_max_N == F_MAX_N
    assert cube.null_space_groups == ((0, 1, 2, 3), (4, 5, 6, 7))


def test_attainable_commands_are_feasible_and_exact(cube):
    rng = np.random.default_rng(1)
    allocator = ControlAllocator(cube)
    b = np.asarray(cube.wrench_map)
    f_rot = np.zeros(8)
    for k in range(3000):
        wrench = random_attainable_wrench(cube, rng)
        result = allocator.allocate(wrench, f_rot, k * DT_S)
        assert isinstance(result, AllocationResult)
        assert not result.saturated and result.scale == 1.0
        magnitude = np.abs(result.rotor_thrust)
        assert np.all(magnitude >= F_MIN_N - TOL) and np.all(magnitude <= F_MAX_N + TOL)
        np.testing.assert_allclose(b @ result.rotor_thrust, wrench, rtol=0, atol=TOL)
        np.testing.assert_allclose(result.wrench, wrench, rtol=0, atol=TOL)
        # Eq. 72: thrusts = B^+ v + phi_1 eta_1 + phi_2 eta_2.
        base = np.asarray(cube.wrench_map_pinv) @ wrench
        np.testing.assert_allclose(result.rotor_thrust, base + np.repeat(result.bias, 4), atol=1e-12)
        f_rot = result.rotor_thrust


@pytest.mark.parametrize("power_constraint", [True, False])
def test_equals_generic_optimum_of_eq71_with_hysteresis(cube, power_constraint):
    """Thousands of random commands at 500 Hz with feedback: hysteresis locks and tau shrinking occur."""
    rng = np.random.default_rng(7 if power_constraint else 8)
    allocator = ControlAllocator(cube, power_constraint=power_constraint)
    book = SignBook(8)
    f_rot = rng.uniform(-3, 3, 8)
    shrunk = locked = 0
    for k in range(600):
        t = k * DT_S
        wrench = random_attainable_wrench(cube, rng)
        book.start(f_rot)
        reference, biases, tau_ref = reference_allocate(
            cube, wrench, f_rot, book.sign, book.reversal, t, TAU_HYST_S, EPSILON, power_constraint)
        result = allocator.allocate(wrench, f_rot, t)
        ours = cost(result.rotor_thrust, f_rot)
        best = cost(reference, f_rot)
        assert ours <= best * (1 + 1e-9) + 1e-12, (k, ours, best)
        assert ours >= best * (1 - 1e-9) - 1e-12, (k, ours, best)
        np.testing.assert_allclose(result.bias, biases, atol=1e-6)
        assert result.hysteresis_s == pytest.approx(tau_ref, abs=1e-12)
        shrunk += result.hysteresis_s < TAU_HYST_S
        locked += bool(result.reversal_locked.any())
        book.record(result.rotor_thrust, t)
        f_rot = result.rotor_thrust
    # The stream must have exercised both the locks and the shrinking.
    assert locked > 100 and shrunk > 100


def test_no_feasible_point_of_a_dense_null_space_grid_is_better(cube):
    """Independent of the group decomposition: grid over the 2-D null space (orthonormal basis)."""
    rng = np.random.default_rng(3)
    allocator = ControlAllocator(cube, power_constraint=False)
    basis = np.asarray(cube.null_space)
    pinv = np.linalg.pinv(np.asarray(cube.wrench_map))
    axis = np.linspace(-16.0, 16.0, 641)
    z1, z2 = np.meshgrid(axis, axis, indexing="ij")
    z = np.stack([z1.ravel(), z2.ravel()])
    for k in range(6):
        allocator.reset()
        wrench = random_attainable_wrench(cube, rng)
        f_rot = rng.uniform(-4, 4, 8)
        result = allocator.allocate(wrench, f_rot, 0.0)
        f = (pinv @ wrench)[:, None] + basis @ z
        magnitude = np.abs(f)
        feasible = np.all((magnitude >= F_MIN_N) & (magnitude <= F_MAX_N), axis=0)
        costs = np.sum((1 - EPSILON) * magnitude ** 1.5 + EPSILON * (f - f_rot[:, None]) ** 2, axis=0)
        grid_best = float(np.min(costs[feasible]))
        ours = cost(result.rotor_thrust, f_rot)
        assert ours <= grid_best + 1e-12
        assert grid_best - ours < 0.05 * ours   # the grid is fine enough to come close


def flip_about_x(vehicle, allocator, duration_s=math.pi / 0.6, rate_rad_s=0.6):
    """Fig. 17: rotate about body x at 0.6 rad/s while producing m g upward in world; feed thrusts back."""
    mg = vehicle.mass_kg * vehicle.body.gravity_m_s2
    f_rot = np.zeros(8)
    steps = int(round(duration_s / DT_S))
    out = []
    for k in range(steps + 1):
        t = k * DT_S
        r_bw = quat_to_matrix(quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), rate_rad_s * t))
        wrench = np.concatenate([r_bw.T @ np.array([0.0, 0.0, mg]), np.zeros(3)])
        result = allocator.allocate(wrench, f_rot, t)
        out.append((t, wrench, f_rot, result))
        f_rot = result.rotor_thrust
    return out


def test_bias_jumps_by_two_fmin_when_reversal_is_cheaper(cube):
    allocator = ControlAllocator(cube)
    run = flip_about_x(cube, allocator)
    bias = np.array([r.bias for _, _, _, r in run])
    thrust = np.array([r.rotor_thrust for _, _, _, r in run])
    step = np.diff(bias, axis=0)
    jumps = np.argwhere(np.abs(step) > F_MIN_N)
    assert len(jumps) >= 2                        # rotors do get reversed during the half turn
    for k, group in jumps:
        assert abs(abs(step[k, group]) - 2 * F_MIN_N) < 0.03, step[k, group]
        # The jump is a reversal: one rotor of that group goes from +-f_min to -+f_min.
        rotors = np.arange(4) + 4 * group
        flipped = rotors[np.sign(thrust[k, rotors]) != np.sign(thrust[k + 1, rotors])]
        assert len(flipped) == 1
        assert abs(abs(thrust[k, flipped[0]]) - F_MIN_N) < 0.03
        assert abs(abs(thrust[k + 1, flipped[0]]) - F_MIN_N) < 0.03
    # Between jumps the bias moves smoothly (the eq. 70 damping), never by more than f_min/10 per step.
    smooth = np.abs(step) <= F_MIN_N
    assert np.max(np.abs(step[smooth])) < 0.1 * F_MIN_N
    # Eq. 78 is what enables the jump: without it the bias keeps riding the f_min boundary longer.
    plain = flip_about_x(cube, ControlAllocator(cube, power_constraint=False))
    power = lambda rows: sum(float(np.sum(np.abs(r.rotor_thrust) ** 1.5)) for _, _, _, r in rows)  # noqa: E731
    assert power(run) < power(plain)


def test_no_rotor_reverses_twice_within_tau_hyst_in_the_flip(cube):
    allocator = ControlAllocator(cube)
    run = flip_about_x(cube, allocator, duration_s=2 * math.pi / 0.6)   # a full turn: more reversals
    book = SignBook(8)
    reversals = 0
    for t, wrench, f_rot, result in run:
        book.start(f_rot)
        before = list(book.reversal)
        reversed_now = book.record(result.rotor_thrust, t)
        reversals += len(reversed_now)
        for i in reversed_now:
            if t - before[i] < TAU_HYST_S:
                # Allowed only if no non-reversing solution existed: the allocator shrank tau_hyst.
                assert result.hysteresis_s <= t - before[i]
    assert reversals >= 8      # a full turn reverses every rotor at least once


def _find_reversal(cube, rng):
    """An allocator whose last call (t = 0) reversed some rotors: (allocator, result, reversed rotors)."""
    while True:
        allocator = ControlAllocator(cube)
        f_rot = rng.uniform(-4, 4, 8)
        result = allocator.allocate(random_attainable_wrench(cube, rng), f_rot, 0.0)
        flipped = np.flatnonzero(np.sign(result.rotor_thrust) != np.sign(f_rot))
        if len(flipped):
            return allocator, result, [int(i) for i in flipped]


def test_hysteresis_holds_a_recent_reversal_and_shrinks_only_when_needed(cube):
    rng = np.random.default_rng(11)
    held = shrunk = 0
    for _ in range(400):
        allocator, first, flipped = _find_reversal(cube, rng)
        rotor = flipped[0]
        group = list(range(4)) if rotor < 4 else list(range(4, 8))
        sign_now = np.sign(first.rotor_thrust[rotor])
        t = 0.1
        wrench = random_attainable_wrench(cube, rng)
        base = np.linalg.pinv(np.asarray(cube.wrench_map)) @ wrench
        # Every rotor of the group reversed at t = 0 is locked to its new direction.
        required = [float(np.sign(first.rotor_thrust[i])) if i in flipped else 0.0 for i in group]
        free = ControlAllocator(cube, hysteresis_s=0.0)
        free_result = free.allocate(wrench, first.rotor_thrust, t)
        result = copy.deepcopy(allocator).allocate(wrench, first.rotor_thrust, t)
        would_reverse = np.sign(free_result.rotor_thrust[rotor]) != sign_now
        if not would_reverse:
            continue
        locked_sets = _pattern_intervals(base[group], F_MIN_N, F_MAX_N, required)
        if locked_sets:
            # A non-reversing solution exists: the rotor keeps its direction, tau_hyst is not shrunk.
            assert np.sign(result.rotor_thrust[rotor]) == sign_now
            assert result.reversal_locked[rotor]
            held += 1
        else:
            # None exists: tau_hyst shrinks to the age of the reversal and the rotor may reverse.
            assert result.hysteresis_s == pytest.approx(t, abs=1e-12)
            assert result.hysteresis_s < TAU_HYST_S
            shrunk += 1
        magnitude = np.abs(result.rotor_thrust)
        assert np.all(magnitude >= F_MIN_N - TOL) and np.all(magnitude <= F_MAX_N + TOL)
        np.testing.assert_allclose(np.asarray(cube.wrench_map) @ result.rotor_thrust, wrench, atol=TOL)
    assert held >= 10 and shrunk >= 3


def test_hysteresis_expires_after_tau_hyst(cube):
    rng = np.random.default_rng(5)
    allocator, first, _ = _find_reversal(cube, rng)
    for _ in range(200):
        wrench = random_attainable_wrench(cube, rng)
        late = copy.deepcopy(allocator).allocate(wrench, first.rotor_thrust, TAU_HYST_S + 1e-6)
        assert not late.reversal_locked.any()
        assert late.hysteresis_s == TAU_HYST_S


def test_unattainable_commands_are_scaled_along_their_direction(cube):
    rng = np.random.default_rng(2)
    paper = ControlAllocator(cube)
    boundary = ControlAllocator(cube, saturation="boundary")
    pinv = np.asarray(cube.wrench_map_pinv)
    count = 0
    for _ in range(300):
        wrench = random_attainable_wrench(cube, rng) * rng.uniform(1.5, 6.0)
        if boundary.is_attainable(wrench):
            continue
        count += 1
        for allocator in (paper, boundary):
            allocator.reset()
            result = allocator.allocate(wrench, np.zeros(8), 0.0)
            assert result.saturated and 0.0 < result.scale < 1.0
            np.testing.assert_allclose(result.wrench, result.scale * wrench, atol=1e-9)
            magnitude = np.abs(result.rotor_thrust)
            assert np.all(magnitude >= F_MIN_N - TOL) and np.all(magnitude <= F_MAX_N + TOL)
        # §V-G rule: the spread of B^+ v per group is exactly 2 f_max - 4 f_min after scaling.
        scaled = pinv @ (paper.allocate(wrench, np.zeros(8), 1.0).scale * wrench)
        spreads = [np.ptp(scaled[:4]), np.ptp(scaled[4:])]
        assert max(spreads) == pytest.approx(2 * F_MAX_N - 4 * F_MIN_N, rel=1e-12)
        # Boundary mode: attainable at its scale, not attainable slightly above, never below the rule.
        boundary.reset()
        s = boundary.allocate(wrench, np.zeros(8), 0.0).scale
        assert boundary.is_attainable(s * wrench)
        assert not boundary.is_attainable(min(1.0, s * (1 + 1e-6)) * wrench)
        paper.reset()
        assert s >= paper.allocate(wrench, np.zeros(8), 0.0).scale - 1e-12
    assert count > 50


def test_efficacy_compensation_divides_thrust_and_torque_rows(cube):
    rng = np.random.default_rng(4)
    allocator = ControlAllocator(cube, efficacy_thrust=1 - 0.142, efficacy_torque=1 - 0.195)
    b = np.asarray(cube.wrench_map)
    for _ in range(200):
        wrench = random_attainable_wrench(cube, rng, efficacy=(1 - 0.142, 1 - 0.195))
        result = allocator.allocate(wrench, np.zeros(8), 0.0)
        produced = b @ result.rotor_thrust
        np.testing.assert_allclose(produced[:3] * (1 - 0.142), wrench[:3], atol=TOL)
        np.testing.assert_allclose(produced[3:] * (1 - 0.195), wrench[3:], atol=TOL)
        np.testing.assert_allclose(result.wrench, wrench, atol=TOL)
        allocator.reset()


def test_rotor_speeds_follow_eq79(cube):
    allocator = ControlAllocator(cube)
    result = allocator.allocate(random_attainable_wrench(cube, np.random.default_rng(0)), np.zeros(8), 0.0)
    f = result.rotor_thrust
    np.testing.assert_allclose(result.rotor_speed, np.sign(f) * np.sqrt(np.abs(f) / C_F), rtol=1e-12)
    assert np.all(np.abs(result.rotor_speed) >= cube.rotor.speed_min_rad_s * (1 - 1e-9))


def test_extreme_weights_match_the_reference(cube):
    rng = np.random.default_rng(9)
    for eps in (0.0, 0.5, 1.0):
        allocator = ControlAllocator(cube, epsilon=eps, hysteresis_s=0.0)
        for _ in range(80):
            wrench = random_attainable_wrench(cube, rng)
            f_rot = rng.uniform(-5, 5, 8)
            result = allocator.allocate(wrench, f_rot, 0.0)
            reference, _, _ = reference_allocate(cube, wrench, f_rot, [0.0] * 8, [-math.inf] * 8, 0.0,
                                                 0.0, eps, True)
            assert cost(result.rotor_thrust, f_rot, eps) == pytest.approx(cost(reference, f_rot, eps),
                                                                           rel=1e-9, abs=1e-12)
            allocator.reset()


def test_bad_inputs_raise_value_errors_naming_them(cube):
    allocator = ControlAllocator(cube)
    good_wrench = np.array([0.0, 0.0, 8.75, 0.0, 0.0, 0.0])
    good_thrust = np.zeros(8)
    cases = [
        ((np.array([0.0, 0.0, np.nan, 0.0, 0.0, 0.0]), good_thrust, 0.0), "wrench_cmd"),
        ((np.array([0.0, 0.0, np.inf, 0.0, 0.0, 0.0]), good_thrust, 0.0), "wrench_cmd"),
        ((np.zeros(5), good_thrust, 0.0), r"wrench_cmd.*\(6,\)"),
        ((np.zeros((6, 1)), good_thrust, 0.0), r"wrench_cmd.*\(6,\)"),
        (("abc", good_thrust, 0.0), "wrench_cmd"),
        ((good_wrench, np.zeros(7), 0.0), r"rotor_thrust.*\(8,\)"),
        ((good_wrench, np.full(8, -np.inf), 0.0), "rotor_thrust"),
        ((good_wrench, good_thrust, float("nan")), "t"),
        ((good_wrench, good_thrust, None), "t"),
    ]
    for args, message in cases:
        with pytest.raises(ValueError, match=message):
            allocator.allocate(*args)
    allocator.allocate(good_wrench, good_thrust, 1.0)
    with pytest.raises(ValueError, match="t = 0.5"):
        allocator.allocate(good_wrench, good_thrust, 0.5)
    allocator.reset()
    allocator.allocate(good_wrench, good_thrust, 0.5)


def test_parameters_are_validated_and_can_be_changed(cube):
    with pytest.raises(ParameterError, match="allocator.epsilon"):
        AllocatorParams(epsilon=1.5)
    with pytest.raises(ParameterError, match="allocator.hysteresis_s"):
        AllocatorParams(hysteresis_s=-0.1)
    with pytest.raises(ParameterError, match="allocator.saturation"):
        AllocatorParams(saturation="clip")
    with pytest.raises(ValueError, match="efficacy_thrust"):
        ControlAllocator(cube, efficacy_thrust=0.0)
    allocator = ControlAllocator(cube)
    assert allocator.params == AllocatorParams()
    allocator.set_params(AllocatorParams(epsilon=1.0, hysteresis_s=0.2))
    assert allocator.params.epsilon == 1.0
    rng = np.random.default_rng(6)
    pinv = np.asarray(cube.wrench_map_pinv)
    checked = 0
    for _ in range(100):
        allocator.reset()
        wrench = random_attainable_wrench(cube, rng)
        f_rot = rng.uniform(-5, 5, 8)
        result = allocator.allocate(wrench, f_rot, 0.0)
        # eps = 1: pure tracking (eq. 70), phi* = mean(f_rot - B^+ v) per group when that is feasible.
        tracking = [np.mean((f_rot - pinv @ wrench)[g]) for g in (slice(0, 4), slice(4, 8))]
        candidate = pinv @ wrench + np.repeat(tracking, 4)
        if np.all((np.abs(candidate) >= F_MIN_N) & (np.abs(candidate) <= F_MAX_N)):
            np.testing.assert_allclose(result.bias, tracking, atol=1e-12)
            checked += 1
        assert result.hysteresis_s == 0.2
    assert checked > 5


def test_six_rotor_octahedron_allocates_exactly(hexa):
    assert hexa.null_space_groups is None and hexa.rotor_count == 6
    allocator = ControlAllocator(hexa)
    rng = np.random.default_rng(10)
    b = np.asarray(hexa.wrench_map)
    for k in range(500):
        f = rng.uniform(-hexa.rotor.f_max_N, hexa.rotor.f_max_N, 6)
        wrench = b @ f
        result = allocator.allocate(wrench, np.zeros(6), k * DT_S)
        assert not result.saturated and result.bias.shape == (0,)
        np.testing.assert_allclose(result.rotor_thrust, f, atol=1e-9)
        np.testing.assert_allclose(b @ result.rotor_thrust, wrench, atol=1e-9)
    # Beyond f_max: scaled along the command until the largest rotor is at f_max.
    wrench = b @ np.array([20.0, -3.0, 1.0, 2.0, -5.0, 0.5])
    result = allocator.allocate(wrench, np.zeros(6), 10.0)
    assert result.saturated and result.scale == pytest.approx(hexa.rotor.f_max_N / 20.0)
    assert np.max(np.abs(result.rotor_thrust)) == pytest.approx(hexa.rotor.f_max_N)
    np.testing.assert_allclose(result.wrench, result.scale * wrench, atol=1e-9)


def test_general_fallback_without_rotor_groups(cube):
    """Seven rotors of the cube: a 1-D null space that is no group indicator -> sampled patterns + SLSQP."""
    import dataclasses

    from omni_model.geometry import RotorGeometry

    g = cube.geometry
    seven = dataclasses.replace(cube, geometry=RotorGeometry("seven", g.positions_m[:7], g.normals[:7],
                                                            g.handedness[:7]))
    assert seven.null_space_groups is None and seven.null_space.shape == (7, 1)
    allocator = ControlAllocator(seven, hysteresis_s=0.0)
    b = np.asarray(seven.wrench_map)
    basis = np.asarray(seven.null_space)
    rng = np.random.default_rng(12)
    z = np.linspace(-40.0, 40.0, 200001)
    for _ in range(15):
        f_true = rng.choice((-1.0, 1.0), 7) * rng.uniform(F_MIN_N, F_MAX_N, 7)
        wrench = b @ f_true
        f_rot = rng.uniform(-4, 4, 7)
        result = allocator.allocate(wrench, f_rot, 0.0)
        allocator.reset()
        assert not result.saturated
        np.testing.assert_allclose(b @ result.rotor_thrust, wrench, atol=1e-8)
        magnitude = np.abs(result.rotor_thrust)
        assert np.all(magnitude >= F_MIN_N - 1e-8) and np.all(magnitude <= F_MAX_N + 1e-8)
        f = (np.linalg.pinv(b) @ wrench)[:, None] + basis @ z[None, :]
        feasible = np.all((np.abs(f) >= F_MIN_N) & (np.abs(f) <= F_MAX_N), axis=0)
        costs = np.sum((1 - EPSILON) * np.abs(f) ** 1.5 + EPSILON * (f - f_rot[:, None]) ** 2, axis=0)
        assert cost(result.rotor_thrust, f_rot) <= float(np.min(costs[feasible])) + 1e-7


def test_bench_reports_the_figures_of_omni_bench_allocator(cube):
    from omni_allocator.bench import measure

    report = measure(cube, count=400, baseline_count=8, slsqp_count=2, workloads=("independent",))
    for key in ("median_us", "p99_us", "baseline_median_us", "baseline_count", "speedup", "max_gap", "python",
                "count"):
        assert report[key] is not None, key
    assert report["count"] == 400 and report["baseline_count"] == 2 and report["scalar_baseline_count"] == 8
    assert report["max_gap"] <= 1e-6 and report["max_gap_slsqp"] <= 1e-6 and report["max_gap_scalar"] <= 1e-6
    assert report["speedup"] == pytest.approx(report["baseline_median_us"] / report["median_us"])


def test_bench_registry_reports_missing_benchmarks_cleanly(monkeypatch, capsys):
    import argparse

    from omni_bringup import cmd_bench

    assert cmd_bench.BENCHMARKS["allocator"][:2] == ("omni_allocator.bench", "run")
    monkeypatch.setitem(cmd_bench.BENCHMARKS, "nothing", ("omni_bringup.bench_does_not_exist", "run", "none"))
    code = cmd_bench.run(argparse.Namespace(benchmark="nothing", count=None, json=False))
    assert code == 2
    assert "not available" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--count"):
        cmd_bench.run(argparse.Namespace(benchmark="allocator", count=0, json=False))


def test_rotor_order_does_not_matter(cube):
    """Groups need not be contiguous: renumbering the rotors renumbers the result, nothing else."""
    import dataclasses

    from omni_model.geometry import RotorGeometry

    g = cube.geometry
    perm = np.array([4, 0, 5, 1, 6, 2, 7, 3])
    shuffled = dataclasses.replace(cube, geometry=RotorGeometry("shuffled", g.positions_m[perm], g.normals[perm],
                                                               g.handedness[perm]))
    assert shuffled.null_space_groups == ((0, 2, 4, 6), (1, 3, 5, 7))
    original, renumbered = ControlAllocator(cube), ControlAllocator(shuffled)
    rng = np.random.default_rng(13)
    f1 = f2 = np.zeros(8)
    locked = 0
    for k in range(600):
        wrench = random_attainable_wrench(cube, rng)
        r1 = original.allocate(wrench, f1, k * DT_S)
        r2 = renumbered.allocate(wrench, f2, k * DT_S)
        np.testing.assert_allclose(r1.rotor_thrust[perm], r2.rotor_thrust, atol=1e-12)
        np.testing.assert_array_equal(r1.reversal_locked[perm], r2.reversal_locked)
        assert r1.hysteresis_s == r2.hysteresis_s
        locked += bool(r1.reversal_locked.any())
        f1, f2 = r1.rotor_thrust, r2.rotor_thrust
    assert locked > 100
