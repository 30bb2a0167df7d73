"""The plant's one source (omni_sim._kernels.plant_step) run compiled and by the interpreter, and against
the frozen former pure-Python step (tests/oracles/plant_reference.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from child_process import printed_floats
from omni_model import default_vehicle_file, load_vehicle, params_file
from omni_sim import _kernels
from omni_sim.plant import PerfectPlant, Plant, PlantParams, PlantState, plant_params_for_profile
from oracles.plant_reference import reference_step

W_LIM = 178.0  # rad/s, §III-B: below it the ESC commutates open loop
TOLERANCE = 1e-9  # relative (per field, against the field's magnitude)

needs_numba = pytest.mark.skipif(_kernels.load() is None, reason=f"compiled kernel unavailable: {_kernels.LOADER.error}")


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle(default_vehicle_file())


def hard_commands(rng: np.random.Generator, n: int, steps: int) -> np.ndarray:
    """Rotor commands of a violent manoeuvre: large speed jumps every few ms, reversals, motor-off."""
    commands = np.empty((steps, n))
    current = rng.uniform(300.0, 900.0, n)
    for k in range(steps):
        if k % 3 == 0:
            current = current + rng.normal(0.0, 150.0, n)
            flip = rng.random(n) < 0.02  # about one reversal request every 0.15 s per rotor
            current[flip] *= -1.0
            current[rng.random(n) < 0.005] = 0.0  # motor off now and then
        commands[k] = current
    return commands


def assert_states_agree(fast: PlantState, slow: PlantState, where: str) -> None:
    for field in dataclasses.fields(PlantState):
        a = np.asarray(getattr(fast, field.name), dtype=float)
        b = np.asarray(getattr(slow, field.name), dtype=float)
        scale = max(1.0, float(np.max(np.abs(b)))) if b.size else 1.0
        error = float(np.max(np.abs(a - b))) if b.size else 0.0
        assert error <= TOLERANCE * scale, f"{where}: {field.name} differs by {error:g} (scale {scale:g})"


def fly_both(plant: Plant, state: PlantState, commands: np.ndarray, dts, disturbance=None) -> int:
    """Step the kernel and the reference side by side; returns the number of reversals seen."""
    fast = slow = state
    reversals = 0
    for k, command in enumerate(commands):
        dt = dts[k % len(dts)]
        fast = plant.step(fast, command, dt, disturbance)
        new_slow = reference_step(plant, slow, command, dt, disturbance)
        reversals += int(np.sum(np.sign(new_slow.rotor_speed_rad_s) * np.sign(slow.rotor_speed_rad_s) < 0))
        slow = new_slow
        assert_states_agree(fast, slow, f"step {k} (t = {slow.time_s:.4f} s)")
    return reversals


@needs_numba
def test_kernel_matches_reference_through_reversals(vehicle):
    """3 s of a hard manoeuvre in profile paper, steps of 1, 2 and 5 ms (the runner's mix)."""
    plant = Plant(vehicle, plant_params_for_profile("paper"))
    assert plant._kernel is not None
    rng = np.random.default_rng(7)
    state = plant.make_state(position_m=(0.0, 0.0, 1.0), angular_velocity_rad_s=(1.0, -2.0, 0.5),
                             rotor_speed_rad_s=rng.uniform(300.0, 700.0, 8) * rng.choice([-1.0, 1.0], 8))
    dts = (0.002, 0.001, 0.002, 0.005)
    commands = hard_commands(rng, 8, 1200)  # 1200 steps of 2.5 ms on average: 3 s
    reversals = fly_both(plant, state, commands, dts)
    assert reversals >= 20  # the run did exercise the open-loop band


@needs_numba
@pytest.mark.parametrize("model", ["dcmd", "td", "perfect"])
def test_kernel_matches_reference_for_the_other_rotor_models(model):
    lee = load_vehicle(params_file("hexarotor_lee.yaml"))
    if model == "perfect":
        plant = PerfectPlant(lee)
    else:
        plant = Plant(lee, PlantParams(rotor_model=model, rotor_time_constant_s=0.1))
    rng = np.random.default_rng(11)
    state = plant.make_state(rotor_speed_rad_s=rng.uniform(200.0, 600.0, 6))
    fly_both(plant, state, hard_commands(rng, 6, 300), (0.001, 0.0025, 0.0004))


@needs_numba
def test_kernel_matches_reference_with_disturbance_and_odd_substeps(vehicle):
    params = PlantParams(integration_step_s=0.0007, disturbance_force_world_N=(0.5, -0.2, 0.1),
                         rotor_reaction_torque=False, motor_voltage_gain_scale=0.9)
    plant = Plant(vehicle, params)
    rng = np.random.default_rng(5)
    state = plant.make_state(rotor_speed_rad_s=np.full(8, 500.0))
    fly_both(plant, state, hard_commands(rng, 8, 300), (0.001, 0.003, 0.0001), disturbance=(0, 0, 0.3, 0.01, 0, 0))


@needs_numba
def test_edited_fields_of_a_kernel_state_are_honoured(vehicle):
    """Fields are views of the kernel's buffer: in-place edits and reassignments both reach the next step."""
    plant = Plant(vehicle)
    command = np.full(8, 600.0)
    state = plant.step(plant.make_state(rotor_speed_rad_s=np.full(8, 600.0)), command, 0.001)
    edited = plant.step(state, command, 0.001)
    energy_before = state.energy_J
    state.position_m[2] += 1.0  # in place
    state.velocity_m_s = np.array([1.0, 0.0, 0.0])  # reassigned
    state.energy_J = 5.0
    moved = plant.step(state, command, 0.001)
    assert moved.position_m[2] == pytest.approx(1.0 + edited.position_m[2], abs=1e-4)
    assert moved.position_m[0] == pytest.approx(0.001, abs=1e-6)  # 1 ms at the reassigned 1 m/s
    assert moved.energy_J - 5.0 == pytest.approx(edited.energy_J - energy_before, rel=1e-9)
    reference = reference_step(plant, state, command, 0.001)
    assert_states_agree(moved, reference, "after editing")


@needs_numba
def test_kernel_refuses_bad_commands_like_the_reference(vehicle):
    plant = Plant(vehicle)
    state = plant.make_state()
    with pytest.raises(ValueError, match="not finite"):
        plant.step(state, np.array([np.nan] + [0.0] * 7), 0.001)
    with pytest.raises(ValueError, match="entries"):
        plant.step(state, np.zeros(7), 0.001)


# A flight of 40 steps through a reversal of rotor 2 (its command crosses zero), printed to the last bit.
STEPS_SCRIPT = (
    "import numpy as np\n"
    "from omni_model import default_vehicle_file, load_vehicle\n"
    "from omni_sim.plant import Plant\n"
    "plant = Plant(load_vehicle(default_vehicle_file()))\n"
    "Plant(load_vehicle(default_vehicle_file()))\n"
    "s = plant.make_state(position_m=(0.0, 0.0, 1.0))\n"
    "for k in range(40):\n"
    "    cmd = np.array([300.0, -310.0, 320.0 - 20.0 * k, -330.0, 340.0, -350.0, 360.0, -370.0])\n"
    "    s = plant.step(s, cmd, 0.002)\n"
    "print(type(plant._kernel).__name__)\n"
    "print(repr(s.position_m.tolist() + s.quaternion.tolist() + s.angular_velocity_rad_s.tolist()"
    " + s.rotor_speed_rad_s.tolist() + s.motor_integral_rad.tolist() + [s.energy_J]))\n"
)
BLOCK_NUMBA = (
    "import sys\n"
    "class Block:\n"
    "    def find_spec(self, name, path=None, target=None):\n"
    "        if name == 'numba' or name.startswith('numba.'):\n"
    "            raise ImportError('blocked: ' + name)\n"
    "sys.meta_path.insert(0, Block())\n"
)


def _steps(env_extra: dict, block_numba: bool) -> tuple[str, list[float], str]:
    return printed_floats((BLOCK_NUMBA if block_numba else "") + STEPS_SCRIPT, env_extra, timeout_s=120.0)


@needs_numba
def test_one_source_uncompiled_equals_compiled_bit_for_bit():
    """Without numba the plant runs the very same plant_step by the interpreter: the same floats."""
    compiled_kind, compiled, _ = _steps({}, block_numba=False)
    python_kind, python, stderr = _steps({"OMNI_SIM_NO_NUMBA": "1"}, block_numba=False)
    assert compiled_kind == "CPUDispatcher" and python_kind == "function"
    assert python == compiled
    assert "uncompiled" not in stderr   # asked for: no warning


def test_without_numba_the_plant_warns_once_and_runs_the_same_step():
    kind, values, stderr = _steps({}, block_numba=True)
    assert kind == "function" and len(values) == 3 + 4 + 3 + 8 + 8 + 1
    warnings = [line for line in stderr.splitlines() if "uncompiled" in line]
    assert len(warnings) == 1 and "numba" in warnings[0]
