"""``omni demo``: the `make demo` flight -- figure8, profile paper, through the full node graph.

1. The ROS-free reference: ``omni sim figure8 --profile paper`` (omni_harness.runner), in process.
2. The graph flight: a recorder process (``omni record --use-sim-time``, all graph topics), then
   the six nodes in lockstep (omni_bringup.graph.Graph) with the plant stopping at the end of
   the scenario; a progress line while flying; then everything is stopped.
3. ``runs/latest/``: ``bag/`` (rosbag2 MCAP), ``report.png`` (omni plot) and ``summary.json``:
   RMSE of the graph flight and of the ROS-free run and their ratio, the real vehicle's figures
   for comparison, message rate per topic vs nominal, rate-loop and lockstep timing.

``--ros-free`` (or a graph that does not come up) runs the ROS-free part only: the attainable-set
design check, an allocation example and the simulation, and says so in summary.json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

# The seed's real vehicle on the figure of eight (field notes): what the sim must beat by 3x.
REAL_VEHICLE_RMSE_POSITION_M = 0.064
REAL_VEHICLE_RMSE_ATTITUDE_RAD = 0.069
# The demo flies composed (the onboard and the offboard nodes each in one process, one executor):
# the same node classes and messages as separate processes, at several times the lockstep speed.
DEFAULT_COMPOSE = "onboard,offboard"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/latest", help="output directory (default runs/latest)")
    parser.add_argument("--scenario", default="figure8", help="scenario to fly (default figure8)")
    parser.add_argument("--profile", default="paper", help="runner profile (default paper)")
    parser.add_argument("--timeout", type=float, default=240.0, help="give up on the graph flight after S s")
    parser.add_argument("--ros-free", action="store_true", help="skip the node graph (cores only)")
    parser.add_argument("--compose", default=DEFAULT_COMPOSE, metavar="GROUPS",
                        help=f"node groups composed into one process each (default {DEFAULT_COMPOSE}; '' for one "
                             "process per node, as omni launch)")
    parser.add_argument("--executor", default=None, help="rclpy executor of the node processes: events | single")


def _log(msg: str) -> None:
    print(f"[demo] {msg}", flush=True)


def ros_free_reference(scenario: str, profile: str):
    """`omni sim SCENARIO --profile PROFILE` in process: (metrics, SimResult)."""
    from omni_harness.runner import SimConfig, run

    result = run(SimConfig(scenario=scenario, profile=profile))
    return dict(result.metrics), result


def allocation_example() -> dict:
    """The allocator on three wrenches of the paper's octorotor (hover, sideways push, a torque)."""
    import numpy as np

    from omni_allocator.allocation import ControlAllocator
    from omni_model import default_vehicle_file, load_vehicle

    v = load_vehicle(default_vehicle_file())
    alloc = ControlAllocator(v)
    hover = v.body.mass_kg * 9.81
    rows = {}
    thrust = np.zeros(v.rotor_count)
    for i, (name, w) in enumerate({
        "hover": [0, 0, hover, 0, 0, 0],
        "push_x_10N": [10, 0, hover, 0, 0, 0],
        "torque_z_1Nm": [0, 0, hover, 0, 0, 1.0],
    }.items()):
        r = alloc.allocate(np.array(w, dtype=float), thrust, 0.1 * i)
        thrust = r.rotor_thrust
        rows[name] = {"rotor_thrust_N": [round(float(x), 3) for x in r.rotor_thrust],
                      "achieved_wrench": [round(float(x), 3) for x in r.wrench], "saturated": bool(r.saturated)}
    return rows


def design_check() -> str:
    """`omni design attainable` output (if that subcommand exists)."""
    try:
        import importlib

        importlib.import_module("omni_bringup.cmd_design")
    except ImportError:
        return "omni design not available"
    proc = subprocess.run([sys.executable, "-m", "omni_bringup.cli", "design", "attainable"],
                          capture_output=True, text=True, timeout=120)
    return (proc.stdout + proc.stderr).strip()


class _RecorderProcess:
    """`omni record` in a child process; its progress lines feed the demo's progress line."""

    def __init__(self, bag: Path, topics: list[str], env: dict, meta: dict[str, str]):
        argv = [sys.executable, "-m", "omni_bringup.cli", "record", str(bag), *topics, "--use-sim-time",
                "--overwrite", "--progress", "1.0"]
        for k, v in meta.items():
            argv += ["--meta", f"{k}={v}"]
        self.proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     bufsize=1, start_new_session=True)
        self.sim_time_s = 0.0
        self.messages = 0
        self.subscribed: list[str] = []
        self.ready = threading.Event()
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            if line.startswith("[record] ready"):
                self.ready.set()
            elif line.startswith("[record]"):
                parts = line.split()
                try:
                    self.sim_time_s = float(parts[parts.index("t") + 1])
                    self.messages = int(parts[parts.index("t") + 3])
                except (ValueError, IndexError):
                    pass
            elif "recording /" in line:
                self.subscribed.append(line.split("recording ", 1)[1].split()[0])

    def cpu_s(self) -> float | None:
        """CPU time (user + system) the recorder used so far, from /proc."""
        try:
            fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError, ValueError):
            return None

    def stop(self, timeout_s: float = 20.0) -> int:
        self.cpu_at_stop_s = self.cpu_s()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout=2.0)
        return self.proc.returncode


def graph_flight(out: Path, scenario: str, profile: str, timeout_s: float, duration_s: float | None = None,
                 quiet: bool = False, compose: str = "", executor: str | None = None) -> dict:
    """Fly ``scenario`` through the graph in lockstep while recording ``out/bag``; returns timing facts.

    ``duration_s`` cuts the scenario short (tests); ``quiet`` drops the progress lines.
    """
    from omni_bringup import graph as graphmod
    from omni_ros import topics
    from omni_position_ctrl.trajectory import make_scenario

    if duration_s is None:
        duration_s = float(make_scenario(scenario).duration_s)
    bag = out / "bag"
    domain = graphmod.free_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")   # as the graph's nodes (omni_bringup.graph)
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    ns = topics.DEFAULT_NAMESPACE
    names = [t if t.startswith("/") else f"{ns}/{t}" for t in topics.RECORDED] + list(topics.TF_TOPICS)
    recorder = _RecorderProcess(bag, names, env,
                                {"scenario": scenario, "profile": profile, "time_mode": "lockstep", "namespace": ns,
                                 "end_time_s": repr(duration_s)})
    finished = threading.Event()
    node_errors: list[str] = []

    def on_line(node: str, line: str) -> None:
        if "end_time_s reached" in line:  # the plant's line (its own process or the composed onboard one)
            finished.set()
        if "Traceback" in line or "[ERROR]" in line:
            node_errors.append(f"[{node}] {line}")

    # The recorder subscribes first, and the lockstep plant waits until it sees the recorder
    # node (wait_for_nodes) before the first step: the bag starts at t = 0.
    if not recorder.ready.wait(timeout=60.0):
        recorder.stop()
        raise RuntimeError("recorder did not start: " + " | ".join(recorder.lines[-5:]))
    g = graphmod.Graph(namespace=ns, time_mode="lockstep", scenario=scenario, profile=profile,
                       domain_id=domain, output=None, on_line=on_line, end_time_s=duration_s,
                       overrides={"plant": {"wait_for_nodes": "omni_recorder"}}, compose=compose,
                       executor=executor)
    start = time.monotonic()
    facts: dict = {"scenario_duration_s": duration_s, "domain_id": domain, "compose": list(g.compose),
                   "executor": g.env.get("OMNI_EXECUTOR") or "events",
                   "processes": {name: list(p.members) for name, p in g.processes.items()}}
    try:
        g.start()
        if not g.wait_up(timeout_s=90.0, report=False):
            raise RuntimeError(f"graph did not come up: up {g.up()}; {g.describe_exit()}")
        up_s = time.monotonic() - start
        _log(f"graph up in {up_s:.1f} s: {', '.join(g.up())}; flying {scenario} ({duration_s:.1f} s sim time)")
        fly_start = time.monotonic()
        last = 0.0
        while not finished.is_set():
            if g.poll():
                raise RuntimeError(g.describe_exit())
            now = time.monotonic()
            if now - fly_start > timeout_s:
                raise RuntimeError(f"flight not finished after {timeout_s:.0f} s (sim t = {recorder.sim_time_s:.1f} s)")
            if now - last >= 2.0 and not quiet:
                last = now
                frac = min(1.0, recorder.sim_time_s / duration_s) if duration_s else 0.0
                bar = "#" * int(30 * frac) + "." * (30 - int(30 * frac))
                _log(f"flying [{bar}] t = {recorder.sim_time_s:5.1f}/{duration_s:.1f} s  "
                     f"wall {now - fly_start:5.1f} s  {recorder.messages} messages recorded")
            time.sleep(0.1)
        fly_wall = time.monotonic() - fly_start
        facts.update(graph_up_s=up_s, flight_wall_s=fly_wall, lockstep_rtf=duration_s / fly_wall if fly_wall else None)
        _log(f"flight done: {duration_s:.1f} s sim in {fly_wall:.1f} s wall (x{duration_s / fly_wall:.2f} real time)")
        time.sleep(0.5)  # the last messages reach the recorder
    finally:
        rc = recorder.stop()
        g.stop()
    facts["recorder_exit"] = rc
    facts["recorder_cpu_s"] = recorder.cpu_at_stop_s
    facts["node_errors"] = node_errors[:10]
    return facts


def rate_table(topic_stats: dict, ns: str = "/omni") -> dict:
    """Measured vs nominal rate per graph topic (stamp-based, i.e. sim time)."""
    from omni_ros import topics

    table = {}
    for rel, spec in topics.TOPICS.items():
        name = rel if rel.startswith("/") else f"{ns}/{rel}"
        got = topic_stats.get(name)
        rate = got["rate_hz"] if got else 0.0
        table[name] = {
            "count": got["count"] if got else 0,
            "rate_hz": round(rate, 2),
            "nominal_hz": spec.rate_hz,
            "within_5_percent": bool(spec.rate_hz and abs(rate - spec.rate_hz) <= 0.05 * spec.rate_hz),
        }
    return table


def run(args: argparse.Namespace) -> int:
    from omni_position_ctrl.trajectory import SCENARIOS

    if args.scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {args.scenario!r}; valid: {', '.join(SCENARIOS)}")
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    t0 = time.monotonic()
    summary: dict = {"scenario": args.scenario, "profile": args.profile,
                     "real_vehicle": {"rmse_position_m": REAL_VEHICLE_RMSE_POSITION_M,
                                      "rmse_attitude_rad": REAL_VEHICLE_RMSE_ATTITUDE_RAD}}

    _log(f"ROS-free reference: omni sim {args.scenario} --profile {args.profile}")
    ref, sim_result = ros_free_reference(args.scenario, args.profile)
    summary["ros_free"] = ref
    _log(f"ROS-free RMSE {ref['rmse_position_m']:.4f} m, {ref['rmse_attitude_rad']:.4f} rad "
         f"({ref['sim_s']:.1f} s sim in {ref['wall_s']:.1f} s)")

    graph_ok = False
    if not args.ros_free:
        try:
            summary["graph"] = graph_flight(out, args.scenario, args.profile, args.timeout,
                                            compose=args.compose, executor=args.executor)
            summary["real_time_factor"] = summary["graph"].get("lockstep_rtf")
            graph_ok = True
        except Exception as error:  # noqa: BLE001 -- report and fall back to the ROS-free demo
            summary["graph_error"] = str(error)
            _log(f"graph flight failed: {error}")

    if graph_ok:
        from omni_bringup.report import report

        metrics = report(out / "bag", out / "report.png", title=f"{args.scenario} via the node graph (lockstep)")
        summary["graph"].update({k: v for k, v in metrics.items() if k != "topics"})
        summary["rates"] = rate_table(metrics["topics"])
        summary["bag"] = {
            "path": str(out / "bag"),
            "size_bytes": sum(f.stat().st_size for f in (out / "bag").glob("*")),
            "messages": sum(t["count"] for t in metrics["topics"].values()),
        }
        if "rmse_position_m" in metrics:
            rp = metrics["rmse_position_m"] / ref["rmse_position_m"]
            ra = metrics["rmse_attitude_rad"] / ref["rmse_attitude_rad"]
            summary["comparison"] = {
                "graph_over_ros_free_position": rp,
                "graph_over_ros_free_attitude": ra,
                "within_20_percent": bool(abs(rp - 1) <= 0.2 and abs(ra - 1) <= 0.2),
                "graph_over_real_vehicle_position": metrics["rmse_position_m"] / REAL_VEHICLE_RMSE_POSITION_M,
                "at_most_a_third_of_real_vehicle": bool(
                    metrics["rmse_position_m"] <= REAL_VEHICLE_RMSE_POSITION_M / 3
                    and metrics["rmse_attitude_rad"] <= REAL_VEHICLE_RMSE_ATTITUDE_RAD / 3),
            }
        _log(f"graph RMSE {metrics.get('rmse_position_m', float('nan')):.4f} m, "
             f"{metrics.get('rmse_attitude_rad', float('nan')):.4f} rad "
             f"(x{summary.get('comparison', {}).get('graph_over_ros_free_position', float('nan')):.2f} "
             f"of ROS-free); bag {summary['bag']['messages']} messages, {summary['bag']['size_bytes'] / 1e6:.1f} MB")
        try:
            # Determinism check: the rate loop re-run alone on the recorded inputs (omni replay --rerun).
            from omni_bringup.cmd_replay import rerun_node

            rr = rerun_node(out / "bag", "rate_loop", args.profile, None, [])
            summary["rerun_rate_loop"] = {"identical": rr["identical"], "compute_s": rr["compute_s"],
                                          "outputs": rr["outputs"], "input_gaps": rr["input_gaps"]}
            # A gap in a lockstep bag's inputs is a message the recording lacks, not a node that
            # computes differently: say which.
            gaps = "; ".join(f"{name} lacks messages between " + ", ".join(f"{a:.3f}-{b:.3f} s" for a, b in found)
                             for name, found in rr["input_gaps"].items())
            _log("omni replay --rerun rate_loop: outputs " + ("identical to the recording" if rr["identical"]
                                                            else "DIFFER from the recording")
                 + (f" (the bag's inputs: {gaps})" if gaps else ""))
        except Exception as error:  # noqa: BLE001 -- a report, not a reason to fail the demo
            summary["rerun_rate_loop"] = {"error": str(error)}
        bad = [n for n, r in summary["rates"].items() if not r["within_5_percent"]]
        _log("topic rates: " + ("all within 5 % of nominal" if not bad else
                                "off nominal: " + ", ".join(f"{n} {summary['rates'][n]['rate_hz']} Hz" for n in bad)))
    else:
        summary["mode"] = "ros-free"
        _log("design check: omni design attainable")
        summary["design"] = design_check()
        print(summary["design"])
        summary["allocation_example"] = allocation_example()
        for name, row in summary["allocation_example"].items():
            _log(f"allocation {name}: thrusts {row['rotor_thrust_N']} N")
        from omni_bringup.sim_plot import plot_run

        plot_run(sim_result, out / "report.png")

    if summary.get("real_time_factor"):
        rtf = summary["real_time_factor"]
        _log(f"the graph flew {args.scenario} at x{rtf:.2f} real time "
             f"({'faster' if rtf > 1 else 'SLOWER'} than real time; lockstep, "
             f"{'composed ' + args.compose if args.compose else 'one process per node'})")
    summary["demo_wall_s"] = time.monotonic() - t0
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    _log(f"wrote {out}/summary.json and {out}/report.png in {summary['demo_wall_s']:.0f} s")
    return 0
