"""The allocator's one source (omni_allocator._kernels) run compiled and by the interpreter, and against
the frozen former pure-Python path (tests/oracles/allocator_reference.py).

All must agree bit for bit: thrusts, speeds, biases, scale, saturation, locks, tau_hyst used and the
hysteresis state left behind, on random command sequences (saturated ones under both saturation rules,
reversals, shrinking tau_hyst, the drag margin, open-loop holds, tracking weights, failed rotors, rotor
groups of unequal size) and on closed-loop simulations through omni_harness.runner.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from child_process import printed_floats
from omni_allocator import _kernels
from omni_allocator.allocation import ControlAllocator
from omni_model import load_vehicle, params_file
from oracles import allocator_reference
from oracles.allocator_reference import ReferenceAllocator

DT_S = 0.002            # 500 Hz rate loop (§VI-A)

pytestmark = pytest.mark.skipif(_kernels.load() is None, reason=f"allocator kernel not loaded: {_kernels.LOADER.error}")


@pytest.fixture(scope="module")
def cube():
    return load_vehicle(params_file("vehicle.yaml"))


def _same(r_py, r_k):
    assert np.array_equal(r_py.rotor_thrust, r_k.rotor_thrust)
    # Bit for bit, signed zeros included.
    assert r_py.rotor_thrust.tobytes() == r_k.rotor_thrust.tobytes()
    assert r_py.rotor_speed.tobytes() == r_k.rotor_speed.tobytes()
    assert r_py.wrench.tobytes() == r_k.wrench.tobytes()
    assert r_py.bias.tobytes() == r_k.bias.tobytes()
    assert r_py.saturated == r_k.saturated
    assert r_py.scale == r_k.scale
    assert np.array_equal(r_py.reversal_locked, r_k.reversal_locked)
    assert r_py.hysteresis_s == r_k.hysteresis_s


def _same_state(py, k):
    for mine, theirs in zip(py.hysteresis_arrays(), k.hysteresis_arrays()):
        assert mine.tobytes() == theirs.tobytes()
    assert py.hysteresis_scalars() == k.hysteresis_scalars()


def _run_pair(vehicle, commands, dt, open_loop_below_N=0.0, weight_below_N=0.0, **options):
    py = ReferenceAllocator(vehicle, **options)
    kn = ControlAllocator(vehicle, **options)
    assert py._kernel is None and kn._kernel is not None
    f_py = np.zeros(vehicle.rotor_count)
    f_k = np.zeros(vehicle.rotor_count)
    stats = {"saturated": 0, "locked": 0, "shrunk": 0, "reversals": 0, "open_loop": 0, "weighted": 0}
    last = None
    for step, w in enumerate(commands):
        t = step * dt
        # The rate loop's open-loop band: rotors whose last thrust is small (§III-B).
        band = [abs(x) < open_loop_below_N for x in f_py.tolist()] if open_loop_below_N > 0.0 else None
        weights = None
        if weight_below_N > 0.0:
            # The rate loop's tracking of uncontrolled rotors: a large eq. 70 weight on the slow ones.
            weights = [20.0 if abs(x) < weight_below_N else 1.0 for x in f_py.tolist()]
            if 20.0 in weights:
                stats["weighted"] += 1
        if weights is not None:
            r_py = py.allocate(w, f_py, t, open_loop=band if band is not None and True in band else None,
                               tracking_weight=weights)
            r_k = kn.allocate(w, f_k, t, open_loop=band if band is not None and True in band else None,
                              tracking_weight=np.array(weights))
        elif band is not None and True in band:
            stats["open_loop"] += 1
            r_py = py.allocate(w, f_py, t, open_loop=band)
            r_k = kn.allocate(w, f_k, t, open_loop=list(band))
        else:
            r_py = py.allocate(w, f_py, t)
            r_k = kn.allocate(w, f_k, t)
        _same(r_py, r_k)
        _same_state(py, kn)
        stats["saturated"] += r_py.saturated
        stats["locked"] += bool(r_py.reversal_locked.any())
        stats["shrunk"] += r_py.hysteresis_s < py.params.hysteresis_s
        if last is not None:
            stats["reversals"] += int(np.sum(np.sign(last) != np.sign(r_py.rotor_thrust)))
        last = r_py.rotor_thrust
        f_py, f_k = r_py.rotor_thrust, r_k.rotor_thrust
    return stats


def _random_wrenches(vehicle, rng, count, scale_max=1.6):
    """Random wrenches B f of random feasible thrusts, some scaled beyond the attainable set."""
    n = vehicle.rotor_count
    b = np.asarray(vehicle.wrench_map)
    out = []
    for _ in range(count):
        f = rng.choice((-1.0, 1.0), n) * rng.uniform(vehicle.rotor.f_min_N, vehicle.rotor.f_max_N, n)
        out.append(b @ f * rng.uniform(0.0, scale_max))
    return out


def test_constants_match_reference():
    assert _kernels.ROOT_STEP_TOL_N == allocator_reference._ROOT_STEP_TOL_N
    assert _kernels.ROOT_MAX_ITER == allocator_reference._ROOT_MAX_ITER
    assert _kernels.ROOT_ERR_TOL_N == allocator_reference._ROOT_ERR_TOL_N
    assert _kernels.POWER_REL_TOL == allocator_reference._POWER_REL_TOL


@pytest.mark.parametrize("options", [{}, {"reversal_drag_margin_N": 0.5}, {"power_constraint": False},
                                     {"efficacy_thrust": 0.858, "efficacy_torque": 0.805},
                                     {"saturation": "boundary"}])
def test_random_independent_commands_identical(cube, options):
    # Jumps between unrelated commands every 2 ms: many reversals, locks and shrunk tau_hyst.
    rng = np.random.default_rng(11)
    stats = _run_pair(cube, _random_wrenches(cube, rng, 3000), DT_S, **options)
    assert stats["saturated"] > 50
    assert stats["locked"] > 100
    assert stats["shrunk"] > 10
    assert stats["reversals"] > 100


def test_smooth_commands_identical(cube):
    # Slowly varying commands (the rate loop's case): phi~* warm starts, eq. 78 jumps, the drag margin.
    rng = np.random.default_rng(5)
    points = _random_wrenches(cube, rng, 40, scale_max=1.2)
    commands = []
    for a, b in zip(points, points[1:]):
        for s in np.linspace(0.0, 1.0, 100, endpoint=False):
            commands.append((1.0 - s) * a + s * b)
    stats = _run_pair(cube, commands, DT_S, reversal_drag_margin_N=0.3)
    assert stats["reversals"] > 20
    assert stats["locked"] > 100


@pytest.mark.parametrize("options", [{}, {"reversal_drag_margin_N": 0.5}])
def test_open_loop_hold_identical(cube, options):
    # Open-loop rotors keep their locks; where that leaves no bias the kernel hands the call back to the
    # reference (_allocate_held), which must then see the unchanged state.
    rng = np.random.default_rng(3)
    stats = _run_pair(cube, _random_wrenches(cube, rng, 3000), DT_S, open_loop_below_N=2.0, **options)
    assert stats["open_loop"] > 500
    assert stats["locked"] > 100
    assert stats["shrunk"] > 5


@pytest.mark.parametrize("options", [{"no_reversal_against_held": True},
                                     {"no_reversal_against_held": True, "reversal_drag_margin_N": 0.15}])
@pytest.mark.parametrize("weight_below_N", [0.0, 1.0])
def test_no_reversal_against_held_identical(cube, monkeypatch, options, weight_below_N):
    # The rule that keeps a rotor from reversing against a held lock of its group (both branches: phi~*
    # feasible and eq. 76-78's candidates), with and without tracking weights; it must act often.
    acted = []
    reference = allocator_reference._spare_held

    def counting(a, last, held_sign, phi, *args):
        out = reference(a, last, held_sign, phi, *args)
        acted.append(out != phi)
        return out

    monkeypatch.setattr(allocator_reference, "_spare_held", counting)
    rng = np.random.default_rng(21)
    points = _random_wrenches(cube, rng, 30, scale_max=1.3)
    commands = []
    for a, b in zip(points, points[1:]):
        for s in np.linspace(0.0, 1.0, 60, endpoint=False):
            commands.append((1.0 - s) * a + s * b)
    commands += _random_wrenches(cube, rng, 1500)
    stats = _run_pair(cube, commands, DT_S, open_loop_below_N=2.0, weight_below_N=weight_below_N, **options)
    assert stats["locked"] > 100
    assert sum(acted) > 200


@pytest.mark.parametrize("open_loop_below_N", [0.0, 2.0])
def test_tracking_weights_identical(cube, open_loop_below_N):
    rng = np.random.default_rng(8)
    points = _random_wrenches(cube, rng, 30, scale_max=1.3)
    commands = []
    for a, b in zip(points, points[1:]):
        for s in np.linspace(0.0, 1.0, 50, endpoint=False):
            commands.append((1.0 - s) * a + s * b)
    commands += _random_wrenches(cube, rng, 1000)
    stats = _run_pair(cube, commands, DT_S, open_loop_below_N=open_loop_below_N, weight_below_N=1.0,
                      reversal_drag_margin_N=0.15)
    assert stats["weighted"] > 300
    assert stats["locked"] > 100


def test_bad_inputs_named_with_kernel(cube):
    allocator = ControlAllocator(cube)
    assert allocator._kernel is not None
    hover = np.array([0.0, 0.0, 20.0, 0.0, 0.0, 0.0])
    f = allocator.allocate(hover, np.zeros(8), 0.0).rotor_thrust
    with pytest.raises(ValueError, match="wrench_cmd"):
        allocator.allocate(np.array([0.0, np.nan, 20.0, 0.0, 0.0, 0.0]), f, 0.002)
    with pytest.raises(ValueError, match="rotor_thrust"):
        allocator.allocate(hover, np.where(np.arange(8) == 3, np.inf, f), 0.002)
    with pytest.raises(ValueError, match="before the previous call"):
        allocator.allocate(hover, f, -1.0)
    # The failed calls left the state alone: the next call equals the reference's.
    reference = ReferenceAllocator(cube)
    reference.allocate(hover, np.zeros(8), 0.0)
    _same(reference.allocate(hover, f, 0.002), allocator.allocate(hover, f, 0.002))


def test_paper_rule_without_the_claim_scales_to_the_boundary_like_the_reference(cube):
    # f_max < 7 f_min: the paper's spread rule is not attainable by the Claim of §II-E; both use the boundary.
    weak = dataclasses.replace(cube, rotor=dataclasses.replace(cube.rotor, f_min_N=1.0))
    rng = np.random.default_rng(17)
    stats = _run_pair(weak, _random_wrenches(weak, rng, 1500), DT_S)
    assert stats["saturated"] > 50


def _group_map_vehicle(cube, groups, seed):
    """A made-up 8-rotor wrench map whose null space is spanned by the indicators of ``groups`` (eq. 17-18's
    structure with other group sizes), with the cube's rotors: what ControlAllocator reads of a vehicle."""
    n = cube.rotor_count
    indicators = np.zeros((n, len(groups)))
    for column, group in enumerate(groups):
        indicators[list(group), column] = 1.0
    q, _ = np.linalg.qr(indicators)
    b = np.random.default_rng(seed).normal(size=(6, n)) @ (np.eye(n) - q @ q.T)
    assert np.linalg.matrix_rank(b) == 6
    return SimpleNamespace(name="groups", rotor=cube.rotor, rotor_count=n, wrench_map=b,
                           wrench_map_pinv=np.linalg.pinv(b), null_space_groups=tuple(tuple(g) for g in groups),
                           null_space=q)


@pytest.mark.parametrize("groups", [((0, 1, 2), (3, 4, 5, 6, 7)), ((0, 2, 5), (1, 3, 4, 6, 7))])
@pytest.mark.parametrize("options", [{}, {"saturation": "boundary", "reversal_drag_margin_N": 0.3}])
def test_unequal_rotor_groups_identical(cube, groups, options):
    vehicle = _group_map_vehicle(cube, groups, seed=4)
    allocator = ControlAllocator(vehicle, **options)
    assert allocator._kernel_groups.tolist()[0] == [*groups[0], -1, -1]     # padded to the larger group
    rng = np.random.default_rng(9)
    stats = _run_pair(vehicle, _random_wrenches(vehicle, rng, 2000), DT_S, open_loop_below_N=1.0, **options)
    assert stats["saturated"] > 20
    assert stats["locked"] > 100
    assert stats["open_loop"] > 100


def _fly(allocator, commands, dt, open_loop_below_N=0.0, weight_below_N=0.0, drop_from=None):
    """Allocate ``commands`` in turn, each result fed back as the rotor thrusts: per call the result and the
    state left behind.  From call ``drop_from`` on, rotor 5 is failed (counted at 0 N)."""
    f = np.zeros(allocator.vehicle.rotor_count)
    out = []
    for step, w in enumerate(commands):
        band = [abs(x) < open_loop_below_N for x in f.tolist()] if open_loop_below_N > 0.0 else None
        weights = None
        if weight_below_N > 0.0:
            weights = np.array([20.0 if abs(x) < weight_below_N else 1.0 for x in f.tolist()])
        dropped = None
        if drop_from is not None and step >= drop_from:
            dropped = np.where(np.arange(f.size) == 5, 0.0, np.nan)
        r = allocator.allocate(w, f, step * dt, open_loop=band if band is not None and True in band else None,
                               tracking_weight=weights, dropped_thrust=dropped)
        out.append((r, *(a.tolist() for a in allocator.hysteresis_arrays())))
        f = r.rotor_thrust
    return out


@pytest.mark.parametrize("case", ["nominal", "held", "weights", "dropped", "boundary", "unequal"])
def test_interpreted_one_source_equals_compiled_bit_for_bit(cube, monkeypatch, case):
    """The kernels' own Python functions (what runs without numba) give the compiled ones' floats."""
    vehicle = _group_map_vehicle(cube, ((0, 2, 5), (1, 3, 4, 6, 7)), seed=4) if case == "unequal" else cube
    options = {"boundary": {"saturation": "boundary"}, "held": {"no_reversal_against_held": True,
                                                                 "reversal_drag_margin_N": 0.15}}.get(case, {})
    fly = {"held": {"open_loop_below_N": 2.0}, "weights": {"weight_below_N": 1.0, "open_loop_below_N": 2.0},
           "dropped": {"drop_from": 100}, "unequal": {"open_loop_below_N": 1.0}}.get(case, {})
    commands = _random_wrenches(vehicle, np.random.default_rng(31), 600)
    compiled = _fly(ControlAllocator(vehicle, **options), commands, DT_S, **fly)
    with monkeypatch.context() as patch:
        for name in _kernels._JITTED:
            function = getattr(_kernels, name)
            patch.setattr(_kernels, name, getattr(function, "py_func", function))
        allocator = ControlAllocator(vehicle, **options)
        assert type(allocator._kernel).__name__ == "function"
        interpreted = _fly(allocator, commands, DT_S, **fly)
    for (r_c, *state_c), (r_i, *state_i) in zip(compiled, interpreted):
        _same(r_i, r_c)
        assert state_c == state_i
    assert any(r.saturated for r, *_ in compiled)


# 30 allocations of hover plus a rolling torque (reversals, locks), printed to the last bit.
ALLOCATE_SCRIPT = (
    "import numpy as np\n"
    "from omni_allocator.allocation import ControlAllocator\n"
    "from omni_model import load_vehicle, params_file\n"
    "allocator = ControlAllocator(load_vehicle(params_file('vehicle.yaml')), saturation='boundary')\n"
    "f = np.zeros(8)\n"
    "values = []\n"
    "for k in range(30):\n"
    "    w = np.array([0.0, 0.0, 8.75, 0.4 * np.sin(0.3 * k), 0.2, -0.1]) * (1.0 + 0.2 * k)\n"
    "    r = allocator.allocate(w, f, 0.002 * k)\n"
    "    f = r.rotor_thrust\n"
    "    values += f.tolist() + r.bias.tolist() + [r.scale, r.hysteresis_s]\n"
    "print(type(allocator._kernel).__name__)\n"
    "print(repr(values))\n"
)


def test_without_numba_the_allocator_runs_the_same_functions_uncompiled():
    compiled_kind, compiled, _ = printed_floats(ALLOCATE_SCRIPT, {})
    python_kind, python, _ = printed_floats(ALLOCATE_SCRIPT, {"OMNI_ALLOC_NO_NUMBA": "1"})
    assert compiled_kind == "CPUDispatcher" and python_kind == "function"
    assert python == compiled


def test_disabled_by_environment(monkeypatch):
    for name, value in (("_loaded", False), ("_kernel", None), ("error", None)):  # restored after the test
        monkeypatch.setattr(_kernels.LOADER, name, value)
    monkeypatch.setenv("OMNI_ALLOC_NO_NUMBA", "1")
    assert _kernels.load() is None
    assert "OMNI_ALLOC_NO_NUMBA" in _kernels.LOADER.error


def _closed_loop(monkeypatch, reference, scenario, duration_s):
    from omni_harness import runner

    if reference:
        monkeypatch.setattr(runner, "ControlAllocator", ReferenceAllocator)
        # The rate loop's compiled prelude (eq. 68, flags, lead) off too: the whole reference path.
        monkeypatch.setattr(_kernels, "load_rate_prelude", lambda: None)
    try:
        return _run_scenario(runner, scenario, duration_s)
    finally:
        monkeypatch.undo()


def _run_scenario(runner, scenario, duration_s):
    """The run's whole record (states, references, commands) and its scalar metrics."""
    result = runner.run_scenario(scenario, duration_s=duration_s)
    out = {f"record.{key}": np.asarray(value) for key, value in result.record.items()}
    for key, value in result.metrics.items():
        if isinstance(value, (int, float, bool)) and key not in ("wall_s", "cpu_s", "realtime_factor",
                                                                  "realtime_factor_cpu"):
            out[f"metrics.{key}"] = np.asarray(value)
    return out


@pytest.mark.parametrize("scenario,duration_s", [("flip-x", None), ("hover-attitudes", 20.0)])
def test_closed_loop_identical(monkeypatch, scenario, duration_s):
    from omni_allocator import rate

    calls = {"compiled": 0, "python_ticks": 0}
    compiled = rate.OnboardRateLoop._compiled_prelude
    step = rate.OnboardRateLoop.step

    def counting(self, *args):
        calls["compiled"] += 1
        return compiled(self, *args)

    def counting_step(self, *args, **kwargs):
        calls["python_ticks"] += 1
        return step(self, *args, **kwargs)

    rate.OnboardRateLoop._compiled_prelude = counting
    rate.OnboardRateLoop.step = counting_step
    try:
        ref = _closed_loop(monkeypatch, True, scenario, duration_s)
        assert calls["compiled"] == 0
        calls["python_ticks"] = 0
        fast = _closed_loop(monkeypatch, False, scenario, duration_s)
        # Compiled ticks: through the compiled prelude in OnboardRateLoop.step, or the whole tick in the
        # runner's compiled onboard segment (omni_harness._segment; the ticks it does not hand to step()).
        segment_ticks = len(fast["record.rate_t"]) - calls["python_ticks"]
        assert calls["compiled"] + segment_ticks > 1000
    finally:
        rate.OnboardRateLoop._compiled_prelude = compiled
        rate.OnboardRateLoop.step = step
    assert len(ref) == len(fast) > 0
    # The scenario exercises reversals (the tuned case of the hysteresis and the drag margin).
    assert ref["metrics.rotor_reversals"] > 0
    assert ref["record.rate_reversal_locked"].any()
    for key in ref:
        assert np.array_equal(ref[key], fast[key]), key


@pytest.mark.parametrize("options,fly", [({}, {}), ({"reversal_drag_margin_N": 0.3}, {"weight_below_N": 1.0})])
def test_failed_rotor_identical(cube, options, fly):
    # Rotor 5 failed from call 50 on: its group pinned, the other group's eq. 76-78 through the kernel's pieces.
    commands = _random_wrenches(cube, np.random.default_rng(23), 1500, scale_max=1.2)
    ours = _fly(ControlAllocator(cube, **options), commands, DT_S, drop_from=50, **fly)
    reference = _fly(ReferenceAllocator(cube, **options), commands, DT_S, drop_from=50, **fly)
    for (r, *state), (r_ref, *state_ref) in zip(ours, reference):
        _same(r_ref, r)
        assert state == state_ref
    assert sum(r.saturated for r, *_ in ours) > 50
    assert sum(r.hysteresis_s < 0.75 for r, *_ in ours) > 10
