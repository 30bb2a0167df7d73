"""Graph tests: the six nodes in separate processes, flown through the supervisor (omni_bringup.graph).

* hover: position error and the rate of every topic (per simulated second) against topics.py;
* lockstep determinism: two runs of the start of figure8 publish identical data (compared by
  value: CDR padding bytes are not initialised, so raw bytes may differ);
* runtime retuning: tau_pos_s changed in flight changes the response (against the unchanged
  run, identical up to the change), a negative value is refused with its range and the flight
  goes on on the old value.

Kept short (a few simulated seconds each): the machine is shared; the whole file takes about
1-2 minutes.
"""

from __future__ import annotations

import numpy as np
import pytest

from omni_ros import convert, topics
from omni_bringup.cmd_fly import fly

pytestmark = pytest.mark.graph

# Start of figure8: at rest until ~1.2 s, then the ramp (0.5 m/s by 2.0 s).
FIGURE8_S = 2.4
CHANGE_AT_S = 1.0       # tau_pos_s := SLOW_TAU_POS_S here
REFUSE_AT_S = 1.4       # tau_pos_s := -0.1 here (must be refused)
SLOW_TAU_POS_S = 3.0    # Table IV: 0.325 s (a 1.0 s change once left only 6 % between the lags)
HOVER_S = 2.0


def _values(msg):
    if hasattr(msg, "get_fields_and_field_types"):
        return tuple(_values(getattr(msg, f)) for f in msg.get_fields_and_field_types())
    if hasattr(msg, "tolist"):
        return tuple(msg.tolist())
    if isinstance(msg, (list, tuple)):
        return tuple(_values(x) for x in msg)
    return msg


def _by_stamp(messages, name):
    out = {}
    for m in messages.get(name, []):
        stamp = convert.time_ns(m.clock if name == "/clock" else m.header.stamp)
        out.setdefault(stamp, _values(m))
    return out


def _gaps(by_stamp, name):
    """Where a run's stream of ``name`` has holes: (first, last stamp s, [(after s, before s), ...])."""
    stamps = sorted(by_stamp)
    if not stamps:
        return None
    period = 1e9 / topics.topic(name).rate_hz
    return (stamps[0] * 1e-9, stamps[-1] * 1e-9,
            [(a * 1e-9, b * 1e-9) for a, b in zip(stamps, stamps[1:]) if b - a > 1.5 * period][:5])


def _positions(summary):
    return {convert.time_ns(m.header.stamp): np.array([m.pose.pose.position.x, m.pose.pose.position.y,
                                                        m.pose.pose.position.z])
            for m in summary["_messages"]["sim/ground_truth"]}


def test_hover_holds_position_and_every_topic_runs_at_its_rate():
    s = fly("hover", duration_s=HOVER_S, timeout_s=150)
    assert s["node_exits"] is None, s["node_exits"]
    assert s["samples"] >= 0.9 * HOVER_S * topics.MOCAP_RATE_HZ
    # Paper profile (noise, 39 ms latency, efficacy loss compensated): millimetres at hover.
    assert s["rmse_position_m"] < 0.005, s["rmse_position_m"]
    assert s["max_position_error_m"] < 0.01, s["max_position_error_m"]
    assert s["rmse_attitude_rad"] < np.radians(0.5), s["rmse_attitude_rad"]
    off = {name: r for name, r in s["rates"].items() if not r["within_5_percent"]}
    assert not off, off
    assert s["rate_loop"]["rejected_inputs"] == 0 and not s["rate_loop"]["safe_hold"], s["rate_loop"]


@pytest.fixture(scope="module")
def figure8_runs():
    """An unchanged lockstep run of the start of figure8, and one retuned in flight."""
    a = fly("figure8", duration_s=FIGURE8_S, keep=("sim/ground_truth", "rate_loop/status"), timeout_s=150)
    answers = {}

    def slow_down(client):
        answers["slow"] = client.set("position_controller", "tau_pos_s", SLOW_TAU_POS_S)

    def negative(client):
        answers["negative"] = client.set("position_controller", "tau_pos_s", -0.1)
        answers["after"] = client.get("position_controller", ["tau_pos_s"])["tau_pos_s"]

    c = fly("figure8", duration_s=FIGURE8_S, keep=("sim/ground_truth", "rate_loop/status"), timeout_s=150,
            actions=[(CHANGE_AT_S, slow_down), (REFUSE_AT_S, negative)])
    return a, c, answers


def test_two_lockstep_runs_publish_identical_data():
    # Every sample counts: the monitor (the outside reader) takes what is still queued before its
    # snapshot (omni_bringup.monitor), so a loaded machine slows this test down but fails nothing.
    keep = topics.RECORDED
    a = fly("figure8", duration_s=FIGURE8_S, keep=keep, timeout_s=150)
    b = fly("figure8", duration_s=FIGURE8_S, keep=keep, timeout_s=150)
    end_ns = int((FIGURE8_S - 0.05) * 1e9)
    for name in topics.RECORDED:
        ra, rb = _by_stamp(a["_messages"], name), _by_stamp(b["_messages"], name)
        common = [s for s in ra if s in rb and s <= end_ns]
        expected = topics.topic(name).rate_hz * (FIGURE8_S - 0.05)
        assert len(common) >= 0.95 * expected, (name, len(common), expected, _gaps(ra, name), _gaps(rb, name))
        if name == "rate_loop/status":  # compute_time_s is wall-clock time: not part of the comparison
            continue
        differing = [s * 1e-9 for s in common if ra[s] != rb[s]]
        assert not differing, f"{name}: {len(differing)} of {len(common)} differ, first at {differing[0]:.3f} s"


def test_tau_pos_changed_in_flight_changes_the_response_and_a_negative_one_is_refused(figure8_runs):
    a, c, answers = figure8_runs
    assert answers["slow"] == (True, ""), answers
    ok, reason = answers["negative"]
    assert not ok and "tau_pos_s" in reason and "-0.1" in reason, reason
    assert answers["after"] == pytest.approx(SLOW_TAU_POS_S)
    assert c["node_exits"] is None and c["duration_s"] == FIGURE8_S  # the flight went on to its end
    pa, pc = _positions(a), _positions(c)
    common = sorted(set(pa) & set(pc))
    before = [s for s in common if s < CHANGE_AT_S * 1e9]
    after = [s for s in common if s >= 2.0e9]
    assert before and after
    assert max(np.linalg.norm(pa[s] - pc[s]) for s in before) < 1e-12  # lockstep: identical until the change
    # A slower position loop lags further behind the accelerating reference: measured directly as the
    # error component along the reference's direction of motion (negative = behind), which the
    # sensor noise and the cross-track errors of both runs do not enter.
    ref, direction = _reference_positions(after), _reference_directions(after)
    lag_a = -np.mean([np.dot(pa[s] - ref[s], direction[s]) for s in after])
    lag_c = -np.mean([np.dot(pc[s] - ref[s], direction[s]) for s in after])
    print(f"along-track lag 2.0-2.4 s: tau_pos 0.325 s {lag_a * 1e3:.2f} mm, {SLOW_TAU_POS_S} s {lag_c * 1e3:.2f} mm")
    assert lag_c > lag_a + 1e-3 and lag_c > 1.5 * abs(lag_a), (lag_a, lag_c)  # measured -1.3 -> 7.7, -1.7 -> 4.3 mm
    assert max(np.linalg.norm(pa[s] - pc[s]) for s in after) > 1e-3


def _reference_positions(stamps):
    from omni_position_ctrl.trajectory import make_scenario

    trajectory = make_scenario("figure8")
    return {s: trajectory.sample(s * 1e-9).position_m for s in stamps}


def _reference_directions(stamps):
    """Unit vector of the reference velocity at each stamp (the figure is moving in the window)."""
    from omni_position_ctrl.trajectory import make_scenario

    trajectory = make_scenario("figure8")
    out = {}
    for s in stamps:
        v = trajectory.sample(s * 1e-9).velocity_m_s
        assert np.linalg.norm(v) > 0.05, (s, v)
        out[s] = v / np.linalg.norm(v)
    return out


def test_two_vehicles_fly_side_by_side_in_their_namespaces():
    """/omni and /omni2 in one ROS domain, each with its own clock (/omni/clock, /omni2/clock)."""
    import threading

    from omni_bringup.graph import free_domain_id

    domain = free_domain_id()
    results: dict[str, dict] = {}

    def one(ns: str) -> None:
        try:
            results[ns] = fly("hover", duration_s=1.0, namespace=ns, domain_id=domain, private_clock=True,
                              keep=("sim/ground_truth",), timeout_s=150)
        except Exception as error:  # noqa: BLE001 -- reported by the assertion below
            results[ns] = {"error": repr(error)}

    threads = [threading.Thread(target=one, args=(ns,)) for ns in ("/omni", "/omni2")]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=200)
    for ns in ("/omni", "/omni2"):
        s = results.get(ns, {})
        assert "error" not in s and s.get("node_exits") is None, (ns, s.get("error"), s.get("node_exits"))
        assert s["namespace"] == ns and s["samples"] >= 150
        assert s["max_position_error_m"] < 0.01, (ns, s["max_position_error_m"])
        assert s["rates"]["/clock"]["within_5_percent"] and s["rates"]["imu"]["within_5_percent"], s["rates"]


def test_supervisor_says_which_node_died_and_stops_the_rest():
    import signal
    import time

    from omni_bringup.graph import Graph, free_domain_id

    lines: list[str] = []
    graph = Graph(scenario="hover", domain_id=free_domain_id(), output=None,
                  on_line=lambda node, line: lines.append(f"[{node}] {line}"))
    graph.start()
    try:
        assert graph.wait_up(timeout_s=90.0, report=False), graph.describe_exit()
        assert sorted(graph.up()) == sorted(topics.NODES)
        assert any(line.startswith("[rate_loop]") and " up:" in line for line in lines)  # prefixed output
        graph.processes["attitude_controller"].process.send_signal(signal.SIGKILL)
        deadline = time.monotonic() + 10.0
        while not graph.poll() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert [e[0] for e in graph.exited] == ["attitude_controller"]
        assert "node attitude_controller stopped (signal 9)" in graph.describe_exit()
    finally:
        graph.stop()
    assert all(p.process.poll() is not None for p in graph.processes.values())
    # The others stopped cleanly on SIGINT (rclpy shutdown, exit code 0).
    assert all(p.process.returncode == 0 for n, p in graph.processes.items() if n != "attitude_controller")


def test_free_domain_id_skips_domains_taken_by_other_processes_or_participants(monkeypatch):
    """Graphs of several engineers share this host: a reserved or live domain is never handed out."""
    import os
    import subprocess
    import sys

    import rclpy
    from rclpy.context import Context

    from omni_bringup import graph as graphmod

    mine = [graphmod.free_domain_id() for _ in range(3)]
    assert len(set(mine)) == 3 and set(mine) <= set(graphmod.DOMAIN_POOL)
    # Another process reserves a domain through the same function (its lock file stays held while it lives).
    child = subprocess.Popen([sys.executable, "-c", "import time; from omni_bringup.graph import free_domain_id; "
                              "print(free_domain_id(), flush=True); time.sleep(60)"],
                             stdout=subprocess.PIPE, text=True,
                             env=dict(os.environ, PYTHONPATH=str(__import__("pathlib").Path(__file__).parents[2])))
    context = Context()
    try:
        theirs = int(child.stdout.readline())
        # A participant started without the function (a fixed-domain test) is found by its ports.
        free = [d for d in graphmod.DOMAIN_POOL if d not in mine and d != theirs]
        live, spare = free[0], next(d for d in free[1:] if not graphmod._domain_in_use(d))
        rclpy.init(context=context, domain_id=live)
        node = rclpy.create_node("domain_probe", context=context)
        assert graphmod._domain_in_use(live)
        # Of these only `spare` is free: mine are held by this process, theirs by the child, live in use.
        monkeypatch.setattr(graphmod, "DOMAIN_POOL", (*mine, theirs, live, spare))
        assert graphmod.free_domain_id() == spare, (mine, theirs, live, spare)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
        child.kill()
        child.wait()
