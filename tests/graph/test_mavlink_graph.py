"""`omni launch --link mavlink --wall-clock` in sim: offboard nodes -> mavlink_bridge -> link_emulator (29 ms)
-> fc_endpoint, on wall time.

Real time on a shared machine: hover within 1 cm.  The figure of eight over the link (lockstep, the
default in sim) against the topics graph is tests/graph/test_mavlink_graph_figure8.py.
"""

import argparse
import io
import shutil

import pytest

from omni_bringup.graph import free_domain_id
from omni_bringup import mavlink_launch as launch

pytestmark = pytest.mark.graph


def _args(**kw):
    parser = argparse.ArgumentParser()
    launch.add_arguments(parser)
    args = parser.parse_args([])
    args.scenario, args.profile, args.namespace, args.params, args.domain_id = "hover", "paper", "/omni", None, \
        free_domain_id()
    args.start_delay = 4.0
    for k, v in kw.items():
        setattr(args, k, v)
    return args


def test_processes_for_link_mode():
    args = _args(link_latency=0.039, link_loss=0.01, link_lockstep=False)  # wall clock: the emulator delays
    procs = launch.processes(args)
    assert [p.name for p in procs] == ["fc_endpoint", "link_emulator", "mavlink_bridge"]
    emu = procs[1].argv
    assert emu[emu.index("--latency") + 1] == "0.039" and emu[emu.index("--loss") + 1] == "0.01"
    fc_url = procs[0].argv[procs[0].argv.index("--url") + 1]
    assert fc_url.startswith("udpin:127.0.0.1:") and emu[emu.index("--b") + 1] == fc_url.replace("udpin", "udpout")
    ext = launch.processes(_args(fc_url="udpout:127.0.0.1:14580"))
    assert [p.name for p in ext] == ["mavlink_bridge"] and "link.url:=udpout:127.0.0.1:14580" in ext[0].argv
    opts = launch.graph_options(args)
    assert opts["nodes"] == launch.OFFBOARD_NODES and opts["time_mode"] == "realtime"


def test_hover_through_the_whole_link_graph_on_wall_time():
    """The wall-clock mode (a real vehicle's): fc_endpoint follows the monotonic clock, the emulator delays."""
    out = io.StringIO()
    code = launch.run(_args(link_lockstep=False), duration_s=90.0, output=out)
    text = out.getvalue()
    summary = launch.run.last_summary
    assert code == 0, text[-3000:]
    assert "[active] flight computer is armed in OFFBOARD" in text
    assert summary.get("complete"), summary
    # Measured 0.6 mm (max 1.3 mm) in real time on the loaded 2-core machine; 1 cm leaves room for stalls.
    assert summary["rmse_position_m"] < 0.01, summary
    assert summary["t_max_s"] >= 0.99 * 10.0  # the whole 10 s hover was scored


@pytest.mark.skipif(shutil.which("socat") is None, reason="the serial pty pair needs socat")
def test_lockstep_hover_over_a_lossy_serial_link_never_stalls_and_records_the_link_topics(tmp_path):
    """Lockstep over a lossy serial link (bridge <-> socat pty pair <-> emulator, 5 % loss): lost setpoints
    are given up (seen by the next frame), counted, and the flight goes on; --record writes the offboard,
    FC and truth topics on sim time."""
    from omni_bringup.bag import read_decoded, sim_time_log_offset_ns

    out = io.StringIO()
    bag = tmp_path / "hover"
    args = _args(start_delay=None, link_loss=0.05, record=str(bag), link_transport="serial")
    assert launch.lockstep(args)
    code = launch.run(args, output=out)
    summary = launch.run.last_summary
    assert code == 0, out.getvalue()[-3000:]
    assert summary.get("complete") and summary["rmse_position_m"] < 0.005, summary
    fc = summary["fc_status"]
    # 5 % of ~650 uplink frames lost, each noticed by a later one (no wall-time give-up), no failsafe.
    assert fc["lockstep"]["lost_seen"] >= 10 and fc["failsafes"] == 0 and fc["mode"] == "OFFBOARD", fc
    assert fc["lockstep"]["lost_seen"] + fc["setpoints"] >= 0.99 * 50 * (fc["t"] - 1.5), fc
    assert summary["recorder_exit"] == 0
    msgs = read_decoded(bag, ["/omni/sim/ground_truth", "/omni/cmd/thrust", "/clock"])
    offset = sim_time_log_offset_ns(bag)
    truth = [t - offset for t, _ in msgs["/omni/sim/ground_truth"]]
    assert offset > 0  # logged on simulation time, shifted to the recording day
    assert len(truth) >= 100 * 12 and truth[0] <= 0.011e9  # sim-time stamps from t = 0, 100 Hz
    assert len(msgs["/omni/cmd/thrust"]) >= 50 * 12
