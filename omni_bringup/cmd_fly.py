"""``omni fly <scenario> [--record DIR]``: launch the graph, wait until it is up, fly, record, stop, summarise.

The flight lasts the scenario's duration (or ``--duration``) in simulation time: the plant stops
advancing there (``end_time_s``).  With ``--record DIR`` an ``omni record`` process
(omni_bringup.recorder) records every graph topic with sim-time stamps;
in lockstep the plant waits for it before the first step, so the bag starts at t = 0.  The
summary: position and attitude RMSE of the true state (``sim/ground_truth``) against the
scenario's reference, the rate of every topic (by stamps, i.e. per simulated second), the rate
loop's counters and the real-time factor.  :func:`fly` is what the graph tests call.

``--link mavlink [--fc-url URL]``: the flight goes through the MAVLink link instead
(:func:`omni_bringup.mavlink_launch.run`: offboard nodes -> mavlink_bridge -> link_emulator -> fc_endpoint;
in sim lockstep by default -- the endpoint advances simulation time as the graph answers and applies
the 29 ms link latency in simulation time -- or ``--wall-clock`` / ``--rate-factor``); the summary is
the RMSE of ``sim/ground_truth`` against the scenario (and the wall time); ``--record DIR`` records the
link-mode topics (omni_bringup.mavlink_launch.RECORDED: offboard graph, FC telemetry, ground truth).  With ``--fc-url`` it flies the real vehicle for ``--start-delay`` + the scenario.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from omni_ros import topics

RECORDER_NODE = "omni_recorder"
# The environment that configures a DDS participant (omni_bringup.graph sets these for the nodes).
DDS_ENVIRONMENT = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_BUILTIN_TRANSPORTS")
MONITOR_NODE = "omni_monitor"
# Exit code of `omni fly` when the flight lost control (position error beyond --max-error) or the rate
# loop was DEGRADED: a flight that did not fly as commanded must not look like a success to a script.
EXIT_FLIGHT_FAILED = 3
# Beyond this the vehicle is not following the scenario any more (its RMSE is millimetres to
# centimetres in every scenario, lockstep or realtime, on a machine that keeps up).
DEFAULT_MAX_ERROR_M = 0.5
# The rate loop's statuses of the flight's last 10 ms are not read: after the end the plant sends no
# fresh gyro samples, and the loop (rightly) calls that DEGRADED.
END_MARGIN_S = 0.01
# Realtime: SCHED_FIFO priority of the monitor's threads (below the nodes': offboard 40, plant 55, rate loop 60).
MONITOR_PRIORITY = 30


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from omni_bringup.graph import add_graph_arguments

    parser.add_argument("scenario", help="scenario to fly (hover, hover-attitudes, figure8, flip-x, lee-circle)")
    parser.add_argument("--record", metavar="DIR", default=None, help="record every graph topic into this bag")
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    parser.add_argument("--timeout", type=float, default=600.0, help="give up after this many wall seconds")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument("--quiet", action="store_true", help="do not forward the nodes' output")
    parser.add_argument("--rates", action="store_true",
                        help="also watch every graph topic and report its rate (the monitor then costs about "
                             "as much CPU as a node; by default it reads only /clock, sim/ground_truth and "
                             "rate_loop/status)")
    parser.add_argument("--max-error", type=float, default=DEFAULT_MAX_ERROR_M, metavar="M",
                        help="the flight lost control if the true position is ever farther than this from the "
                             f"reference (m, default {DEFAULT_MAX_ERROR_M:g}); exit code {EXIT_FLIGHT_FAILED} then")
    add_graph_arguments(parser)
    from omni_bringup.cmd_launch import add_link_arguments

    add_link_arguments(parser)


def flight_metrics(truth: list[Any], scenario: str, t0_s: float = 0.0, t1_s: float | None = None,
                   seed: int = 0, fault: dict[str, Any] | None = None) -> dict[str, float]:
    """RMSE / max of position and attitude error of ground-truth messages against the scenario.

    ``fault``: a rotor fault the flight reported (:func:`reported_fault`); with a ``turn_s`` the attitude
    reference is the trajectory node's, turned to the fault attitude from then (omni_model.fault_attitude),
    so the attitude error is measured against what the vehicle was asked to fly."""
    from omni_ros import convert
    from omni_position_ctrl.trajectory import make_scenario
    from omni_harness.metrics import attitude_errors, position_errors, rmse

    trajectory = make_scenario(scenario, seed=seed)
    if fault is not None and fault.get("turn_s") is not None:
        from omni_model import load_vehicle, params_file
        from omni_model.fault_attitude import fault_reference

        trajectory = fault_reference(trajectory, load_vehicle(params_file(trajectory.vehicle_file)), "margin")
        trajectory.engage(min(fault["turn_s"], trajectory.duration_s), fault["rotor"])
    rows_p, rows_q, refs_p, refs_q = [], [], [], []
    for msg in truth:
        t = convert.time_s(msg.header.stamp)
        if t < t0_s or (t1_s is not None and t > t1_s):
            continue
        decoded = convert.state_from_odometry(msg)
        if decoded is None:
            continue
        ref = trajectory.sample(min(t, trajectory.duration_s))
        rows_p.append(decoded[1].position_m)
        rows_q.append(decoded[1].quaternion)
        refs_p.append(ref.position_m)
        refs_q.append(ref.quaternion)
    if not rows_p:
        return {"samples": 0}
    ep = position_errors(np.array(refs_p), np.array(rows_p))
    eq = attitude_errors(np.array(refs_q), np.array(rows_q))
    out = {"samples": len(rows_p), "rmse_position_m": rmse(ep), "max_position_error_m": float(np.max(ep)),
           "rmse_attitude_rad": rmse(eq), "max_attitude_error_rad": float(np.max(eq))}
    verdicts = getattr(trajectory, "verdicts", None)
    if verdicts is not None:   # hover-attitudes with a failed rotor: the attitudes the trajectory declined
        flown_until = t if t1_s is None else min(t, t1_s)
        out["fault_attitudes_declined"] = [{"attitude": v.index, "due_s": v.due_s, "reason": v.reason}
                                           for v in verdicts if not v.accepted and v.due_s <= flown_until]
    return out


def reported_fault(status: list[Any], scenario: str, overrides: dict[str, dict[str, Any]] | None) -> dict | None:
    """The first rotor fault ``rate_loop/status`` names: rotor, kind, source, ``detected_s`` and ``turn_s``, the
    stamp the trajectory node turns to the fault attitude at (None when it keeps the scenario's attitude:
    ``fault_attitude keep``, or a vehicle without the cube's two rotor groups).  The node's settings are
    taken from ``overrides`` (-p), else its defaults."""
    from omni_model import load_vehicle, params_file
    from omni_model.fault_attitude import fault_reference, fault_turn_index
    from omni_position_ctrl.trajectory import make_scenario
    from omni_position_ctrl.trajectory_node import TrajectoryNodeParams

    first = next((m for m in status if m.fault_rotor > 0), None)
    if first is None:
        return None
    fault = {"rotor": int(first.fault_rotor), "kind": first.fault_kind, "source": first.fault_source,
             "detected_s": float(first.fault_detected_s), "turn_s": None}
    settings = (overrides or {}).get("trajectory", {})
    base = make_scenario(scenario)
    if fault_reference(base, load_vehicle(params_file(base.vehicle_file)), settings.get("fault_attitude", "margin")):
        period_ns = int(round(topics.OFFBOARD_PERIOD_S * 1e9))
        lookahead_s = float(settings.get("lookahead_s", TrajectoryNodeParams().lookahead_s))
        fault["turn_s"] = fault_turn_index(fault["detected_s"], lookahead_s, period_ns) * period_ns * 1e-9
    return fault


def topic_rates(stamps: dict[str, list[int]], t0_s: float, t1_s: float) -> dict[str, dict[str, float]]:
    """Per topic: messages per simulated second with stamps in [t0, t1) against the nominal rate."""
    out = {}
    for name, spec in topics.TOPICS.items():
        got = [s * 1e-9 for s in stamps.get(name, [])]
        n = len({s for s in got if t0_s <= s < t1_s})
        rate = n / (t1_s - t0_s) if t1_s > t0_s else 0.0
        out[name] = {"rate_hz": round(rate, 2), "nominal_hz": spec.rate_hz,
                     "within_5_percent": bool(abs(rate - spec.rate_hz) <= 0.05 * spec.rate_hz)}
    return out


def _start_recorder(bag: str, graph: Any, scenario: str) -> subprocess.Popen:
    ns = graph.namespace
    names = [graph.clock_topic if t == "/clock" else t if t.startswith("/") else f"{ns}/{t}" for t in topics.RECORDED]
    names += list(topics.TF_TOPICS)
    argv = [sys.executable, "-m", "omni_bringup.cli", "record", bag, *names, "--use-sim-time", "--overwrite",
            "--namespace", ns, "--time", graph.time_mode, "--meta", f"scenario={scenario}",
            "--meta", f"time_mode={graph.time_mode}", "--meta", f"namespace={ns}"]
    from omni_bringup.graph import die_with_parent

    Path(bag).parent.mkdir(parents=True, exist_ok=True)
    log = open(Path(bag).parent / f".{Path(bag).name}.recorder.log", "w")  # a pipe could fill and block it
    return subprocess.Popen(argv, env=graph.env, stdout=log, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, preexec_fn=die_with_parent)


def fly(
    scenario: str,
    *,
    record_dir: str | None = None,
    duration_s: float | None = None,
    namespace: str = topics.DEFAULT_NAMESPACE,
    params_files: list[str] | None = None,
    time_mode: str = "lockstep",
    profile: str | None = None,
    law: str | None = None,
    overrides: dict[str, dict[str, Any]] | None = None,
    domain_id: int | None = None,
    timeout_s: float = 600.0,
    output: Any = None,
    keep: tuple[str, ...] = ("sim/ground_truth", "rate_loop/status"),
    actions: list[tuple[float, Callable[[Any], None]]] | None = None,
    progress: Callable[[float, float], None] | None = None,
    private_clock: bool = False,
    watch: tuple[str, ...] | None = None,
    compose: tuple[str, ...] | str = (),
    executor: str | None = None,
    max_error_m: float = DEFAULT_MAX_ERROR_M,
    offboard_priority: int | None = None,
    on_up: Callable[[Any], None] | None = None,
    foxglove_port: int | None = None,
) -> dict[str, Any]:
    """Fly ``scenario`` through the graph; returns the summary (and the kept messages under ``_messages``).

    ``actions``: (sim time s, fn(param_client)) run at that simulation time -- e.g. a parameter
    change in flight.  The plant pauses there (its ``end_time_s``) while the action runs and
    resumes afterwards, so the change takes effect at exactly that time, however long the
    parameter services take.  ``watch``: the topics the monitor subscribes to besides
    ``/clock`` and ``keep`` (default: all of them).  ``compose``/``executor``: as
    :class:`omni_bringup.graph.Graph`.  ``on_up(graph)``: called once every node is up (a test's
    hook to load or stop a process).  ``foxglove_port``: serve the flight to Foxglove there (omni
    view, its own process).  ``summary["flight_ok"]`` is False when the position error
    exceeded ``max_error_m`` (``lost_control``) or the rate loop was DEGRADED.
    """
    from omni_bringup.graph import Graph, free_domain_id
    from omni_bringup.monitor import Monitor
    from omni_position_ctrl.trajectory import make_scenario

    duration = float(duration_s if duration_s is not None else make_scenario(scenario).duration_s)
    domain = free_domain_id() if domain_id is None else domain_id
    plant_overrides = dict((overrides or {}).get("plant", {}))
    waits = [MONITOR_NODE] + ([RECORDER_NODE] if record_dir else [])
    plant_overrides.setdefault("wait_for_nodes", ",".join(waits))
    all_overrides = {**(overrides or {}), "plant": plant_overrides}
    pending = sorted(actions or [], key=lambda a: a[0])
    pauses = [t for t, _ in pending if 0.0 < t < duration]
    graph = Graph(namespace=namespace, params_files=params_files, time_mode=time_mode, scenario=scenario,
                  profile=profile, law=law, overrides=all_overrides, domain_id=domain, output=output,
                  end_time_s=pauses[0] if pauses else duration, private_clock=private_clock, compose=compose,
                  executor=executor, offboard_priority=offboard_priority)
    # This process joins the graph (the monitor, the parameter client): with the nodes' DDS settings --
    # the discovery range (LOCALHOST) and the writer profile -- or some of their endpoints go
    # undiscovered (a monitor of this process's defaults saw no state/odometry at all in one flight).
    for key in DDS_ENVIRONMENT:
        if key in graph.env:
            os.environ[key] = graph.env[key]
    keep = tuple(dict.fromkeys((*keep, "rate_loop/status")))  # the DEGRADED verdict is always read
    lockstep = time_mode == "lockstep"
    # The monitor competes with the graph for CPU: ``watch`` limits it (rates are given for those only).
    watched = tuple(topics.RECORDED) if watch is None else tuple(dict.fromkeys(("/clock", *watch, *keep)))
    monitor = Monitor(graph.namespace, topic_names=watched, keep=keep, lockstep=lockstep, node_name=MONITOR_NODE,
                      domain_id=domain, clock_topic=graph.clock_topic)
    if not lockstep:
        # Realtime: the monitor must keep up with the graph it judges (the rate loop's statuses are not
        # kept for a late reader): its threads -- the middleware's and the spin -- on SCHED_FIFO where
        # the OS permits, below every node's.  The node processes start on normal scheduling.
        from omni_ros.deadline import RealtimeParams, apply_realtime

        note = apply_realtime(RealtimeParams(priority=MONITOR_PRIORITY), "omni fly monitor")
        if note and output is not None:
            output.write(f"[omni] {note}\n")
    recorder = _start_recorder(record_dir, graph, scenario) if record_dir else None
    client = None
    summary: dict[str, Any] = {"scenario": scenario, "time_mode": time_mode, "profile": profile,
                               "namespace": graph.namespace, "domain_id": domain, "duration_s": duration,
                               "compose": list(graph.compose), "executor": graph.env.get("OMNI_EXECUTOR") or "events"}
    view = None
    try:
        graph.start()
        if foxglove_port is not None:
            from omni_bringup.cmd_view import ViewProcess

            view = ViewProcess(graph.env, graph.namespace, foxglove_port)
        start = time.monotonic()
        if not graph.wait_up(timeout_s=min(120.0, timeout_s), report=output is not None):
            raise RuntimeError(f"graph did not come up: {graph.describe_exit() or 'up: ' + ', '.join(graph.up())}")
        summary["graph_up_s"] = round(time.monotonic() - start, 2)
        if on_up is not None:
            on_up(graph)
        fly_start = None
        last_progress = 0.0
        while True:
            now_sim = monitor.sim_time_s()
            if fly_start is None and monitor.latest_stamp("/clock") is not None:
                fly_start = time.monotonic()
            if graph.poll():
                raise RuntimeError(graph.describe_exit())
            while pending and now_sim >= pending[0][0]:
                if client is None:
                    from omni_bringup.param_client import ParamClient

                    client = ParamClient(graph.namespace, domain_id=domain)
                pending.pop(0)[1](client)
                later = [t for t, _ in pending if t < duration]
                ok, why = client.set("plant", "end_time_s", later[0] if later else duration)
                if not ok:
                    raise RuntimeError(f"could not resume the plant: {why}")
            if now_sim >= duration - 1e-9:
                break
            if time.monotonic() - start > timeout_s:
                raise RuntimeError(f"flight not finished after {timeout_s:.0f} s (sim t = {now_sim:.2f} s)")
            if progress is not None and time.monotonic() - last_progress >= 2.0:
                last_progress = time.monotonic()
                progress(now_sim, duration)
            time.sleep(0.02)
        wall = time.monotonic() - (fly_start or start)
        summary.update(flight_wall_s=round(wall, 2), rtf=round(duration / wall, 3) if wall > 0 else None)
        summary["cpu_s"] = {k: round(v, 2) for k, v in graph.cpu_seconds().items()}
        time.sleep(0.5)  # the last messages reach the monitor and the recorder
    finally:
        if client is not None:
            client.close()
        if recorder is not None and recorder.poll() is None:
            import signal

            recorder.send_signal(signal.SIGINT)
            try:
                recorder.wait(timeout=30)
                summary["recorder_exit"] = recorder.returncode
            except subprocess.TimeoutExpired:
                recorder.kill()
        if view is not None:
            summary["foxglove_exit"] = view.stop()
        graph.stop()
        stamps, _, messages = monitor.snapshot()
        monitor.close()
        if not lockstep:
            from omni_ros.deadline import normal_scheduling

            normal_scheduling()  # the caller (a test, a script) goes on at normal priority
    summary["node_exits"] = graph.describe_exit() or None
    truth = messages.get("sim/ground_truth", [])
    fault = reported_fault(messages.get("rate_loop/status", []), scenario, overrides)
    summary.update(flight_metrics(truth, scenario, fault=fault))
    if fault is not None:
        after = flight_metrics(truth, scenario, t0_s=fault["detected_s"], fault=fault)
        summary["fault"] = {**fault, "rmse_position_after_m": after.get("rmse_position_m"),
                            "max_position_error_after_m": after.get("max_position_error_m")}
        if "fault_attitudes_declined" in summary:
            summary["fault"]["attitudes_declined"] = summary.pop("fault_attitudes_declined")
    summary["rates"] = {k: v for k, v in topic_rates(stamps, 0.2, max(0.4, duration - 0.2)).items() if k in watched}
    status = messages.get("rate_loop/status", [])
    if status:
        summary["rate_loop"] = rate_loop_summary(status, time_mode, duration)
    summary["missed_deadlines"] = summary.get("rate_loop", {}).get("missed_deadlines")
    summary["degraded_s"] = summary.get("rate_loop", {}).get("degraded_s")
    summary["safe_hold"] = summary.get("rate_loop", {}).get("safe_hold")
    summary["lost_control"] = bool(summary.get("samples", 0) == 0
                                   or summary.get("max_position_error_m", 0.0) > max_error_m)
    summary["max_error_bound_m"] = max_error_m
    summary["flight_ok"] = not summary["lost_control"] and not summary.get("rate_loop", {}).get("degraded", False)
    if record_dir:
        summary["bag"] = str(record_dir)
    summary["_messages"] = messages
    summary["_stamps"] = stamps
    return summary


def rate_loop_summary(status: list[Any], time_mode: str, end_s: float | None = None) -> dict[str, Any]:
    """The rate loop's figures over a flight from its status messages (10 Hz, and one at each DEGRADED change).

    ``rate_hz_p50`` / ``rate_hz_p1``: median and 1st percentile of the loop's rate over its
    deadline window (wall time) -- the p1 says how slow it got at its worst; ``degraded``: ever
    DEGRADED; ``first_degraded_t_s``: simulation time of the first DEGRADED status;
    ``safe_hold``: ever in safe hold.  ``end_s``: the flight's end: the statuses sent after the plant
    stopped there (stamped with the last tick, while no fresh gyro sample comes any more) do not
    describe the flight.
    """
    from omni_ros import convert

    last = status[-1]
    if end_s is not None:
        during = [m for m in status if convert.time_s(m.header.stamp) < end_s - END_MARGIN_S]
        status = during or status[:1]
    rates = np.array([float(getattr(m, "rate_hz", 0.0)) for m in status if int(m.ticks) > 0], dtype=float)
    degraded = [m for m in status if bool(getattr(m, "degraded", False))]
    holds = [m for m in status if bool(m.safe_hold)]
    out: dict[str, Any] = {
        "ticks": int(last.ticks), "missed_deadlines": int(last.missed_deadlines),
        "rejected_inputs": int(last.rejected_inputs), "safe_hold": bool(holds), "safe_hold_at_end": bool(last.safe_hold),
        "reason": (holds[0].reason if holds else last.reason),
        "degraded": bool(degraded), "degraded_s": round(float(max(float(getattr(m, "degraded_s", 0.0)) for m in status)), 3),
        "first_degraded_t_s": round(convert.time_s(degraded[0].header.stamp), 3) if degraded else None,
        "first_safe_hold_t_s": round(convert.time_s(holds[0].header.stamp), 3) if holds else None,
    }
    if rates.size:
        out["rate_hz_p50"] = round(float(np.percentile(rates, 50)), 1)
        out["rate_hz_p1"] = round(float(np.percentile(rates, 1)), 1)
    return out


def run(args: argparse.Namespace) -> int:
    from omni_bringup.graph import parse_sets
    from omni_position_ctrl.trajectory import SCENARIOS

    if args.scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {args.scenario!r}; valid: {', '.join(SCENARIOS)}")
    if getattr(args, "link", "topics") != "topics" or getattr(args, "fc_url", None):
        from omni_bringup.cmd_launch import check_link_arguments

        check_link_arguments(args)
        return _fly_link(args)

    def progress(t: float, total: float) -> None:
        frac = min(1.0, t / total) if total else 1.0
        print(f"[omni] flying {args.scenario} [{'#' * int(30 * frac):.<30}] t = {t:6.2f} / {total:.2f} s",
              flush=True)

    import signal

    def interrupt(signum: int, frame: Any) -> None:  # SIGTERM: the same clean stop as Ctrl-C
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
    if not (args.max_error > 0):
        raise ValueError(f"--max-error {args.max_error!r}; allowed: > 0 m")
    from omni_bringup.graph import parse_compose

    try:
        summary = fly(args.scenario, record_dir=args.record, duration_s=args.duration, namespace=args.namespace,
                      params_files=args.params, time_mode=args.time_mode, profile=args.profile or None,
                      law=args.law, overrides=parse_sets(args.set), domain_id=args.domain_id,
                      timeout_s=args.timeout, output=None if args.quiet or args.json else sys.stdout,
                      private_clock=args.private_clock,
                      progress=None if args.json else progress,
                      watch=None if args.rates else (), compose=parse_compose(args.compose),
                      executor=args.executor, max_error_m=args.max_error,
                      offboard_priority=args.offboard_priority, foxglove_port=args.foxglove)
    except RuntimeError as error:
        print(f"omni fly: {error}", file=sys.stderr)
        return 1
    public = {k: v for k, v in summary.items() if not k.startswith("_")}
    code = 0 if public["flight_ok"] else EXIT_FLIGHT_FAILED
    if args.json:
        print(json.dumps(public, indent=2, default=str))
        return code
    print(f"[omni] {args.scenario}: {public['duration_s']:.2f} s simulated in {public.get('flight_wall_s')} s "
          f"({public.get('rtf')}x real time, {args.time_mode})")
    if "rmse_position_m" in public:
        print(f"[omni] RMSE position {public['rmse_position_m'] * 1e3:.1f} mm (max "
              f"{public['max_position_error_m'] * 1e3:.1f} mm), attitude {np.degrees(public['rmse_attitude_rad']):.2f}"
              f" deg (max {np.degrees(public['max_attitude_error_rad']):.2f} deg)")
    fault = public.get("fault")
    if fault:
        turn = f"turned to its fault attitude from {fault['turn_s']:.2f} s" if fault["turn_s"] is not None \
            else "scenario attitude kept"
        print(f"[omni] rotor {fault['rotor']} {fault['kind']} detected ({fault['source']}) at "
              f"{fault['detected_s']:.3f} s, {turn}; RMSE position after {fault['rmse_position_after_m'] * 1e3:.1f} mm")
    if args.rates:
        off = [f"{name} {r['rate_hz']:g}/{r['nominal_hz']:g} Hz" for name, r in public["rates"].items()
               if not r["within_5_percent"]]
        print("[omni] every topic at its nominal rate (+-5 %)" if not off else f"[omni] off-rate topics: {'; '.join(off)}")
    if "rate_loop" in public:
        r = public["rate_loop"]
        rates = f", {r['rate_hz_p50']:g} Hz median (p1 {r['rate_hz_p1']:g} Hz)" if "rate_hz_p50" in r else ""
        print(f"[omni] rate loop: {r['ticks']} ticks{rates}, {r['missed_deadlines']} missed deadlines, "
              f"{r['rejected_inputs']} rejected inputs{', SAFE HOLD: ' + r['reason'] if r['safe_hold'] else ''}")
        if r.get("degraded"):
            print(f"[omni] rate loop DEGRADED from t = {r['first_degraded_t_s']} s, {r['degraded_s']} s in all",
                  file=sys.stderr)
    if public["lost_control"]:
        print(f"[omni] LOST CONTROL: position error up to {public.get('max_position_error_m', float('nan')):.3f} m, "
              f"beyond --max-error {args.max_error:g} m", file=sys.stderr)
    if args.record:
        print(f"[omni] bag: {args.record}")
    if code:
        print(f"[omni] flight failed (exit code {code})", file=sys.stderr)
    return code


def _fly_link(args: argparse.Namespace) -> int:
    """``omni fly SCENARIO --link mavlink``: one flight through the MAVLink link, then its summary."""
    import copy

    from omni_bringup import mavlink_launch as link_launch
    from omni_position_ctrl.trajectory import make_scenario

    largs = copy.copy(args)
    largs.duration = None  # fly's --duration is simulated seconds; the link launcher's is wall time
    if largs.domain_id is None and not args.fc_url:
        from omni_bringup.graph import free_domain_id

        largs.domain_id = free_domain_id()  # a simulated flight is isolated, as fly() does for topics
    if args.fc_url:  # a real vehicle: the flight lasts the start delay + the scenario (wall time)
        wall = link_launch.start_delay(args) + float(args.duration or make_scenario(args.scenario).duration_s) + 1.0
    else:  # sim: until the ground-truth monitor has seen the whole scenario (guarded by --timeout)
        wall = float(args.timeout)
    quiet = args.quiet or args.json
    code = link_launch.run(largs, duration_s=wall, output=None if quiet else sys.stdout)
    summary = dict(getattr(link_launch.run, "last_summary", None) or {})
    summary.update(scenario=args.scenario, link="mavlink", fc_url=args.fc_url, rate_factor=args.rate_factor,
                   exit_code=code)
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
    elif "rmse_position_m" in summary:
        clock = "lockstep" if summary.get("lockstep") else f"wall clock x {args.rate_factor:g}"
        print(f"[omni] {args.scenario} over MAVLink ({clock}): RMSE position {summary['rmse_position_m'] * 1e3:.1f} mm "
              f"(max {summary['max_position_error_m'] * 1e3:.1f} mm), attitude "
              f"{np.degrees(summary['rmse_attitude_rad']):.2f} deg over {summary.get('t_max_s', 0):.1f} s; "
              f"{summary.get('wall_s')} s wall")
        fc = summary.get("fc_status") or {}
        if summary.get("lockstep") and fc:
            lk = fc.get("lockstep", {})
            print(f"[omni] fc_endpoint: {fc.get('setpoints', 0)} setpoints applied, {fc.get('lost_setpoints', 0)} "
                  f"lost ({lk.get('lost_seen', 0)} seen, {lk.get('lost_timeout', 0)} after the wait), "
                  f"{fc.get('failsafes', 0)} failsafes, {fc.get('rtf')}x real time")
    if summary.get("bag") and not args.json:
        print(f"[omni] bag: {summary['bag']} (recorder exit {summary.get('recorder_exit')})")
    return code
