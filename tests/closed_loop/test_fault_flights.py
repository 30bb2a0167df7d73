"""Closed-loop flights with a rotor fault (the ROS-free runner, profile paper): detection and reallocation.

Each figure of eight flies 20.2 s of simulated time in the Python loop (about 2 s of CPU).
"""

from __future__ import annotations

import numpy as np
import pytest

from omni_harness.runner import SimConfig, run

FAULT_START_S = 5.0
ESC_DETECT_S = 0.05          # the bound with ESC telemetry
ESC_DETECT_WORST_S = 0.1     # every rotor, including those spinning slowly at the fault (measured 0.078 s)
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
    assert m["rmse_position_m"] == pytest.approx(nominal.metrics["rmse_position_m"], rel=0, abs=1e-12)


def test_every_single_rotor_stop_is_detected_from_esc_telemetry_on_the_right_rotor(single_stops):
    fast = 0
    for rotor, result in single_stops.items():
        m = result.metrics
        assert not m["diverged"], (rotor, m.get("divergence_reason"))
        assert (m["fault_detected_rotor"], m["fault_detected_kind"], m["fault_detected_source"]) == \
            (rotor, "stop", "esc")
        assert 0.0 < m["fault_detected_s"] <= ESC_DETECT_WORST_S, (rotor, m["fault_detected_s"])
        fast += m["fault_detected_s"] <= ESC_DETECT_S
    assert fast >= 6      # measured: all but rotors 2 and 7, which spun near the open-loop band at 5 s


@pytest.mark.parametrize("rotor", [1, 3])
def test_figure8_flies_on_after_a_stop_of_rotor(single_stops, nominal, rotor):
    after = _rmse_after(single_stops[rotor], FAULT_START_S)
    base = _rmse_after(nominal, FAULT_START_S)
    assert after <= 6.0 * base, (after, base)       # measured 3.9x (rotor 1) and 4.9x (rotor 3)
    assert single_stops[rotor].metrics["max_position_error_after_fault_m"] < 0.15


@pytest.mark.xfail(strict=True, reason="issue 15 asks RMSE after a stop <= 3x nominal for every rotor; measured "
                                       "3.9x to 550x: a stop of rotors 2, 4, 5, 8 forces two reversals in the "
                                       "pinned group and the loop loses the figure")
def test_every_single_rotor_stop_keeps_the_rmse_within_three_times_nominal(single_stops, nominal):
    base = _rmse_after(nominal, FAULT_START_S)
    assert all(_rmse_after(result, FAULT_START_S) <= 3.0 * base for result in single_stops.values())


def test_a_stop_is_detected_from_the_torque_residual_alone():
    m = run(SimConfig(scenario="figure8", profile="paper", faults=(f"rotor:3:stop@{FAULT_START_S:g}",),
                      fault_detection="residual")).metrics
    assert (m["fault_detected_rotor"], m["fault_detected_source"]) == (3, "residual")
    assert 0.0 < m["fault_detected_s"] <= RESIDUAL_DETECT_S
    assert m["fault_max_speed_error_rad_s"] == 0.0       # no telemetry was read
