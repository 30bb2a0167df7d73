"""Closed-loop scenarios flown by omni_harness.runner (the cores the nodes run), against issue 3's figures.

Each test flies at most ~20 simulated seconds, except issue 3's must-show: two whole 100-attitude
hover-attitudes runs (~800 simulated s, ~6 s CPU each on the compiled onboard tick).  The benchmark
is measured with `omni bench sim` instead.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from omni_model.geometric_law import GeometricGains
from omni_bringup import cli
from omni_harness.metrics import attitude_errors, reversal_events
from omni_harness.runner import SimConfig, run

F_MIN = 0.15  # N, Table I

# Fig. 15: the real vehicle's figure-of-eight RMSE; issue 3 asks for at most a third of them.
REAL_RMSE_POSITION_M, REAL_RMSE_ATTITUDE_RAD = 0.064, 0.069


def test_hover_at_the_nominal_input_stays_put():
    result = run(SimConfig(scenario="hover", profile="ideal", duration_s=5.0))
    m = result.metrics
    assert not m["diverged"]
    assert m["max_position_error_m"] < 1e-6 and m["max_attitude_error_rad"] < 1e-6
    assert m["rotor_reversals"] == 0
    # Rotors in the power-optimal hover solution the whole time.
    speeds = result.record["rate_rotor_speed_cmd"]
    assert np.ptp(speeds, axis=0).max() < 1e-6


def test_figure8_paper_profile_is_within_a_third_of_the_real_vehicle():
    m = run(SimConfig(scenario="figure8", profile="paper")).metrics
    assert not m["diverged"]
    assert m["rmse_position_m"] <= REAL_RMSE_POSITION_M / 3
    assert m["rmse_attitude_rad"] <= REAL_RMSE_ATTITUDE_RAD / 3
    assert m["rotor_reversals"] > 0  # the manoeuvre does reverse rotors (§VI-C)
    for key in ("rmse_position_m", "rmse_attitude_rad", "max_position_error_m", "max_attitude_error_rad",
                "rotor_reversals", "energy_J", "wall_s", "realtime_factor"):
        assert key in m
    assert m["energy_J"] > 0.0


@pytest.fixture(scope="module")
def flip_x():
    return run(SimConfig(scenario="flip-x", profile="paper"))


def test_flip_x_biases_jump_by_two_f_min_when_a_rotor_reverses(flip_x):
    record = flip_x.record
    times, bias = record["rate_t"], record["rate_bias"]
    events = reversal_events(times, record["rate_rotor_speed_cmd"])
    assert len(events) >= 4
    groups = ((0, 1, 2, 3), (4, 5, 6, 7))  # eq. 17-18
    for t_rev, rotor in events:
        k = int(np.searchsorted(times, t_rev))
        group = 0 if rotor in groups[0] else 1
        jump = bias[k, group] - bias[k - 1, group]
        # Fig. 17: the rotor at +f_min goes to -f_min (or back): the bias moves by about 2 f_min.
        assert abs(abs(jump) - 2 * F_MIN) < 0.25 * F_MIN, (t_rev, rotor, jump)


def test_flip_x_no_rotor_reverses_again_within_tau_hyst(flip_x):
    record = flip_x.record
    times = record["rate_t"]
    events = reversal_events(times, record["rate_rotor_speed_cmd"])
    last: dict[int, float] = {}
    for t_rev, rotor in events:
        if rotor in last:
            k0, k1 = np.searchsorted(times, [last[rotor], t_rev])
            tau_used = float(record["rate_hysteresis_s"][k0:k1 + 1].min())
            assert t_rev - last[rotor] >= tau_used - 1e-9
            assert t_rev - last[rotor] >= 0.75  # and the allocator did not have to shrink tau_hyst here
        last[rotor] = t_rev
    assert not flip_x.metrics["diverged"]
    # The vehicle ends upside down (pi about x) on the spot.
    assert attitude_errors(record["q_ref"][-1:], record["q"][-1:])[0] < 0.02
    assert flip_x.metrics["max_position_error_m"] < 0.05


@pytest.mark.parametrize("seed", [0, 1])
def test_hover_attitudes_whole_run_stays_within_5_cm(seed):
    # Issue 3: worst position error over the whole run, rotations included, below 5 cm (profile paper).
    # Measured 2.2 and 2.5 cm (0.4 rad/s cruise between attitudes); the minimum-jerk profile peaking at
    # 0.8 rad/s made 4.7 and 5.0 cm, and 11 cm or divergence on seeds 3, 6, 8 and 9 (see
    # omni_position_ctrl.trajectory.HoverAttitudes for the mechanism and the other seeds).
    m = run(SimConfig(scenario="hover-attitudes", profile="paper", seed=seed)).metrics
    assert not m["diverged"]
    assert m["attitudes"] == 100
    assert m["max_position_error_m"] < 0.05


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hover_attitudes_subset_stays_within_5_cm(seed):
    # The first three attitudes of each seed (see tests/unit/omni_allocator/test_reversal.py for the mechanism).  With the
    # paper's allocator alone (open-loop rotors reversed back, tau_hyst shrunk) seeds 0 and 1 reached
    # 4.1 and 7.8 cm here on the 0.8 rad/s minimum-jerk profile; now 1.0, 1.4 and 0.5 cm.
    m = run(SimConfig(scenario="hover-attitudes", profile="paper", seed=seed,
                      trajectory_options={"count": 3})).metrics
    assert not m["diverged"]
    assert m["attitudes"] == 3
    assert m["max_position_error_m"] < 0.045


def test_lee_circle_rotor_compensation_halves_the_errors_at_least():
    on = run(SimConfig(scenario="lee-circle", rotor_compensation=True)).metrics
    off = run(SimConfig(scenario="lee-circle", rotor_compensation=False)).metrics
    assert on["law"] == "geometric" and on["vehicle"] == "lee_hexarotor"
    assert not on["diverged"] and not off["diverged"]
    assert off["rmse_position_m"] >= 2 * on["rmse_position_m"]
    assert off["rmse_attitude_rad"] >= 2 * on["rmse_attitude_rad"]


def test_gains_violating_eq_12_warn_with_the_inequality():
    result = run(SimConfig(scenario="lee-circle", duration_s=0.5, geometric_gains=GeometricGains(k_v=0.3)))
    assert any("eq. 12" in w and "k_v > c1 + 1/4" in w for w in result.warnings)
    assert result.metrics["warnings"] == result.warnings


def test_divergence_stops_the_run_and_says_when_and_why():
    # A 50 N side force the vehicle cannot hold against (f_max 6.25 N per rotor, §V-G saturation).
    config = SimConfig(scenario="hover", profile="ideal", duration_s=10.0,
                       plant_overrides={"disturbance_force_world_N": (60.0, 0.0, 0.0)})
    m = run(config).metrics
    assert m["diverged"]
    assert 0.0 < m["diverged_at_s"] < 10.0
    assert "position error" in m["divergence_reason"]
    assert m["sim_s"] <= m["diverged_at_s"] + 1e-9
    assert all(math.isfinite(m[k]) for k in ("rmse_position_m", "max_position_error_m"))


def test_unknown_law_and_profile_list_the_valid_ones():
    with pytest.raises(ValueError, match="valid: cascaded, geometric"):
        run(SimConfig(scenario="hover", law="pid"))
    with pytest.raises(ValueError, match="valid: ideal, paper"):
        run(SimConfig(scenario="hover", profile="real"))


def test_omni_sim_command_prints_the_metrics_as_json(capsys):
    assert cli.main(["sim", "hover", "--profile", "ideal", "--duration", "1", "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["scenario"] == "hover" and metrics["law"] == "cascaded" and metrics["profile"] == "ideal"
    assert metrics["max_position_error_m"] < 1e-6


def test_omni_sim_command_refuses_an_unknown_scenario(capsys):
    assert cli.main(["sim", "figure9"]) == 2
    err = capsys.readouterr().err
    assert "figure9" in err and "figure8" in err and "lee-circle" in err


def test_omni_sim_flies_a_vehicle_file_of_the_user(tmp_path, capsys):
    # A heavier vehicle of the user's own (mass +20 %, renamed): the run flies it (the metrics name it)
    # and the cascade still tracks the figure of eight.
    import yaml

    from omni_bringup import cli

    document = yaml.safe_load((Path(__file__).resolve().parents[2] / "params" / "vehicle.yaml").read_text())
    vehicle = document["/**"]["ros__parameters"]["vehicle"]
    vehicle["name"] = "my_heavier_octorotor"
    vehicle["body"]["mass_kg"] = 1.07
    path = tmp_path / "my_vehicle.yaml"
    path.write_text(yaml.safe_dump(document))
    assert cli.main(["sim", "figure8", "--vehicle", str(path), "--profile", "ideal", "--duration", "6", "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["vehicle"] == "my_heavier_octorotor"
    assert metrics["rmse_position_m"] < 0.02 and not metrics["diverged"]


def test_omni_sim_takes_the_graphs_params_files_and_overrides(tmp_path, capsys):
    """`omni sim --params FILE -p NODE.PARAM=VALUE` flies what SimConfig with those core values flies
    (the same source, reached two ways), later files and -p winning; a -p the runner has no use for
    is refused by name (exit 2)."""
    import yaml

    from omni_bringup import cli
    from omni_position_ctrl.position import PositionGains

    direct = run(SimConfig(scenario="hover", duration_s=1.5, profile="ideal",
                           position_gains=PositionGains(tau_pos_s=0.5, tau_pos_i_s=2.0))).metrics
    slower = tmp_path / "slower.yaml"
    slower.write_text(yaml.safe_dump({"/**/position_controller": {"ros__parameters": {"tau_pos_s": 0.7,
                                                                                      "tau_pos_i_s": 2.0}}}))
    faster = tmp_path / "faster.yaml"  # the later file wins for tau_pos_s; -p wins over both below
    faster.write_text(yaml.safe_dump({"/**/position_controller": {"ros__parameters": {"tau_pos_s": 0.6}}}))
    argv = ["sim", "hover", "--duration", "1.5", "--profile", "ideal", "--json"]
    assert cli.main([*argv, "--params", str(slower), str(faster), "-p", "position_controller.tau_pos_s=0.5"]) == 0
    via_files = json.loads(capsys.readouterr().out)
    assert via_files["rmse_position_m"] == direct["rmse_position_m"] > 0
    assert cli.main([*argv, "--params", str(slower), str(faster)]) == 0
    assert json.loads(capsys.readouterr().out)["rmse_position_m"] != direct["rmse_position_m"]
    # The graph's shipped files fly the runner's defaults exactly (they hold the same values).
    shipped = [str(Path(__file__).resolve().parents[2] / "params" / n) for n in ("control.yaml", "sim.yaml")]
    assert cli.main([*argv, "--params", *shipped]) == 0
    assert json.loads(capsys.readouterr().out)["rmse_position_m"] == run(
        SimConfig(scenario="hover", duration_s=1.5, profile="ideal")).metrics["rmse_position_m"]
    assert cli.main([*argv, "-p", "rate_loop.input.max_future_s=1"]) == 2
    assert "rate_loop.input.max_future_s" in capsys.readouterr().err
    assert cli.main([*argv, "-p", "attitude_controller.tau_att_s=-1"]) == 2
    assert "tau_att_s" in capsys.readouterr().err


def test_per_vehicle_defaults_come_from_the_vehicle_file_not_its_name(tmp_path):
    """Seed 003's DCMD rotors and the octorotor's geometric gains are node sections of the vehicle
    files; a copy of the Lee hexarotor under another name keeps them, one without them has none."""
    import yaml

    from omni_harness.runner import resolve, with_node_parameters

    lee = yaml.safe_load((Path(__file__).resolve().parents[2] / "params" / "hexarotor_lee.yaml").read_text())
    renamed = tmp_path / "my_hexarotor.yaml"
    renamed.write_text(yaml.safe_dump(lee))
    config = SimConfig(scenario="lee-circle", vehicle_file=str(renamed), duration_s=0.5)
    applied = with_node_parameters(config, resolve(config)[0])
    assert applied.plant_overrides == {"rotor_model": "dcmd", "rotor_time_constant_s": 0.1}
    bare = tmp_path / "bare.yaml"
    bare.write_text(yaml.safe_dump({"/**": lee["/**"]}))
    config = SimConfig(scenario="lee-circle", vehicle_file=str(bare), duration_s=0.5)
    assert with_node_parameters(config, resolve(config)[0]).plant_overrides == {}
    # An explicit value wins over the vehicle's default.
    config = SimConfig(scenario="lee-circle", vehicle_file=str(renamed), plant_overrides={"rotor_model": "td"})
    assert with_node_parameters(config, resolve(config)[0]).plant_overrides["rotor_model"] == "td"
    # The octorotor's geometric gains (params/vehicle.yaml), not seed 003 §V's.
    config = SimConfig(scenario="figure8", law="geometric")
    gains = with_node_parameters(config, resolve(config)[0]).geometric_gains
    assert (gains.k_p, gains.k_v, gains.k_R, gains.k_omega, gains.alpha_s, gains.c2) == (8.0, 4.0, 0.5, 0.1, 0.032, 0.02)


def test_a_relative_geometry_path_is_read_from_the_vehicle_files_directory(tmp_path, monkeypatch):
    import yaml

    from omni_model import load_vehicle
    from omni_model.geometry import cubic_octorotor

    cube = cubic_octorotor(1.0)
    (tmp_path / "vehicles").mkdir()
    (tmp_path / "vehicles" / "my_cube.yaml").write_text(yaml.safe_dump({"name": "my_cube", "rotors": [
        {"position_m": [float(x) for x in p], "normal": [float(x) for x in n], "handedness": int(h)}
        for p, n, h in zip(cube.positions_m, cube.normals, cube.handedness)]}))
    document = yaml.safe_load((Path(__file__).resolve().parents[2] / "params" / "vehicle.yaml").read_text())
    document["/**"]["ros__parameters"]["vehicle"]["geometry"] = "my_cube.yaml"
    (tmp_path / "vehicles" / "octo.yaml").write_text(yaml.safe_dump(document))
    monkeypatch.chdir(tmp_path)  # not the vehicle file's directory
    vehicle = load_vehicle("vehicles/octo.yaml")
    assert vehicle.geometry.name == "my_cube"
    assert np.allclose(vehicle.geometry.positions_m, cube.scaled(0.184).positions_m)
