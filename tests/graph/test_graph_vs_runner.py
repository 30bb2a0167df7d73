"""The node graph flies what the ROS-free runner flies (issue 4: the figure of eight through the
graph within 20 % of `omni sim figure8 --profile paper`, and at most a third of the real
vehicle's 0.064 m / 0.069 rad, seed 000 §VI-C).

One full figure of eight (20 s of simulated time) in lockstep: about 30-60 s here.
"""

from __future__ import annotations

import pytest

from omni_bringup.cmd_fly import flight_metrics, fly
from omni_harness.runner import SimConfig, run

pytestmark = pytest.mark.graph

REAL_VEHICLE_RMSE_M = 0.064    # seed 000 Fig. 15
REAL_VEHICLE_RMSE_RAD = 0.069


def test_figure8_through_the_graph_matches_the_ros_free_run_within_20_percent():
    runner = run(SimConfig(scenario="figure8", profile="paper")).metrics
    summary = fly("figure8", profile="paper", time_mode="lockstep", keep=("sim/ground_truth",),
                  watch=("sim/ground_truth",), output=None, timeout_s=400.0)
    assert summary["node_exits"] is None, summary["node_exits"]
    graph = flight_metrics(summary["_messages"]["sim/ground_truth"], "figure8")
    ratio_p = graph["rmse_position_m"] / runner["rmse_position_m"]
    ratio_q = graph["rmse_attitude_rad"] / runner["rmse_attitude_rad"]
    assert 0.8 <= ratio_p <= 1.2, (graph, runner)
    assert 0.8 <= ratio_q <= 1.2, (graph, runner)
    assert graph["rmse_position_m"] <= REAL_VEHICLE_RMSE_M / 3
    assert graph["rmse_attitude_rad"] <= REAL_VEHICLE_RMSE_RAD / 3
