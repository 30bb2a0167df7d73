"""The offboard/onboard split flown across two emulated hosts (network namespaces, omni_bringup.netns).

The offboard computer runs ``mocap_bridge``, ``trajectory``, ``position_controller`` and
``attitude_controller``; the vehicle runs ``rate_loop`` and (in simulation) ``plant``.  This
module starts each half with the graph supervisor (``Graph(..., nodes=...)``) inside its own
namespace (every node's command line prefixed with ``ip netns exec``), plus one monitor process
per host, so the topic rates are measured where the data is consumed.  Only the topics of the
split cross the veth link: ``mocap/pose``, ``/clock`` and ``rate_loop/status`` from the vehicle,
``cmd/thrust`` and ``cmd/angular_velocity`` from the offboard computer.

DDS settings of both hosts (what two real computers would need as well):

* ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` -- the supervisor defaults to ``LOCALHOST``, which
  would keep the two hosts from ever discovering each other;
* ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4`` -- the namespaces share one /dev/shm, so Fast DDS could
  pick its shared-memory transport between them and the link would carry discovery only.
  Measured: without the setting the link carried the same bytes (Fast DDS did not use shared
  memory across the namespaces), so this only makes sure every sample crosses the link as
  between two computers; the link's counters are in the summary.

``python -m omni_bringup.two_hosts fly [hover|figure8] [--duration S] [--time lockstep|realtime]``
flies it and prints the summary as JSON (root only).  On two real computers,
``python -m omni_bringup.two_hosts side offboard|vehicle --domain-id N`` starts one half on each
(docs/two-hosts.md).
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, TextIO

OFFBOARD_NODES = ("mocap_bridge", "trajectory", "position_controller", "attitude_controller")
VEHICLE_NODES = ("rate_loop", "plant")

# What each host's monitor subscribes to: its own nodes' outputs and what arrives over the link.
# The vehicle monitor leaves out rotor/state and wrench/command (500 Hz, published with imu and
# rotor/command at the same ticks): the monitor is no part of the lockstep chain, and a Python
# subscriber to four 500 Hz topics can fall more than its 1 s of history behind in a machine
# stall.  Seen once: wrench/command at 463 Hz while rotor/command, published by the same tick,
# was at 500 Hz -- lost at the monitor, as far as the counts tell, not in the graph.
OFFBOARD_WATCH = ("/clock", "mocap/pose", "rate_loop/status", "state/odometry", "reference/setpoint",
                  "cmd/thrust", "cmd/angular_velocity")
VEHICLE_WATCH = ("/clock", "cmd/thrust", "cmd/angular_velocity", "imu", "rotor/command", "mocap/pose",
                 "sim/ground_truth", "rate_loop/status")
# Topics that cross the link, by receiving host.
CROSSING = {"offboard": ("/clock", "mocap/pose", "rate_loop/status"),
            "vehicle": ("cmd/thrust", "cmd/angular_velocity")}

TWO_HOST_ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
MONITOR_NAMES = {"offboard": "omni_monitor_offboard", "vehicle": "omni_monitor_vehicle"}


def _percentile_ms(values_ns: list[int], q: float) -> float | None:
    if not values_ns:
        return None
    import numpy as np

    return round(float(np.percentile(np.array(values_ns) * 1e-6, q)), 3)


# -- the monitor process (one per host) -----------------------------------------------------------
def run_monitor(args: argparse.Namespace) -> int:
    """Subscribe in this host's namespace until sim time reaches the end, then write a JSON summary."""
    from omni_bringup.cmd_fly import flight_metrics, topic_rates
    from omni_bringup.monitor import Monitor

    stop = {"now": False}

    def on_signal(signum: int, frame: Any) -> None:
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    watch = tuple(args.topics.split(","))
    keep = tuple(k for k in ("sim/ground_truth", "rate_loop/status") if k in watch)
    monitor = Monitor(args.namespace, topic_names=watch, keep=keep, lockstep=args.time == "lockstep",
                      node_name=args.node_name, domain_id=args.domain_id)
    print(f"monitor {args.node_name} up: watching {', '.join(watch)}", flush=True)
    deadline = time.monotonic() + args.timeout
    reached = False
    while not stop["now"] and time.monotonic() < deadline:
        if monitor.sim_time_s() >= args.duration - 1e-9:
            reached = True
            break
        time.sleep(0.02)
    time.sleep(0.5)  # the last samples of the run arrive
    stamps, arrivals, messages = monitor.snapshot()
    latencies = {k: list(v) for k, v in monitor.latencies_ns.items()}
    monitor.close()
    out: dict[str, Any] = {"node": args.node_name, "reached_end": reached, "sim_time_s": max(
        (s[-1] * 1e-9 for n, s in stamps.items() if n == "/clock" and s), default=0.0)}
    clock, seen = stamps.get("/clock", []), arrivals.get("/clock", [])
    if len(clock) >= 2:  # real-time factor as this host saw it: simulated span over wall span of /clock
        wall = seen[-1] - seen[0]
        out["clock_wall_s"] = round(wall, 3)
        out["rtf"] = round((clock[-1] - clock[0]) * 1e-9 / wall, 3) if wall > 0 else None
    rates = topic_rates(stamps, 0.2, max(0.4, args.duration - 0.2))
    out["rates"] = {k: v for k, v in rates.items() if k in watch}
    # For a topic off its rate: messages received and the first gaps in the stamps (loss at the
    # reader shows as gaps here; a publisher that skipped ticks as well -- the counts tell apart).
    out["received"] = {k: len(v) for k, v in stamps.items()}
    out["gaps"] = {}
    for name, r in out["rates"].items():
        if not r["within_5_percent"] and r["nominal_hz"]:
            period = 1.0 / r["nominal_hz"]
            got = sorted({s * 1e-9 for s in stamps.get(name, [])})
            out["gaps"][name] = [[round(a, 4), round(b, 4)] for a, b in zip(got, got[1:])
                                 if b - a > 1.5 * period][:10]
    out["latency_ms"] = {k: {"p50": _percentile_ms(v, 50), "p99": _percentile_ms(v, 99), "n": len(v)}
                         for k, v in latencies.items()}
    if "sim/ground_truth" in messages:
        out["flight"] = flight_metrics(messages["sim/ground_truth"], args.scenario)
    status = messages.get("rate_loop/status", [])
    if status:
        last = status[-1]
        out["rate_loop"] = {"ticks": int(last.ticks), "missed_deadlines": int(last.missed_deadlines),
                            "rejected_inputs": int(last.rejected_inputs), "safe_hold": bool(last.safe_hold),
                            "reason": last.reason}
    Path(args.out).write_text(json.dumps(out, indent=1))
    return 0


# -- the flight -------------------------------------------------------------------------------------
def fly_two_hosts(scenario: str = "hover", duration_s: float = 2.0, time_mode: str = "lockstep",
                  profile: str | None = None, timeout_s: float = 90.0, output: TextIO | None = None,
                  overrides: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """Fly ``scenario`` with the offboard nodes in one namespace and the vehicle side in another.

    Returns a summary: per host the topic rates (per simulated second) and transport latencies
    its monitor saw, the flight metrics (vehicle side, ground truth against the scenario), the
    veth byte counters, the wall times, and ``namespaces_left`` (checked after clean-up).
    ``overrides``: per-node parameter values (as ``Graph``).  A node that dies raises
    RuntimeError naming the host and the node; the namespaces are removed in every case.
    """
    from omni_bringup.graph import Graph, free_domain_id
    from omni_bringup.netns import NetnsPair, list_namespaces

    domain = free_domain_id()
    work = Path(tempfile.mkdtemp(prefix="omni-two-hosts-"))
    summary: dict[str, Any] = {"scenario": scenario, "time_mode": time_mode, "duration_s": duration_s,
                               "domain_id": domain}
    overrides = {k: dict(v) for k, v in (overrides or {}).items()}
    overrides.setdefault("plant", {})["wait_for_nodes"] = ",".join(MONITOR_NAMES.values())
    pair = NetnsPair()
    t_start = time.monotonic()
    try:
        with pair:
            summary["hosts"] = {side: {"namespace": h.namespace, "interface": h.interface, "address": h.address}
                                for side, h in (("offboard", pair.a), ("vehicle", pair.b))}
            graphs: dict[str, Graph] = {}
            monitors: dict[str, subprocess.Popen] = {}
            try:
                for side, host, nodes, watch in (("offboard", pair.a, OFFBOARD_NODES, OFFBOARD_WATCH),
                                                 ("vehicle", pair.b, VEHICLE_NODES, VEHICLE_WATCH)):
                    graph = Graph(scenario=scenario, time_mode=time_mode, profile=profile, overrides=overrides,
                                  nodes=nodes, domain_id=domain, output=output, end_time_s=duration_s)
                    graph.env.update(TWO_HOST_ENV)
                    for proc in graph.processes.values():
                        proc.argv = host.exec_prefix() + proc.argv
                    graphs[side] = graph
                    argv = host.exec_prefix() + [
                        sys.executable, "-m", "omni_bringup.two_hosts", "monitor", "--node-name", MONITOR_NAMES[side],
                        "--namespace", graph.namespace, "--domain-id", str(domain), "--topics", ",".join(watch),
                        "--time", time_mode, "--duration", str(duration_s), "--scenario", scenario,
                        "--timeout", str(timeout_s), "--out", str(work / f"{side}.json")]
                    from omni_bringup.graph import die_with_parent

                    log = open(work / f"{side}.monitor.log", "w")
                    monitors[side] = subprocess.Popen(argv, env=graph.env, stdout=log, stderr=subprocess.STDOUT,
                                                      start_new_session=True, preexec_fn=die_with_parent)
                before = pair.a.link_counters()
                for graph in graphs.values():
                    graph.start()
                for side, graph in graphs.items():
                    if not graph.wait_up(timeout_s=max(10.0, timeout_s - (time.monotonic() - t_start)),
                                         report=output is not None):
                        raise RuntimeError(f"{side} host did not come up: {graph.describe_exit() or graph.up()}")
                summary["graph_up_s"] = round(time.monotonic() - t_start, 2)
                t_fly = time.monotonic()
                while any(m.poll() is None for m in monitors.values()):
                    for side, graph in graphs.items():
                        if graph.poll():
                            raise RuntimeError(f"{side} host: {graph.describe_exit()}")
                    if time.monotonic() - t_start > timeout_s + 5.0:
                        raise RuntimeError(f"flight not finished after {timeout_s:.0f} s")
                    time.sleep(0.05)
                summary["flight_wall_s"] = round(time.monotonic() - t_fly, 2)
                after = pair.a.link_counters()
                summary["link"] = {k: after[k] - before[k] for k in after}
            finally:
                for graph in graphs.values():
                    graph.stop()
                for m in monitors.values():
                    if m.poll() is None:
                        m.send_signal(signal.SIGTERM)
                        try:
                            m.wait(timeout=5)
                        except subprocess.TimeoutExpired:
                            m.kill()
                            m.wait()
            summary["node_exits"] = "; ".join(f"{s}: {g.describe_exit()}" for s, g in graphs.items()
                                              if g.describe_exit()) or None
            for side in graphs:
                path = work / f"{side}.json"
                if path.is_file():
                    summary[side] = json.loads(path.read_text())
                else:
                    log = (work / f"{side}.monitor.log").read_text()[-2000:]
                    summary[side] = {"error": f"no monitor result; log: {log}"}
    except BaseException:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
        raise
    summary["namespaces_left"] = [n for n in list_namespaces() if n in (pair.a.namespace, pair.b.namespace)]
    if all("error" not in summary.get(side, {}) for side in ("offboard", "vehicle")):
        import shutil

        shutil.rmtree(work, ignore_errors=True)  # kept (with the monitors' logs) only when one failed
    else:
        summary["work_dir"] = str(work)
    summary["total_wall_s"] = round(time.monotonic() - t_start, 2)
    return summary


# -- one half on a real computer ---------------------------------------------------------------------
SIDES = {"offboard": OFFBOARD_NODES, "vehicle": VEHICLE_NODES}


def run_side(args: argparse.Namespace) -> int:
    """Start one half of the split on this computer (``omni launch`` for a subset of the nodes).

    Discovery range SUBNET (the supervisor's LOCALHOST default would never find the other
    computer); the domain must be the same on both computers.  In lockstep the plant (vehicle
    side) waits until the offboard nodes subscribe, so the two halves may start in any order.
    """
    from omni_bringup.graph import Graph, parse_sets

    graph = Graph(namespace=args.namespace, scenario=args.scenario, time_mode=args.time, profile=args.profile,
                  overrides=parse_sets(args.set), nodes=SIDES[args.side], domain_id=args.domain_id,
                  end_time_s=args.end_time)
    graph.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    if args.udp_only:
        graph.env["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
    print(f"[omni] {args.side} side: {', '.join(graph.processes)} in {graph.namespace}, ROS_DOMAIN_ID "
          f"{graph.domain_id}, {args.time}, scenario {args.scenario}", flush=True)

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
    code = 0
    try:
        graph.start()
        if graph.wait_up(timeout_s=90.0):
            print(f"[omni] {args.side} side up; Ctrl-C stops it", flush=True)
        while not graph.poll():
            time.sleep(0.1)
        print(f"[omni] {graph.describe_exit()}; stopping the others", file=sys.stderr, flush=True)
        code = 1
    except KeyboardInterrupt:
        print("[omni] interrupted; stopping", flush=True)
    finally:
        graph.stop()
    return code


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m omni_bringup.two_hosts", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    fly = sub.add_parser("fly", help="fly a scenario across two network namespaces (root)")
    fly.add_argument("scenario", nargs="?", default="hover")
    fly.add_argument("--duration", type=float, default=2.0, help="simulated seconds")
    fly.add_argument("--time", choices=("lockstep", "realtime"), default="lockstep")
    fly.add_argument("--profile", default=None)
    fly.add_argument("--timeout", type=float, default=90.0)
    fly.add_argument("--verbose", action="store_true", help="forward the nodes' output")
    side = sub.add_parser("side", help="start one half of the split on this computer (two real computers)")
    side.add_argument("side", choices=tuple(SIDES))
    side.add_argument("--domain-id", type=int, required=True, help="ROS_DOMAIN_ID, the same on both computers")
    side.add_argument("--namespace", default="/omni")
    side.add_argument("--scenario", default="hover")
    side.add_argument("--time", choices=("lockstep", "realtime"), default="lockstep")
    side.add_argument("--profile", default=None)
    side.add_argument("--end-time", type=float, default=None, help="(vehicle side) plant stops at this sim time")
    side.add_argument("-p", "--set", action="append", default=[], metavar="NODE.PARAM=VALUE")
    side.add_argument("--udp-only", action="store_true", help="FASTDDS_BUILTIN_TRANSPORTS=UDPv4")
    mon = sub.add_parser("monitor", help="(internal) one host's monitor")
    mon.add_argument("--node-name", required=True)
    mon.add_argument("--namespace", required=True)
    mon.add_argument("--domain-id", type=int, required=True)
    mon.add_argument("--topics", required=True)
    mon.add_argument("--time", default="lockstep")
    mon.add_argument("--duration", type=float, required=True)
    mon.add_argument("--scenario", default="hover")
    mon.add_argument("--timeout", type=float, default=90.0)
    mon.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    if args.command == "monitor":
        return run_monitor(args)
    if args.command == "side":
        return run_side(args)
    from omni_bringup.netns import NetnsUnavailable

    try:
        summary = fly_two_hosts(args.scenario, args.duration, args.time, args.profile, args.timeout,
                                output=sys.stdout if args.verbose else None)
    except (NetnsUnavailable, RuntimeError) as error:
        print(f"two hosts: {error}", file=sys.stderr)
        return 1
    print(json.dumps(summary, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
