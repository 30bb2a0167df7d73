"""Closed-loop flights with a rotor fault (the ROS-free runner, profile paper): detection and reallocation.

Each figure of eight flies 20.2 s of simulated time in the Python loop (about 2 s of CPU).
"""

from __future__ import annotations

import numpy as np
import pytest

from omni_harness.runner import SimConfig, run

FAULT_START_S = 5.0
ESC_DETECT_S = 0.05          # the bound with ESC telemetry (measured 0.014-0.046 s)
RESIDUAL_DETECT_S = 0.3      # the bound from the residual alone


def _rmse_after(result, start_s: float) -> float:
    t = result.record["t"]
    err = np.linalg.norm(result.record["p"] - result.record["p_ref"], axis=1)
    return float(np.sqrt(np.mean(err[t >= start_s] ** 2)))


@pytest.fixture(scope="module")
def nominal():
    return run(SimConfig(scenario="figure8", profile="paper"))


@pytest.fixture(scope="module")
def single_stops():
    return {rotor: run(SimConfig(scenario="figure8", profile="paper",
                                 faults=(f"rotor:{rotor}:stop@{FAULT_START_S:g}",), fault_detection="esc"))
            for rotor in range(1, 9)}


def test_detection_on_a_healthy_flight_detects_nothing_and_changes_nothing(nominal):
    watched = run(SimConfig(scenario="figure8", profile="paper", fault_detection="esc"))
    m = watched.metrics
    assert m["fault_detected_rotor"] is None
    assert m["fault_max_speed_error_rad_s"] < 0.75 * 80.0          # margin to the ESC threshold
    assert m["fault_max_residual_N_m"] < 0.75 * 0.1                # and to the residual threshold
    assert m["fault_max_loss_evidence_N_s"] < 0.5 * 0.018          # and to the per-rotor loss evidence
    assert m["fault_max_speed_deficit_rad"] < 0.6 * 0.25           # and to the ESC's speed-deficit sum
    assert m["rmse_position_m"] == pytest.approx(nominal.metrics["rmse_position_m"], rel=0, abs=1e-12)


def test_every_single_rotor_stop_is_detected_from_esc_telemetry_on_the_right_rotor_within_50_ms(single_stops):
    # Rotors 2 and 7 spin at the open-loop band's edge at 5 s: their speed falls 80 rad/s below the model
    # only after 70 ms; the speed-deficit sum names them in 46 ms.
    for rotor, result in single_stops.items():
        m = result.metrics
        assert not m["diverged"], (rotor, m.get("divergence_reason"))
        assert (m["fault_detected_rotor"], m["fault_detected_kind"], m["fault_detected_source"]) == \
            (rotor, "stop", "esc")
        assert 0.0 < m["fault_detected_s"] <= ESC_DETECT_S, (rotor, m["fault_detected_s"])


def test_esc_detection_names_no_rotor_through_the_reversals_of_a_healthy_hover_attitudes_flight():
    # Seed 3 reverses rotor 1 at 106 s; the speed model's open-loop ramp ran 14 ms behind the plant's and,
    # judged after the band, was 94 rad/s off: a "stuck" rotor 1 dropped from a healthy flight.  The model
    # now restarts from the measured speed where the rotor leaves the band (measured max error 61 rad/s).
    m = run(SimConfig(scenario="hover-attitudes", profile="paper", seed=3, duration_s=110.0,
                      fault_detection="esc")).metrics
    assert m["fault_detected_rotor"] is None, (m["fault_detected_kind"], m["fault_detected_s"])
    assert m["fault_max_speed_error_rad_s"] < 0.9 * 80.0
    assert m["fault_max_speed_deficit_rad"] < 0.6 * 0.25


# After the detection the figure is flown at the attitude of most torque margin of the rotors left
# (omni_model.fault_attitude); measured RMSE after the stop, nominal 5.7 mm: rotor 1 5.0, 2 3.1, 3 6.7,
# 6 7.3, 7 3.0, 8 4.9 mm (flying on at the figure's own rotation: 22, 890, 28, 61, 210, 2700 mm).
@pytest.mark.parametrize("rotor", [1, 2, 3, 6, 7, 8])
def test_figure8_flies_on_within_three_times_the_nominal_rmse_after_a_stop_of_rotor(single_stops, nominal, rotor):
    after = _rmse_after(single_stops[rotor], FAULT_START_S)
    base = _rmse_after(nominal, FAULT_START_S)
    assert after <= 3.0 * base, (after, base)
    m = single_stops[rotor].metrics
    assert m["max_position_error_after_fault_m"] < 0.08
    # the attitude flown after the detection holds the hover force with a torque margin the figure's
    # attitude at the detection lacks (0.17 N m is all V_conv guarantees at every attitude with a rotor out;
    # measured 0.25-0.56 N m over m g +-25 %)
    assert m["fault_attitude"]["torque_margin_N_m"] > max(0.2, m["fault_attitude"]["torque_margin_before_N_m"])
    assert m["saturated_s"] < 0.5


def test_without_the_attitude_change_a_stop_of_rotor_2_loses_the_figure(single_stops, nominal):
    kept = run(SimConfig(scenario="figure8", profile="paper", faults=(f"rotor:2:stop@{FAULT_START_S:g}",),
                         fault_detection="esc", fault_attitude="keep"))
    assert kept.metrics["fault_attitude"] is None
    assert _rmse_after(kept, FAULT_START_S) > 30.0 * _rmse_after(single_stops[2], FAULT_START_S)


def test_fault_attitude_mode_is_checked():
    with pytest.raises(ValueError, match="margin, keep"):
        run(SimConfig(scenario="figure8", profile="paper", fault_detection="esc", fault_attitude="level"))


@pytest.mark.xfail(strict=True, reason="issue 15 asks RMSE after a stop <= 3x nominal for every rotor; measured "
                                       "rotor 4 48 mm (8.5x) and rotor 5 19 mm (3.4x): at 5 s the stop of either "
                                       "forces two pinned rotors of its group to reverse at once; while both cross "
                                       "the ESC's open-loop band (0.22 s together) the controlled rotors span a "
                                       "4-dimensional wrench set, 1.5 N or 0.15 N m short of hover")
def test_every_single_rotor_stop_keeps_the_rmse_within_three_times_nominal(single_stops, nominal):
    base = _rmse_after(nominal, FAULT_START_S)
    assert all(_rmse_after(result, FAULT_START_S) <= 3.0 * base for result in single_stops.values())


def test_a_stop_of_rotor_1_at_6_s_flies_on_with_the_command_scaled_along_its_direction(nominal):
    # At 6 s the figure's attitude is outside rotor 1's reduced set (torque margin -0.12 N m): the hover force
    # itself takes a pinned rotor beyond f_max.  Scaling that force alone, with no torque, let the attitude run
    # away (RMSE 3.3 m); the whole command scaled keeps the torque that turns the vehicle back (measured 12 mm).
    result = run(SimConfig(scenario="figure8", profile="paper", faults=("rotor:1:stop@6",), fault_detection="esc"))
    m = result.metrics
    assert not m["diverged"]
    assert m["fault_attitude"]["torque_margin_before_N_m"] < 0.0
    assert _rmse_after(result, 6.0) <= 3.0 * _rmse_after(nominal, 6.0)
    assert m["max_position_error_after_fault_m"] < 0.08


@pytest.mark.parametrize("rotor", range(1, 9))
def test_a_stop_of_rotor_is_detected_and_named_from_the_torque_residual_alone(rotor):
    # measured 0.028-0.06 s; rotors 2 and 7 spin at f_min at 5 s (a loss of 0.15 N): 0.226 s, by the
    # per-rotor loss evidence (the residual norm alone named them 5 and 4 after 0.6 and 1.0 s)
    m = run(SimConfig(scenario="figure8", profile="paper", faults=(f"rotor:{rotor}:stop@{FAULT_START_S:g}",),
                      fault_detection="residual")).metrics
    assert (m["fault_detected_rotor"], m["fault_detected_source"]) == (rotor, "residual")
    assert 0.0 < m["fault_detected_s"] <= RESIDUAL_DETECT_S
    assert m["fault_max_speed_error_rad_s"] == 0.0       # no telemetry was read


@pytest.mark.parametrize("scenario, seed, duration_s", [("figure8", 1, None), ("hover-attitudes", 3, 120.0)])
def test_the_residual_alone_names_no_rotor_in_a_healthy_flight(scenario, seed, duration_s):
    # hover-attitudes seed 3 has the largest healthy loss evidence measured (0.009 N s of the 0.018 N s)
    m = run(SimConfig(scenario=scenario, profile="paper", seed=seed, duration_s=duration_s,
                      fault_detection="residual")).metrics
    assert m["fault_detected_rotor"] is None
    assert m["fault_max_loss_evidence_N_s"] < 0.6 * 0.018


def test_omni_sim_sweeps_a_stop_over_every_rotor_against_the_fault_free_flight(capsys):
    """`omni sim hover --fault rotor:all:stop@1`: one flight per rotor, each detecting its own rotor, judged against
    3x the fault-free RMSE over the same time; a rotor over the bound makes the exit status 1."""
    import json

    from omni_bringup.cli import main

    code = main(["sim", "hover", "--profile", "paper", "--duration", "2", "--fault", "rotor:all:stop@1", "--json"])
    summary = json.loads(capsys.readouterr().out)
    rows = summary["rotors"]
    assert [r["rotor"] for r in rows] == list(range(1, 9))
    assert all(r["detected_rotor"] == r["rotor"] and r["detected_kind"] == "stop" for r in rows), rows
    assert all(0.0 < r["fault_detected_s"] <= 0.05 for r in rows), rows
    assert summary["bound_m"] == pytest.approx(3.0 * summary["rmse_position_after_fault_nominal_m"])
    within = [r["rmse_position_after_fault_m"] <= summary["bound_m"] for r in rows]
    assert [r["within_bound"] for r in rows] == within and summary["rotors_within_bound"] == sum(within)
    assert code == (0 if all(within) else 1)
    assert main(["sim", "hover", "--fault", "rotor:all:stop@1", "--fault", "rotor:all:stop@2"]) == 2
    assert "one rotor:all fault at a time" in capsys.readouterr().err
