"""`omni bench graph`: timing of the node graph (not a test; prints figures).

Two flights of the hover scenario, each in fresh processes on an isolated ROS domain:

* realtime (``--realtime-s`` of wall time): the rate loop's steady-clock 500 Hz loop -- its
  rate (ticks per second of wall time), the p99 of its period's deviation from 2 ms (jitter),
  the p99 of its compute time per tick (OnboardRateLoop.step: eq. 68 + allocation), its missed
  deadlines; and per topic the p99 of the transport latency of one hop (publisher's source
  timestamp to the monitor's receive timestamp, the middleware's MessageInfo);
* lockstep (``--lockstep-s`` of simulated time): simulated seconds per wall second, one node per
  process (``lockstep_rtf``) and composed -- onboard (plant + rate_loop) and offboard nodes each in
  one process on one executor (``lockstep_rtf_composed``).

Targets: rate >= 495 Hz, jitter p99 <= 1 ms, compute p99 <= 0.5 ms, every hop latency p99 <= 2 ms,
lockstep >= 2x real time (composed: goal 10x).  The machine is shared: run it more than once and
read the load average it reports.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from typing import Any

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--realtime-s", type=float, default=10.0, help="wall seconds of the realtime flight")
    parser.add_argument("--lockstep-s", type=float, default=4.0, help="simulated seconds of the lockstep flight")
    parser.add_argument("--executor", default=None, help="rclpy executor of the node processes: events | single")


def _p99_ms(values: list[float] | np.ndarray, scale: float = 1e3) -> float | None:
    arr = np.asarray(values, dtype=float)
    return round(float(np.percentile(arr, 99)) * scale, 4) if arr.size else None


def measure(realtime_s: float = 10.0, lockstep_s: float = 4.0, executor: str | None = None) -> dict[str, Any]:
    from omni_ros import topics
    from omni_bringup.cmd_fly import fly

    stats_file = os.path.join(tempfile.mkdtemp(prefix="omni-bench-"), "rate_loop.json")
    # Realtime: the plant free-runs for realtime_s of sim time (= wall time at factor 1).
    try:
        load_before = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load_before = None
    rt = _realtime(realtime_s, stats_file, executor)
    with open(stats_file) as f:
        stats = json.load(f)
    periods = np.asarray(stats["periods_s"][50:], dtype=float)  # skip the start-up ticks
    computes = np.asarray(stats["compute_s"][50:], dtype=float)
    nominal = 1.0 / topics.RATE_LOOP_HZ
    report: dict[str, Any] = {
        "rate_hz": round(float(1.0 / np.mean(periods)), 2) if periods.size else None,
        "jitter_p99_ms": _p99_ms(np.abs(periods - nominal)),
        "jitter_p50_ms": round(float(np.median(np.abs(periods - nominal))) * 1e3, 4) if periods.size else None,
        "compute_p99_ms": _p99_ms(computes),
        "compute_p50_ms": round(float(np.median(computes)) * 1e3, 4) if computes.size else None,
        "missed_deadlines": stats["missed_deadlines"],
        "degraded": rt.get("degraded"),
        "rate_loop_ticks": stats["ticks"],
        "hop_latency_p99_ms": {name: _p99_ms(v, 1e-6) for name, v in sorted(rt["latencies_ns"].items()) if v},
        "hop_latency_worst_p99_ms": max((_p99_ms(v, 1e-6) for v in rt["latencies_ns"].values() if v), default=None),
        "hop_latency_p50_ms": {name: round(float(np.median(v)) * 1e-6, 4)
                               for name, v in sorted(rt["latencies_ns"].items()) if v},
        "realtime_flight": {"sim_s": realtime_s, "rmse_position_m": rt.get("rmse_position_m"),
                            "rtf": rt.get("rtf")},
    }
    ls = fly("hover", duration_s=lockstep_s, keep=(), watch=(), timeout_s=lockstep_s * 20 + 120, executor=executor)
    report["lockstep_rtf"] = ls["rtf"]
    report["lockstep"] = {"sim_s": lockstep_s, "wall_s": ls["flight_wall_s"], "cpu_s": ls.get("cpu_s")}
    lc = fly("hover", duration_s=lockstep_s, keep=(), watch=(), timeout_s=lockstep_s * 20 + 120, executor=executor,
             compose=("onboard", "offboard"))
    report["lockstep_rtf_composed"] = lc["rtf"]
    report["lockstep_composed"] = {"sim_s": lockstep_s, "wall_s": lc["flight_wall_s"], "cpu_s": lc.get("cpu_s")}
    report["executor"] = ls.get("executor")
    report["load_average_before"] = load_before
    try:
        report["load_average"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        pass
    return report


def _realtime(duration_s: float, stats_file: str, executor: str | None = None) -> dict[str, Any]:
    """Realtime hover flight with a monitor that records transport latencies."""
    from omni_bringup.cmd_fly import flight_metrics
    from omni_bringup.graph import Graph, free_domain_id
    from omni_bringup.monitor import Monitor

    domain = free_domain_id()
    graph = Graph(time_mode="realtime", scenario="hover", domain_id=domain, output=None, end_time_s=duration_s,
                  overrides={"rate_loop": {"stats_file": stats_file}}, executor=executor)
    monitor = Monitor(graph.namespace, keep=("sim/ground_truth", "rate_loop/status"), lockstep=False, domain_id=domain)
    # As omni fly's: the monitor that measures the hops must keep up (SCHED_FIFO below the nodes').
    from omni_ros.deadline import RealtimeParams, apply_realtime, normal_scheduling
    from omni_bringup.cmd_fly import MONITOR_PRIORITY

    apply_realtime(RealtimeParams(priority=MONITOR_PRIORITY), "bench monitor")
    out: dict[str, Any] = {}
    try:
        graph.start()
        if not graph.wait_up(timeout_s=120.0, report=False):
            raise RuntimeError(f"graph did not come up: {graph.describe_exit()}")
        start = time.monotonic()
        while monitor.sim_time_s() < duration_s - 1e-6 and time.monotonic() - start < duration_s * 3 + 30:
            if graph.poll():
                raise RuntimeError(graph.describe_exit())
            time.sleep(0.05)
        wall = time.monotonic() - start
        out["rtf"] = round(monitor.sim_time_s() / wall, 3) if wall else None
    finally:
        graph.stop()  # the rate loop writes stats_file on its clean shutdown
        _, _, messages = monitor.snapshot()
        with monitor._lock:
            out["latencies_ns"] = {k: list(v) for k, v in monitor.latencies_ns.items()}
        monitor.close()
        normal_scheduling()
    out.update(flight_metrics(messages.get("sim/ground_truth", []), "hover", t0_s=1.0))
    out["degraded"] = any(bool(getattr(m, "degraded", False)) for m in messages.get("rate_loop/status", []))
    return out


def run(args: argparse.Namespace) -> int:
    report = measure(getattr(args, "realtime_s", 10.0), getattr(args, "lockstep_s", 4.0), getattr(args, "executor", None))
    if getattr(args, "json", False):
        print(json.dumps(report, indent=2))
        return 0
    print(f"rate loop (realtime): {report['rate_hz']} Hz, period jitter p99 {report['jitter_p99_ms']} ms, "
          f"compute p99 {report['compute_p99_ms']} ms, {report['missed_deadlines']} missed deadlines")
    for name, p99 in report["hop_latency_p99_ms"].items():
        print(f"  hop {name:45s} p50 {report['hop_latency_p50_ms'][name]:7.3f} ms  p99 {p99:7.3f} ms")
    print(f"lockstep: {report['lockstep_rtf']}x real time (one process per node), "
          f"{report['lockstep_rtf_composed']}x composed (onboard + offboard); executor {report['executor']}; "
          f"load average {report.get('load_average_before')} -> {report.get('load_average')}")
    return 0
