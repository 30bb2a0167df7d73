"""The figure of eight flown through the MAVLink link (ROS-free, simulated time) vs the topics flight.

Topics flight: omni_harness.runner.run (commands handed over in memory after the paper's latency).
Link flight: omni_harness.sim_link.run_link_flight -- the same cores, but every command goes through
OffboardBridge -> MAVLink 2 bytes -> LinkModel -> FlightComputer, with pose capture to command on
board = 39 ms (10 ms mocap delay + 29 ms link), and the FC's telemetry coming back over the downlink.
"""

import numpy as np
import pytest

from omni_mavlink.link_model import LinkModelParams
from omni_harness.sim_link import run_link_flight
from omni_harness.runner import SimConfig, run


@pytest.fixture(scope="module")
def topics_flight():
    return run(SimConfig(scenario="figure8", profile="paper")).metrics


def test_figure8_over_the_link_within_30_percent_of_the_topics_flight(topics_flight):
    link = run_link_flight(SimConfig(scenario="figure8", profile="paper")).metrics
    assert not link["diverged"] and not topics_flight["diverged"]
    assert link["link_latency_s"] == pytest.approx(0.029)  # + 10 ms mocap delay = the paper's 39 ms
    assert link["rmse_position_m"] <= 1.3 * topics_flight["rmse_position_m"], (link, topics_flight)
    assert link["rmse_attitude_rad"] <= 1.3 * topics_flight["rmse_attitude_rad"] + 0.005
    # The commands really went over the link: ~50 Hz of SET_ATTITUDE_TARGET, all delivered.
    assert link["setpoints_received"] >= 0.98 * link["setpoints_sent"] > 50 * 20
    assert link["latency_estimate_s"] == pytest.approx(0.029, abs=0.003)  # TIMESYNC RTT / 2


def test_figure8_survives_one_percent_frame_loss(topics_flight):
    link = run_link_flight(SimConfig(scenario="figure8", profile="paper", duration_s=10.0),
                           link=LinkModelParams(latency_s=0.029, loss=0.01, seed=4)).metrics
    assert link["uplink_lost"] > 0 and not link["diverged"]
    assert link["rmse_position_m"] <= 2.0 * topics_flight["rmse_position_m"]


def test_commands_cut_mid_flight_reach_the_safe_state_within_the_timeout():
    r = run_link_flight(SimConfig(scenario="figure8", profile="paper", duration_s=9.0), cut_commands_at_s=4.0)
    m = r.metrics
    # Bridge stops streaming after input_timeout_s (0.2 s); FC setpoint timeout 0.5 s; link 29 ms.
    assert m["safe_state_after_s"] <= 0.2 + 0.5 + 0.029 + 0.01
    t, p, modes = r.record["t"], r.record["p"], r.record["mode"]
    assert np.all(np.isfinite(p))
    i_hold = next(i for i, mode in enumerate(modes) if mode == "AUTO.LOITER")
    i_land = next(i for i, mode in enumerate(modes) if mode == "AUTO.LAND")
    # Hold: stays within 1 m of where the failsafe began; then descends.
    hold = p[i_hold:i_land]
    assert np.max(np.linalg.norm(hold - p[i_hold], axis=1)) < 1.0
    assert t[i_land] - t[i_hold] == pytest.approx(2.0, abs=0.05)
    assert p[-1, 2] < p[i_land, 2] - 0.3
    assert any("failsafe" in e[-1] for e in r.events if e[0] == "bridge")  # reported to the offboard side
