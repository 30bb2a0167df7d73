"""Issue 5: the figure of eight over the MAVLink link, through the real ROS node graph, within 30 % of the
topics-only graph flight, with the paper's 39 ms from pose capture to command on board.

Link flight (`omni fly figure8 --link mavlink`, lockstep): mocap_bridge, trajectory, position_controller,
attitude_controller (separate processes, DDS) -> mavlink_bridge -> MAVLink 2 frames over UDP ->
link_emulator -> fc_endpoint --lockstep (FC core + 500 Hz OnboardRateLoop + allocator + 1 kHz plant),
which waits for each offboard tick's SET_ATTITUDE_TARGET and applies it 29 ms after the tick in
simulation time (+ the 10 ms mocap delay = 39 ms).  Topics flight (`omni fly figure8`): the six-node
lockstep graph, whose rate loop applies each command 29 ms after its tick.

The two are flown at the same time (separate ROS domains): lockstep makes both independent of the load,
so sharing the two cores changes their wall time, not their result.  ~45-55 s here.
"""

from __future__ import annotations

import argparse
import io
import threading
import time

import pytest

from omni_bringup.cmd_fly import flight_metrics, fly
from omni_bringup.graph import free_domain_id
from omni_bringup import mavlink_launch as launch

pytestmark = pytest.mark.graph


def _link_args(**kw) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    launch.add_arguments(parser)
    args = parser.parse_args([])
    args.scenario, args.profile, args.namespace, args.params = "figure8", "paper", "/omni", None
    args.domain_id = free_domain_id()
    for k, v in kw.items():
        setattr(args, k, v)
    return args


def test_figure8_over_the_link_graph_within_30_percent_of_the_topics_graph():
    topics: dict = {}

    def fly_topics() -> None:
        try:
            topics["summary"] = fly("figure8", profile="paper", time_mode="lockstep", keep=("sim/ground_truth",),
                                    watch=("sim/ground_truth",), output=None, timeout_s=240.0)
        except Exception as error:  # noqa: BLE001 -- reported by the assertion below
            topics["error"] = error

    t0 = time.monotonic()
    thread = threading.Thread(target=fly_topics, daemon=True)
    thread.start()
    out = io.StringIO()
    args = _link_args()
    assert launch.lockstep(args)  # the default in sim
    code = launch.run(args, output=out)
    link = dict(launch.run.last_summary)
    thread.join(timeout=300.0)
    wall = time.monotonic() - t0
    text = out.getvalue()
    assert code == 0, text[-3000:]
    assert "error" not in topics, topics.get("error")
    summary = topics["summary"]
    assert summary["node_exits"] is None, summary["node_exits"]
    graph = flight_metrics(summary["_messages"]["sim/ground_truth"], "figure8")

    # The whole figure was scored, through the link, with nothing lost and no failsafe.
    assert link.get("complete") and link["t_max_s"] >= 20.0, link
    fc = link["fc_status"]
    assert fc["lost_setpoints"] == 0 and fc["failsafes"] == 0 and fc["mode"] == "OFFBOARD", \
        (fc["lockstep"], fc["failsafes"], fc["mode"])
    # Every offboard tick from the stream's start came over the link: 50 Hz over >= 22 s of flight.
    assert fc["setpoints"] >= 50 * 22, fc
    assert "[active] flight computer is armed in OFFBOARD" in text

    ratio_p = link["rmse_position_m"] / graph["rmse_position_m"]
    ratio_q = link["rmse_attitude_rad"] / graph["rmse_attitude_rad"]
    print(f"\nlink {link['rmse_position_m'] * 1e3:.2f} mm / {link['rmse_attitude_rad']:.4f} rad, topics graph "
          f"{graph['rmse_position_m'] * 1e3:.2f} mm / {graph['rmse_attitude_rad']:.4f} rad, ratio {ratio_p:.3f} / "
          f"{ratio_q:.3f}; link {link['wall_s']} s wall ({fc['rtf']}x), both {wall:.1f} s")
    assert 0.7 <= ratio_p <= 1.3, (link, graph)
    assert 0.7 <= ratio_q <= 1.3, (link, graph)
