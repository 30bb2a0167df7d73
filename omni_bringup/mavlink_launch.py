"""``omni launch --link mavlink [--fc-url URL]``: the offboard graph flying through the MAVLink link.

For cmd_launch this module offers:

* :func:`add_arguments(parser)` -- the link options (``--fc-url``, ``--link-transport``, ``--link-latency``,
  ``--link-loss``, ``--link-baud``, ``--signing-key``, ``--mavlink-profile``, ``--start-delay``,
  ``--lockstep`` / ``--wall-clock``, ``--rate-factor``);
* :func:`graph_options(args)` -- keyword arguments for :class:`omni_bringup.graph.Graph`: the offboard
  nodes only (mocap_bridge, trajectory, position_controller, attitude_controller), lockstep or
  realtime (:func:`lockstep`), and the per-node overrides of link mode;
* :func:`processes(args)` -> list of :class:`LinkProcess` (name, argv): what to start besides the graph;
* :func:`run(args)` -- all of it supervised (start, wait, stop on Ctrl-C or ``--duration``), printing
  a summary (figure RMSE from ``sim/ground_truth`` in sim).

Without ``--fc-url`` (sim): ``fc_endpoint`` (FC + 500 Hz rate loop + plant, publishing ``mocap/pose``,
``sim/ground_truth`` and ``/clock``) behind a ``link_emulator`` with the latency / loss / baud rate
asked for (UDP, or a serial pseudo-terminal pair made with socat), and the ``mavlink_bridge`` node.
Default latency: the profile's ``latency_s - mocap_delay_s`` (29 ms for ``paper``), so pose capture to
command on board is the paper's 39 ms.  The trajectory starts ``--start-delay`` s after the clock (the
vehicle is armed and hovering by then).

Clock in sim (:func:`lockstep`): **lockstep** by default -- the offboard nodes run in lockstep and
``fc_endpoint --lockstep`` advances simulation time only as their answers come over the link (every
SET_ATTITUDE_TARGET carries its command's stamp, ``mavlink.setpoint_time: stamp``, and acts
``--link-latency`` after its offboard tick, in simulation time; the emulator adds no latency, only loss
and baud rate), so a loaded machine slows the flight down instead of changing it.  ``--wall-clock`` (or
``--rate-factor`` < 1): the endpoint follows the wall clock and the emulator delays the frames, as a
real vehicle and radio do.

With ``--fc-url URL``: only the bridge node towards the real flight computer at URL, the graph on wall
time (no ``/clock``); poses from a real mocap source (``-p mocap_bridge.source=qtm`` etc.).
"""

from __future__ import annotations

import argparse
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

OFFBOARD_NODES = ("mocap_bridge", "trajectory", "position_controller", "attitude_controller")
BRIDGE_NODE = "mavlink_bridge"
MONITOR_NODE = "link_flight_monitor"  # scores sim/ground_truth; a lockstep fc_endpoint waits for it
RECORDER_NODE = "omni_recorder"  # omni_bringup.recorder's node name (--record DIR)
# What a link-mode flight records (--record): the offboard graph's topics, the FC's telemetry, the truth.
RECORDED = ("/clock", "mocap/pose", "state/odometry", "reference/setpoint", "cmd/thrust", "cmd/angular_velocity",
            "sim/ground_truth", "fc/status", "fc/imu", "fc/battery", "fc/esc", "fc/status_text")
ROOT = Path(__file__).resolve().parents[1]


@dataclass
class LinkProcess:
    name: str
    argv: list[str]
    setup: list[list[str]] = field(default_factory=list)  # helper commands started first (socat)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("MAVLink link (--link mavlink)")
    g.add_argument("--fc-url", default=None, help="external flight computer (udpout:HOST:PORT, serial:DEV:BAUD); "
                                                  "default: the emulated fc_endpoint")
    g.add_argument("--link-transport", choices=("udp", "serial"), default="udp",
                   help="emulated link: UDP, or a serial pty pair (socat)")
    g.add_argument("--link-latency", type=float, default=None,
                   help="one-way latency s (default: profile latency - mocap delay, 0.029 for paper)")
    g.add_argument("--link-loss", type=float, default=0.0, help="frame loss probability")
    g.add_argument("--link-baud", type=float, default=0.0, help="bit/s, 0 = unlimited")
    g.add_argument("--signing-key", default=None, help="MAVLink 2 signing key file (both ends)")
    g.add_argument("--mavlink-profile", choices=("rates_thrust_body", "px4_attitude_thrust_body"),
                   default="rates_thrust_body")
    g.add_argument("--start-delay", type=float, default=None,
                   help="s of sim time before the trajectory starts (default 3 in lockstep, 8 on wall time)")
    clock = g.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="link_lockstep", action="store_true", default=None,
                       help="sim (default there): fc_endpoint advances simulation time only as the offboard graph "
                            "answers; the latency is applied in simulation time (the emulator adds none)")
    clock.add_argument("--wall-clock", dest="link_lockstep", action="store_false",
                       help="sim on wall time (as a real vehicle): fc_endpoint follows the monotonic clock x "
                            "--rate-factor, the emulator delays frames by the latency")
    g.add_argument("--rate-factor", type=float, default=1.0,
                   help="wall-clock mode: sim seconds per wall second of the emulated vehicle (< 1 on a busy "
                        "machine); the emulated latency is scaled so that it stays --link-latency in sim time")


def lockstep(args: Any) -> bool:
    """Whether the link flight runs lockstep: asked for, else in sim unless --rate-factor/--wall-clock say wall.

    Raises ValueError for --lockstep with --fc-url (a real vehicle is wall time) or with --rate-factor.
    """
    asked = getattr(args, "link_lockstep", None)
    factor = float(getattr(args, "rate_factor", 1.0) or 1.0)
    if getattr(args, "fc_url", None):
        if asked:
            raise ValueError(f"--lockstep with --fc-url {args.fc_url}: a real flight computer runs on wall time")
        return False
    if asked and factor != 1.0:
        raise ValueError(f"--lockstep with --rate-factor {factor:g}: the rate factor is for --wall-clock")
    return factor == 1.0 if asked is None else bool(asked)


def start_delay(args: Any) -> float:
    """--start-delay, or its default: 3 s in lockstep (armed ~1.5 s in), 8 s on wall time."""
    value = getattr(args, "start_delay", None)
    if value is not None:
        return float(value)
    return 3.0 if lockstep(args) else 8.0


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _latency(args: Any) -> float:
    if getattr(args, "link_latency", None) is not None:
        return float(args.link_latency)
    from omni_harness.runner import PROFILES

    p = PROFILES[getattr(args, "profile", "paper") or "paper"]
    return max(0.0, p.latency_s - p.mocap_delay_s)


def setpoint_airtime_s(args: Any) -> float:
    """Wall time one SET_ATTITUDE_TARGET frame takes on the radio (``--link-baud``; 0 without one).

    On wall time the emulated link delays a command by its latency and then by its bytes at the
    radio's rate: at 57600 baud a setpoint frame is 51 bytes, 8.9 ms, which the observer must
    predict over as well (without it the serial flight's RMSE was 8.5 mm against 6.3 mm on topics).
    """
    if not getattr(args, "link_baud", None):
        return 0.0
    from omni_mavlink import dialect
    from omni_mavlink.budget import frame_bytes, serial_capacity_Bps

    size = frame_bytes(dialect.load(), "MAVLink_set_attitude_target_message", bool(getattr(args, "signing_key", None)))
    return size / serial_capacity_Bps(int(args.link_baud))


def graph_options(args: Any) -> dict[str, Any]:
    """Keyword arguments for omni_bringup.graph.Graph in link mode (lockstep or realtime offboard nodes)."""
    overrides: dict[str, dict[str, Any]] = {"trajectory": {"start_time_s": start_delay(args)}}
    if getattr(args, "fc_url", None):
        # No /clock from a real vehicle: wall time, and the trajectory starts --start-delay s after the
        # trajectory node's start (start_mode node_start; its clock reads epoch seconds).
        overrides["trajectory"]["start_mode"] = "node_start"
        for node in OFFBOARD_NODES:
            overrides.setdefault(node, {})["use_sim_time"] = False
    else:
        horizon = _latency(args)
        if not lockstep(args):
            # Simulation time: the radio's wall time scaled by the rate factor.
            horizon += setpoint_airtime_s(args) * float(getattr(args, "rate_factor", 1.0) or 1.0)
        overrides["mocap_bridge"] = {"observer.prediction_horizon_s": horizon}
    return {"nodes": OFFBOARD_NODES, "time_mode": "lockstep" if lockstep(args) else "realtime",
            "overrides": overrides}


def overrides_params_file(overrides: dict[str, dict[str, Any]], scenario: str | None) -> str:
    """The link-mode values as a params file with ``/**/<node>`` sections (kept for callers; :func:`run`
    passes the overrides to :class:`omni_bringup.graph.Graph`, whose per-node file is loaded last).

    A bare ``-p key:=value`` is a wildcard override, which rcl ranks below a node's own section in a
    params file (``/**/trajectory: scenario: hover`` in control.yaml wins over ``-p scenario:=figure8``);
    a later file with the same node sections does win.
    """
    import yaml

    def nest(values: dict[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in values.items():
            parts = key.split(".")
            d = out
            for part in parts[:-1]:
                d = d.setdefault(part, {})
            d[parts[-1]] = value
        return out

    values = {node: dict(v) for node, v in overrides.items()}
    if scenario is not None:
        values.setdefault("trajectory", {})["scenario"] = scenario
    doc = {f"/**/{node}": {"ros__parameters": nest(v)} for node, v in values.items()}
    path = Path(tempfile.mkdtemp(prefix="omni-link-")) / "link_overrides.yaml"
    path.write_text("# omni_bringup.mavlink_launch: link-mode parameters\n" + yaml.safe_dump(doc, sort_keys=False))
    return str(path)


def processes(args: Any, namespace: str | None = None) -> list[LinkProcess]:
    """The link-mode processes besides the graph's nodes, in start order."""
    ns = namespace or getattr(args, "namespace", "/omni") or "/omni"
    py = sys.executable
    out: list[LinkProcess] = []
    bridge_params = ["-p", f"mavlink.profile:={args.mavlink_profile}"]
    if args.signing_key:
        bridge_params += ["-p", f"link.signing_key_file:={args.signing_key}"]
    if args.fc_url:
        url = args.fc_url
    else:
        fc_port = _free_udp_port()
        fc = [py, "-m", "omni_mavlink.fc_endpoint", "--url", f"udpin:127.0.0.1:{fc_port}", "--ros", "--namespace", ns,
              "--scenario", getattr(args, "scenario", "figure8") or "figure8",
              "--profile", getattr(args, "profile", "paper") or "paper"]
        if args.signing_key:
            fc += ["--signing-key", args.signing_key]
        factor = float(getattr(args, "rate_factor", 1.0) or 1.0)
        lock = lockstep(args)
        if factor != 1.0:
            fc += ["--rate-factor", repr(factor)]
        if lock:
            # The latency is the FC's, in sim time: a tick's command acts _latency after the tick (the
            # observer's horizon is the same value); the monitor must read the ground truth from t = 0.
            readers = [MONITOR_NODE] + ([RECORDER_NODE] if getattr(args, "record", None) else [])
            fc += ["--lockstep", "--command-delay", repr(_latency(args)), "--wait-for-nodes", ",".join(readers)]
            if args.link_baud:
                # A radio carries its bytes per wall second: a lockstep flight faster than real time
                # would stream more per second than the vehicle ever asks of it.
                fc += ["--max-rtf", "1.0"]
        if args.link_baud:
            # A flight computer on a radio streams within its share of it (PX4: MAV_x_RATE), until the
            # bridge asks for its own rates.
            fc += ["--data-rate", repr(0.5 * float(args.link_baud) / 10.0)]
        out.append(LinkProcess("fc_endpoint", fc))
        emu_latency = 0.0 if lock else _latency(args) / factor
        emu = [py, "-m", "omni_mavlink.link_emulator", "--b", f"udpout:127.0.0.1:{fc_port}",
               "--latency", repr(emu_latency), "--loss", repr(args.link_loss), "--baud", repr(args.link_baud)]
        setup: list[list[str]] = []
        if args.link_transport == "serial":
            if shutil.which("socat") is None:
                raise ValueError("--link-transport serial needs socat (apt-get install socat)")
            tmp = Path(tempfile.mkdtemp(prefix="omni_link_"))
            a, b = tmp / "bridge_tty", tmp / "radio_tty"
            setup.append(["socat", f"pty,raw,echo=0,link={a}", f"pty,raw,echo=0,link={b}"])
            baud = int(args.link_baud) if args.link_baud else 115200
            emu += ["--a", f"serial:{b}:{baud}"]
            url = f"serial:{a}:{baud}"
        else:
            em_port = _free_udp_port()
            emu += ["--a", f"udpin:127.0.0.1:{em_port}"]
            url = f"udpout:127.0.0.1:{em_port}"
        out.append(LinkProcess("link_emulator", emu, setup))
        if factor != 1.0:
            # The FC counts its 0.5 s of setpoint streaming in vehicle time: pre-stream as long in wall time.
            # Likewise the bridge's staleness limit for commands (they come 1/factor times slower).
            # And the FC's 1 Hz heartbeat (vehicle time) comes every 1/factor wall s: the link-loss
            # timeout (2.5 heartbeats) is scaled too, or a factor below 0.4 reads as a lost link.
            bridge_params += ["-p", f"mavlink.pre_stream_s:={1.0 / factor!r}",
                              "-p", f"mavlink.input_timeout_s:={0.2 / factor!r}",
                              "-p", f"mavlink.heartbeat_timeout_s:={2.5 / factor!r}"]
        if lock:
            # Each command pair goes out with its stamp as time_boot_ms (the FC places it by that).  The
            # FC's heartbeat and ACKs come in its sim time, which may run slower than the wall clock: the
            # bridge's wall-time link-loss and staleness limits are widened; a refused OFFBOARD (the FC
            # counts its 0.5 s of streaming in sim time) is asked again after 1 s instead of 5.
            bridge_params += ["-p", "mavlink.setpoint_time:=stamp", "-p", "mavlink.heartbeat_timeout_s:=30.0",
                              "-p", "mavlink.input_timeout_s:=5.0", "-p", "mavlink.refusal_retry_s:=1.0"]
        if args.link_baud and args.link_transport != "serial":
            # A radio behind UDP: the bridge plans its streams for the emulator's baud rate (a serial
            # URL carries its own).
            bridge_params += ["-p", f"link.bandwidth_Bps:={float(args.link_baud) / 10.0!r}"]
        # Simulation: the operator's intent (OFFBOARD + ARM once) is given at start; the sim FC ignores
        # ODOMETRY's time, the pose stamps are its sim time.
        bridge_params += ["-p", "mavlink.auto_offboard:=true", "-p", "link.odometry_time:=stamp"]
    argv = [py, "-m", "omni_mavlink.bridge_node", "--ros-args", "-r", f"__ns:={ns}", "-p", f"link.url:={url}",
            *bridge_params]
    if not args.fc_url:
        argv += ["-p", "use_sim_time:=false"]
    argv += _bridge_params_files(args)
    out.append(LinkProcess("mavlink_bridge", argv))
    return out


def bridge_sets(items: list[str]) -> tuple[dict[str, Any], list[str]]:
    """Split ``-p`` items: ``mavlink_bridge.X=V`` (parsed as YAML, as graph.parse_sets does) and the rest."""
    import yaml

    mine: dict[str, Any] = {}
    rest: list[str] = []
    for item in items:
        key, sep, value = item.partition("=")
        if key.startswith(BRIDGE_NODE + ".") and sep:
            mine[key[len(BRIDGE_NODE) + 1:]] = yaml.safe_load(value)
        else:
            rest.append(item)
    return mine, rest


def _bridge_params_files(args: Any) -> list[str]:
    """``--params-file`` arguments of the bridge: the graph's files (``--params``, else the shipped ones),
    then the ``-p mavlink_bridge.X=V`` values in a ``/**/mavlink_bridge`` section (a later file's node
    section wins over the files' and over the bare ``-p`` above)."""
    from omni_bringup.graph import default_params_files

    out: list[str] = []
    for f in list(getattr(args, "params", None) or default_params_files()):
        out += ["--params-file", str(f)]
    values = bridge_sets(list(getattr(args, "set", None) or []))[0]
    if values:
        out += ["--params-file", overrides_params_file({BRIDGE_NODE: values}, None)]
    return out


class _Supervisor:
    """Start LinkProcesses, prefix their output, stop them in reverse order."""

    def __init__(self, env: dict[str, str], output=sys.stdout) -> None:
        self.env = env
        self.output = output
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self.lines: dict[str, list[str]] = {}

    def start(self, lp: LinkProcess) -> None:
        from omni_bringup.graph import die_with_parent  # no helper outlives a killed launcher

        for cmd in lp.setup:
            self.procs.append((f"{lp.name}:setup", subprocess.Popen(cmd, stdout=subprocess.DEVNULL,
                                                                     stderr=subprocess.DEVNULL,
                                                                     start_new_session=True,
                                                                     preexec_fn=die_with_parent)))
            time.sleep(0.3)
        p = subprocess.Popen(lp.argv, env=self.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             bufsize=1, start_new_session=True, preexec_fn=die_with_parent)
        self.procs.append((lp.name, p))
        self.lines[lp.name] = []
        threading.Thread(target=self._read, args=(lp.name, p), daemon=True).start()

    def _read(self, name: str, p: subprocess.Popen) -> None:
        for raw in p.stdout:
            line = raw.rstrip("\n")
            self.lines[name].append(line)
            if len(self.lines[name]) > 2000:
                del self.lines[name][:1000]
            if self.output is not None and not line.startswith('{"status"'):
                self.output.write(f"[{name}] {line}\n")
                self.output.flush()

    def exited(self) -> list[tuple[str, int]]:
        return [(n, p.returncode) for n, p in self.procs if p.poll() is not None]

    def stop(self) -> None:
        for _name, p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 5.0
        for _name, p in reversed(self.procs):
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def run(args: Any, duration_s: float | None = None, output=sys.stdout) -> int:
    """Start the offboard graph + link processes; run until Ctrl-C, a process ends, or ``duration_s``."""
    from omni_bringup.graph import Graph, default_params_files

    from omni_bringup.graph import parse_sets

    duration_s = duration_s if duration_s is not None else getattr(args, "duration", None)
    if duration_s is None and not args.fc_url:
        # Sim: stop at the end of the flight (the monitor says so); this is only the guard against a stall.
        from omni_position_ctrl.trajectory import make_scenario

        flight_s = start_delay(args) + make_scenario(getattr(args, "scenario", "figure8") or "figure8").duration_s
        duration_s = 60.0 + 3.0 * flight_s / float(getattr(args, "rate_factor", 1.0) or 1.0)
    if args.fc_url:
        from omni_mavlink.link import parse_url

        parse_url(args.fc_url)  # a LinkError (ValueError) naming the URL and the valid forms
    opts = graph_options(args)
    # omni launch -p NODE.K=V; the bridge's own go to processes() (a LinkProcess, its own params file).
    sets = bridge_sets(list(getattr(args, "set", None) or []))[1]
    for item in sets:  # the node first: a parameter of a node that does not run here is no typo to check
        node = item.partition("=")[0].partition(".")[0]
        if node not in OFFBOARD_NODES:
            raise ValueError(f"-p {item}: node {node!r} does not run in link mode; "
                             f"nodes: {', '.join(OFFBOARD_NODES + (BRIDGE_NODE,))}")
    for node, values in parse_sets(sets).items():
        opts["overrides"].setdefault(node, {}).update(values)
    lock = lockstep(args)
    link_procs = processes(args)
    # One mechanism for every per-node value (scenario, start, observer horizon, -p NODE.PARAM=V): the
    # Graph writes them into a /**/<node> params file loaded after these (a bare -p would lose).
    files = list(getattr(args, "params", None) or default_params_files())
    graph = Graph(namespace=getattr(args, "namespace", "/omni") or "/omni", params_files=files,
                  scenario=getattr(args, "scenario", "figure8") or "figure8",
                  profile=getattr(args, "profile", "paper") or "paper", output=output,
                  domain_id=getattr(args, "domain_id", None), **opts)
    sup = _Supervisor(graph.env, output)
    monitor = None
    code = 0
    t_launch = time.monotonic()
    record_dir = getattr(args, "record", None)
    recorder = None
    try:
        if record_dir:
            recorder = _start_recorder(record_dir, graph, getattr(args, "scenario", "figure8") or "figure8", lock,
                                       bool(args.fc_url))
        for lp in link_procs:
            sup.start(lp)
        graph.start()
        if not args.fc_url:
            monitor = _TruthMonitor(graph.env, graph.namespace, getattr(args, "scenario", "figure8") or "figure8",
                                    start_delay(args), lock)
        t0 = time.monotonic()
        while True:
            if graph.poll() or sup.exited():
                for name, rc in sup.exited():
                    print(f"[omni] {name} stopped (exit code {rc})", file=output)
                if graph.exited:
                    print(f"[omni] {graph.describe_exit()}", file=output)
                code = 1
                break
            if duration_s and time.monotonic() - t0 > duration_s:
                break
            if monitor is not None and monitor.done():
                break
            time.sleep(0.1)
    except KeyboardInterrupt:
        code = 130
    finally:
        if recorder is not None and recorder.poll() is None:
            recorder.send_signal(signal.SIGINT)  # first: it closes the bag while the publishers still run
            try:
                recorder.wait(timeout=30)
            except subprocess.TimeoutExpired:
                recorder.kill()
        graph.stop()
        sup.stop()
        wall_s = time.monotonic() - t_launch
        last = next((l for l in reversed(sup.lines.get("fc_endpoint", [])) if l.startswith('{"status"')), None)
        if last and output is not None:
            print(f"[omni] fc_endpoint at the end: {last}", file=output)
        if monitor is not None:
            import json

            summary = dict(monitor.summary())
            monitor.close()
            summary.update(lockstep=lock, wall_s=round(wall_s, 1), start_delay_s=start_delay(args))
            if record_dir:
                summary.update(bag=str(record_dir), recorder_exit=recorder.returncode if recorder else None)
            try:
                summary["fc_status"] = json.loads(last)["status"] if last else None
            except (ValueError, KeyError):
                summary["fc_status"] = None
            summary.update(_link_summary(args, sup.lines.get("link_emulator", []), summary["fc_status"]))
            if output is not None:
                for h in monitor.history[:-1]:
                    print(f"[omni] link flight so far: t {h.get('t_max_s', 0):.1f} s, error "
                          f"{h.get('last_position_error_m', 0):.3f} m / {h.get('last_attitude_error_rad', 0):.3f} rad",
                          file=output)
                print(f"[omni] link flight: {summary}", file=output)
            run.last_summary = summary  # type: ignore[attr-defined]
    return code


def _link_summary(args: Any, emulator_lines: list[str], fc_status: dict | None) -> dict:
    """What the radio carried (link_emulator's windows) against its capacity, and the setpoints lost.

    ``link_bytes_per_s``: the busier direction's peak over the emulator's 2 s windows (the radio's
    load at its worst); ``setpoints_lost``: lockstep -- offboard ticks whose SET_ATTITUDE_TARGET never
    reached the FC; wall clock -- uplink frames the radio dropped (lost or queue overflow, any message:
    an upper bound).
    """
    import json

    last = None
    for line in reversed(emulator_lines):
        if line.startswith("{") and '"a_to_b"' in line:
            try:
                last = json.loads(line)
                break
            except ValueError:
                continue
    out: dict[str, Any] = {"link_capacity_bytes_per_s": float(args.link_baud) / 10.0 if args.link_baud else None}
    if last is not None:
        up, down = last["a_to_b"], last["b_to_a"]
        out.update(link_bytes_per_s=max(up["peak_bytes_per_s"], down["peak_bytes_per_s"]),
                   link_uplink_peak_bytes_per_s=up["peak_bytes_per_s"],
                   link_downlink_peak_bytes_per_s=down["peak_bytes_per_s"],
                   link_uplink_mean_bytes_per_s=up["mean_bytes_per_s"],
                   link_downlink_mean_bytes_per_s=down["mean_bytes_per_s"],
                   link_frames_dropped={"uplink": up["lost"] + up["overflow"], "downlink": down["lost"] + down["overflow"]})
    if fc_status and "lost_setpoints" in fc_status:
        out["setpoints_lost"] = fc_status["lost_setpoints"]
    elif last is not None:
        out["setpoints_lost"] = last["a_to_b"]["lost"] + last["a_to_b"]["overflow"]
    return out


def _start_recorder(bag: str, graph: Any, scenario: str, lock: bool, real_vehicle: bool) -> subprocess.Popen:
    """``omni record BAG`` on the link-mode topics (sim time unless flying a real vehicle)."""
    from omni_bringup.graph import die_with_parent

    ns = graph.namespace.rstrip("/")
    names = [t if t.startswith("/") else f"{ns}/{t}" for t in RECORDED]
    argv = [sys.executable, "-m", "omni_bringup.cli", "record", bag, *names, "--overwrite", "--namespace", graph.namespace,
            "--time", "lockstep" if lock else "realtime", "--meta", f"scenario={scenario}", "--meta", "link=mavlink",
            "--meta", f"time_mode={'lockstep' if lock else 'realtime'}", "--meta", f"namespace={graph.namespace}"]
    if not real_vehicle:
        argv.append("--use-sim-time")
    Path(bag).parent.mkdir(parents=True, exist_ok=True)
    log = open(Path(bag).parent / f".{Path(bag).name}.recorder.log", "w")  # a pipe could fill and block it
    return subprocess.Popen(argv, env=graph.env, stdout=log, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, preexec_fn=die_with_parent)


class _TruthMonitor:
    """Subscribes sim/ground_truth in a child process-free thread and scores it against the scenario."""

    def __init__(self, env: dict[str, str], namespace: str, scenario: str, start_s: float,
                 lockstep: bool = False) -> None:
        self.script = [sys.executable, "-m", "omni_bringup.mavlink_launch", "--_monitor", namespace, scenario, repr(start_s),
                       "lockstep" if lockstep else "wall"]
        from omni_bringup.graph import die_with_parent

        self.proc = subprocess.Popen(self.script, env=env, stdout=subprocess.PIPE, text=True, start_new_session=True,
                                     preexec_fn=die_with_parent)
        self.result: dict | None = None
        self.history: list[dict] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        import json

        for line in self.proc.stdout:
            if line.startswith("{"):
                self.result = json.loads(line)
                self.history.append(self.result)

    def done(self) -> bool:
        return self.result is not None and self.result.get("complete", False)

    def summary(self) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self._t.join(2.0)
        return self.result or {"error": "no ground truth received"}

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()


def _monitor_main(namespace: str, scenario: str, start_s: float, clock: str = "wall") -> int:
    """Child process: RMSE of sim/ground_truth against the scenario over its duration (stdout JSON)."""
    import json

    import numpy as np
    import rclpy
    from rclpy.qos import qos_profile_sensor_data

    from omni_ros import convert, topics
    from omni_model.rotation import rotation_angle
    from omni_position_ctrl.trajectory import make_scenario

    traj = make_scenario(scenario)
    rclpy.init()
    node = rclpy.create_node(MONITOR_NODE, namespace=namespace)
    errs: list[tuple[float, float, float]] = []
    closed: list[bool] = []

    def on_truth(msg) -> None:
        decoded = convert.state_from_odometry(msg)
        if decoded is None:
            return
        t, state = decoded
        tt = t - start_s
        if 0.0 <= tt <= traj.duration_s:
            ref = traj.sample(tt)
            errs.append((tt, float(np.linalg.norm(state.position_m - ref.position_m)),
                         rotation_angle(state.quaternion, ref.quaternion)))

    node.create_subscription(topics.msg_class(topics.topic("sim/ground_truth").msg_type), "sim/ground_truth",
                             on_truth, topics.subscriber_qos("sim/ground_truth", lockstep=True)
                             if clock == "lockstep" else qos_profile_sensor_data)  # lockstep: lose nothing

    def report(complete: bool) -> None:
        if errs and not closed:
            e = np.array(errs)
            try:
                print(json.dumps({"complete": complete, "samples": len(errs), "t_max_s": float(e[-1, 0]),
                                  "last_position_error_m": float(e[-1, 1]),
                                  "last_attitude_error_rad": float(e[-1, 2]),
                                  "rmse_position_m": float(np.sqrt(np.mean(e[:, 1] ** 2))),
                                  "rmse_attitude_rad": float(np.sqrt(np.mean(e[:, 2] ** 2))),
                                  "max_position_error_m": float(e[:, 1].max())}), flush=True)
            except BrokenPipeError:  # the launcher went away first
                closed.append(True)

    try:
        last = time.monotonic()
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
            if errs and errs[-1][0] >= traj.duration_s - 0.02:
                report(True)
                break
            if time.monotonic() - last > 2.0:
                last = time.monotonic()
                report(False)
    except KeyboardInterrupt:
        pass
    finally:
        report(bool(errs) and errs[-1][0] >= traj.duration_s - 0.02)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--_monitor"]:
        return _monitor_main(argv[1], argv[2], float(argv[3]), *argv[4:5])
    parser = argparse.ArgumentParser(prog="omni-link", description="offboard graph over the MAVLink link")
    parser.add_argument("--scenario", default="figure8")
    parser.add_argument("--profile", default="paper")
    parser.add_argument("--namespace", default="/omni")
    parser.add_argument("--params", nargs="+", default=None)
    parser.add_argument("--domain-id", type=int, default=None)
    parser.add_argument("--duration", type=float, default=None, help="s wall time (default: until the flight ends)")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except ValueError as error:
        print(f"omni launch --link mavlink: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
