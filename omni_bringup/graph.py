"""Process supervisor for the node graph: used by `omni launch`, `omni fly`, the graph tests and the bench.

Each node runs in its own process (``python -m <module> --ros-args ...``, the same code the
console scripts run), with the namespace remapped, the params files, and per-node ``-p``
overrides for the time mode, scenario and profile.  The supervisor forwards every line a node
prints with a ``[node]`` prefix, notices when a node is up (it logs ``<what> up:`` at the end of
its constructor), and when one process ends it says which, with what exit code and its last
error line -- then the caller stops the others.

Profiles map the ROS-free runner's profiles (omni_harness.runner.PROFILES) onto node parameters,
so that the graph flies what `omni sim --profile` flies: efficacy loss in the plant and its
compensation in the allocator, sensor noise, mocap delay, and the command latency split into
the part before the observer (mocap delay, bridged by capture stamps) and after it
(``observer.prediction_horizon_s`` = ``rate_loop.command_delay_s``).
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, TextIO

from omni_ros import topics

GRAPH_NODES = tuple(topics.NODES)
# Composed mode (``--compose onboard,offboard``): the nodes of a group share one process and one
# executor.  Onboard: what the flight computer runs (the rate loop; the plant stands in for the
# vehicle); offboard: the ground computer's observer, trajectory and position/attitude control.
COMPOSE_GROUPS: dict[str, tuple[str, ...]] = {
    "onboard": ("plant", "rate_loop"),
    "offboard": ("mocap_bridge", "trajectory", "position_controller", "attitude_controller"),
}


# Realtime: SCHED_FIFO priority of the processes that declare none themselves (the offboard nodes;
# the plant and the rate loop have their ``realtime.priority`` parameters, 55 and 60).  In the sim the
# offboard computer shares this machine: a controller starved by other processes is a late
# controller, whatever the rate loop does.  0: normal scheduling.
OFFBOARD_PRIORITY = 40


def parse_compose(text: str | None) -> tuple[str, ...]:
    """``"onboard,offboard"`` -> ("onboard", "offboard"); a clear error naming the value otherwise."""
    groups = tuple(g.strip() for g in (text or "").split(",") if g.strip())
    for g in groups:
        if g not in COMPOSE_GROUPS:
            raise ValueError(f"--compose {text!r}: unknown group {g!r}; valid: {', '.join(COMPOSE_GROUPS)}")
    return tuple(dict.fromkeys(groups))
# Fast DDS defaults of the node processes (writer heartbeat period; the file says why).
FASTDDS_PROFILES = Path(__file__).resolve().parent / "fastdds_graph.xml"


def module_of(node: str) -> str:
    return topics.ENTRY_POINTS[topics.NODES[node][1]].split(":")[0]


def profile_overrides(profile: str) -> dict[str, dict[str, Any]]:
    """Per-node parameter values of a runner profile (``ideal`` / ``paper``)."""
    from omni_harness.runner import PROFILES

    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; valid: {', '.join(PROFILES)}")
    p = PROFILES[profile]
    after_observer = max(0.0, p.latency_s - p.mocap_delay_s)
    return {
        "plant": {
            "plant.thrust_efficacy": p.thrust_efficacy,
            "plant.torque_efficacy": p.torque_efficacy,
            "mocap.position_noise_m": p.mocap_position_noise_m,
            "mocap.attitude_noise_rad": p.mocap_attitude_noise_rad,
            "mocap.delay_s": p.mocap_delay_s,
            "gyro.noise_rad_s": p.gyro_noise_rad_s,
            "gyro.rate_hz": topics.RATE_LOOP_HZ,
        },
        "mocap_bridge": {
            "observer.prediction_horizon_s": after_observer,
            "lockstep_pose_delay_s": p.mocap_delay_s,
        },
        "rate_loop": {
            "allocator.efficacy_thrust": min(1.0, p.thrust_efficacy),
            "allocator.efficacy_torque": min(1.0, p.torque_efficacy),
            "command_delay_s": after_observer,
        },
    }


def _yaml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_yaml_value(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)
    return str(value)


@dataclass
class NodeProcess:
    name: str
    argv: list[str]
    members: tuple[str, ...] = ()
    process: subprocess.Popen | None = None
    up: bool = False
    ups: int = 0
    tail: deque = field(default_factory=lambda: deque(maxlen=20))
    reader: threading.Thread | None = None


class Graph:
    """Start, watch and stop the graph's node processes."""

    def __init__(
        self,
        namespace: str = topics.DEFAULT_NAMESPACE,
        params_files: list[str] | None = None,
        time_mode: str = "lockstep",
        scenario: str = "hover",
        profile: str | None = None,
        law: str | None = None,
        overrides: dict[str, dict[str, Any]] | None = None,
        nodes: tuple[str, ...] = GRAPH_NODES,
        domain_id: int | None = None,
        output: TextIO | None = sys.stdout,
        on_line: Callable[[str, str], None] | None = None,
        end_time_s: float | None = None,
        private_clock: bool = False,
        compose: tuple[str, ...] | str = (),
        executor: str | None = None,
        offboard_priority: int | None = None,
    ) -> None:
        from omni_position_ctrl.trajectory import SCENARIOS

        if time_mode not in topics.TIME_MODES:
            raise ValueError(f"unknown time mode {time_mode!r}; valid: {', '.join(topics.TIME_MODES)}")
        if scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
        for node in nodes:
            if node not in topics.NODES:
                raise ValueError(f"unknown node {node!r}; valid: {', '.join(topics.NODES)}")
        if not namespace.startswith("/"):
            namespace = "/" + namespace
        self.namespace = namespace.rstrip("/") or "/"
        # Two simulated vehicles in one ROS domain need a clock each: remap /clock into the namespace
        # (in every node, so the plant's publisher and the time sources' subscriptions agree).
        self.clock_topic = f"{self.namespace.rstrip('/')}/clock" if private_clock else "/clock"
        self.time_mode = time_mode
        self.scenario = scenario
        self.output = output
        self.on_line = on_line
        from omni_position_ctrl.trajectory import make_scenario

        trajectory = make_scenario(scenario)
        law = law or trajectory.default_law
        profile = profile or trajectory.default_profile
        files = [str(Path(f)) for f in (params_files if params_files is not None
                                        else default_params_files(trajectory.vehicle_file))]
        for f in files:
            if not Path(f).is_file():
                raise ValueError(f"params file {f} does not exist")
        self.source_params_files = files
        self.params_files = [namespaced_params_file(f) for f in files]
        per_node: dict[str, dict[str, Any]] = {n: {} for n in topics.NODES}
        if profile:
            for node, values in profile_overrides(profile).items():
                per_node[node].update(values)
        for node in topics.NODES:
            per_node[node]["time_mode"] = time_mode
            if node != "plant":
                per_node[node]["use_sim_time"] = True
        per_node["plant"]["scenario"] = scenario
        per_node["trajectory"]["scenario"] = scenario
        if end_time_s is not None:
            per_node["plant"]["end_time_s"] = float(end_time_s)
        if law:
            for node in ("position_controller", "attitude_controller", "rate_loop"):
                per_node[node]["law"] = law
        for node, values in (overrides or {}).items():
            if node not in per_node:
                raise ValueError(f"unknown node {node!r}; valid: {', '.join(topics.NODES)}")
            per_node[node].update(values)
        self.parameters = per_node
        self.env = dict(os.environ)
        self.env.update(PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0", RCUTILS_LOGGING_BUFFERED_STREAM="0",
                        RCUTILS_CONSOLE_OUTPUT_FORMAT="[{severity}] [{time}] {message}")
        self.env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # no traffic off this host
        # Loopback UDP only, no shared-memory transport: the segments a killed process leaves in /dev/shm
        # made new participants hang in Node.__init__, and now and then a reader never saw one process's
        # writers.  UDP flies the same lockstep data at the same pace (figure8 10 s: 1.32x vs 1.21x).
        self.env.setdefault("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")
        if not self.env.get("FASTRTPS_DEFAULT_PROFILES_FILE"):
            # 100 ms writer heartbeats: a dropped sample is repaired within one period (see the file).
            self.env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(FASTDDS_PROFILES)
        root = str(Path(__file__).resolve().parents[1])
        self.env["PYTHONPATH"] = root + (os.pathsep + self.env["PYTHONPATH"] if self.env.get("PYTHONPATH") else "")
        if domain_id is not None:
            self.env["ROS_DOMAIN_ID"] = str(domain_id)
        self.domain_id = self.env.get("ROS_DOMAIN_ID")
        if executor is not None:
            from omni_ros.node_main import EXECUTORS

            if executor not in EXECUTORS:
                raise ValueError(f"unknown executor {executor!r}; valid: {', '.join(EXECUTORS)}")
            self.env["OMNI_EXECUTOR"] = executor
        priority = OFFBOARD_PRIORITY if offboard_priority is None else int(offboard_priority)
        if not 0 <= priority <= 99:
            raise ValueError(f"offboard priority {priority}; allowed: 0 (normal scheduling) to 99")
        self.offboard_priority = priority if time_mode == "realtime" else 0
        self.compose = parse_compose(compose) if isinstance(compose, str) else tuple(compose)
        parse_compose(",".join(self.compose))
        # Process name -> the nodes it runs: a composed group's nodes (those of ``nodes``) in one
        # process named after the group, every other node in a process of its own.
        groups: dict[str, tuple[str, ...]] = {}
        grouped = {n: g for g in self.compose for n in COMPOSE_GROUPS[g]}
        for name in nodes:
            if name in grouped:
                groups.setdefault(grouped[name], ())
                groups[grouped[name]] += (name,)
            else:
                groups[name] = (name,)
        self.processes = {name: NodeProcess(name, self.argv_of(members), members) for name, members in groups.items()}
        self._lock = threading.Lock()
        self.exited: list[tuple[str, int, str]] = []

    def argv(self, node: str) -> list[str]:
        """The node's command line: namespace, the params files, then its overrides file.

        Overrides go in a params file of their own, loaded last, not in ``-p``: rcl ranks a
        ``-p`` value like a ``/**`` section, below a ``/**/node`` section of a params file.
        """
        return self.argv_of((node,))

    def argv_of(self, members: tuple[str, ...]) -> list[str]:
        """The command line of a process running ``members`` (one node: its module; several: composed)."""
        if len(members) == 1:
            args = [sys.executable, "-m", module_of(members[0])]
        else:
            args = [sys.executable, "-m", "omni_ros.node_main", *members]
        args += ["--ros-args", "-r", f"__ns:={self.namespace}"]
        if self.clock_topic != "/clock":
            args += ["-r", f"/clock:={self.clock_topic}"]
        for f in self.params_files:
            args += ["--params-file", f]
        for node in members:  # keyed /**/<node>: each file reaches only its own node
            args += ["--params-file", self._overrides_file(node)]
        return args

    def pid_of(self, node: str) -> int | None:
        """PID of the process running ``node`` (its own, or its composed group's)."""
        for p in self.processes.values():
            if node in p.members and p.process is not None:
                return p.process.pid
        return None

    def _overrides_file(self, node: str) -> str:
        import tempfile

        import yaml

        if not hasattr(self, "_override_dir"):
            self._override_dir = Path(tempfile.mkdtemp(prefix="omni-overrides-"))
        path = self._override_dir / f"{node}.yaml"
        values = {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.parameters[node].items()}
        path.write_text(yaml.safe_dump({f"/**/{node}": {"ros__parameters": values}}, sort_keys=False))
        return str(path)

    # -- running ---------------------------------------------------------------------------
    def _emit(self, name: str, line: str) -> None:
        if self.on_line is not None:
            self.on_line(name, line)
        if self.output is not None:
            with self._lock:
                self.output.write(f"[{name}] {line}\n")
                self.output.flush()

    def _read(self, proc: NodeProcess) -> None:
        assert proc.process is not None and proc.process.stdout is not None
        for raw in proc.process.stdout:
            line = raw.rstrip("\n")
            proc.tail.append(line)
            if not proc.up and " up:" in line:
                proc.ups += 1  # each node of the process says it once, at the end of its constructor
                proc.up = proc.ups >= len(proc.members)
            self._emit(proc.name, line)

    def start(self) -> None:
        for proc in self.processes.values():
            env = self.env
            if self.offboard_priority and not set(proc.members) & {"plant", "rate_loop"}:
                env = dict(self.env, OMNI_REALTIME_PRIORITY=str(self.offboard_priority))  # omni_ros.node_main
            proc.process = subprocess.Popen(proc.argv, env=env, stdout=subprocess.PIPE,
                                            stderr=subprocess.STDOUT, text=True, bufsize=1,
                                            start_new_session=True, preexec_fn=die_with_parent)
            proc.reader = threading.Thread(target=self._read, args=(proc,), daemon=True)
            proc.reader.start()

    def up(self) -> list[str]:
        return [p.name for p in self.processes.values() if p.up]

    def wait_up(self, timeout_s: float = 60.0, report: bool = True) -> bool:
        """Wait until every node said it is up; False (after a report) if one died or time ran out."""
        reported: set[str] = set()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for name in self.up():
                if name not in reported and report:
                    reported.add(name)
                    pid = self.processes[name].process.pid
                    self._emit("omni", f"up: {name} (pid {pid}) [{len(reported)}/{len(self.processes)}]")
            if self.poll():
                return False
            if len(self.up()) == len(self.processes):
                return True
            time.sleep(0.05)
        missing = [p.name for p in self.processes.values() if not p.up]
        self._emit("omni", f"not up after {timeout_s:.0f} s: {', '.join(missing)}")
        return False

    def poll(self) -> list[tuple[str, int, str]]:
        """Processes that ended since the start: (name, exit code, why)."""
        for proc in self.processes.values():
            if proc.process is None or any(e[0] == proc.name for e in self.exited):
                continue
            code = proc.process.poll()
            if code is not None:
                if proc.reader is not None:
                    proc.reader.join(timeout=1.0)
                why = next((l for l in reversed(proc.tail) if "error" in l.lower() or "crash" in l.lower()
                            or "Traceback" in l), proc.tail[-1] if proc.tail else "no output")
                self.exited.append((proc.name, code, why))
        return list(self.exited)

    def cpu_seconds(self) -> dict[str, float]:
        """CPU time (user + system, s) each live node process has used so far (Linux /proc)."""
        out = {}
        tick = os.sysconf("SC_CLK_TCK")
        for p in self.processes.values():
            if p.process is None or p.process.poll() is not None:
                continue
            try:
                fields = Path(f"/proc/{p.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
                out[p.name] = (int(fields[11]) + int(fields[12])) / tick
            except (OSError, IndexError, ValueError):
                pass
        return out

    def describe_exit(self) -> str:
        lines = []
        for name, code, why in self.exited:
            how = f"signal {-code}" if code < 0 else f"exit code {code}"
            lines.append(f"node {name} stopped ({how}): {why}")
        return "; ".join(lines)

    def stop(self, timeout_s: float = 5.0) -> None:
        """SIGINT every node (clean rclpy shutdown), then SIGTERM, then SIGKILL the stragglers."""
        live = [p for p in self.processes.values() if p.process is not None and p.process.poll() is None]
        for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            for p in live:
                if p.process.poll() is None:
                    try:
                        p.process.send_signal(sig)
                    except ProcessLookupError:
                        pass
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and any(p.process.poll() is None for p in live):
                time.sleep(0.05)
            live = [p for p in live if p.process.poll() is None]
            if not live:
                break
        for p in self.processes.values():
            if p.reader is not None:
                p.reader.join(timeout=1.0)

    def __enter__(self) -> "Graph":
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()


def namespaced_params_file(path: str) -> str:
    """``path``, or a copy whose bare node keys (``plant:``) read ``/**/plant:``.

    rcl matches a bare key only against a node in the root namespace, so a section meant for
    ``plant`` would silently not reach ``/omni/plant``.  The copy (same file name, in a
    temporary directory) is what the nodes load; everything else is unchanged.
    """
    import tempfile

    import yaml

    try:
        document = yaml.safe_load(Path(path).read_text())
    except yaml.YAMLError as error:
        raise ValueError(f"params file {path} is not valid YAML: {error}") from None
    if not isinstance(document, dict):
        raise ValueError(f"params file {path}: expected a mapping of node names")
    geometry_moved = _absolute_geometry_paths(document, Path(path).resolve().parent)
    if all(str(k).startswith("/") for k in document) and not geometry_moved:
        return path
    fixed = {(k if str(k).startswith("/") else f"/**/{k}"): v for k, v in document.items()}
    directory = Path(tempfile.mkdtemp(prefix="omni-params-"))
    target = directory / Path(path).name
    target.write_text(f"# {path} with node keys matching in any namespace and geometry paths made absolute "
                      "(omni_bringup.graph)\n" + yaml.safe_dump(fixed, sort_keys=False))
    return str(target)


def _absolute_geometry_paths(document: dict, directory: Path) -> bool:
    """Make relative ``vehicle.geometry`` file paths of ``document`` absolute, from ``directory``.

    A vehicle file's geometry path is relative to the vehicle file (omni_model.load_vehicle); a
    node reads it from its own working directory, so the copy the nodes load names it absolutely.
    """
    from omni_model.geometry import BUILTIN_GEOMETRIES

    moved = False
    for section in document.values():
        params = section.get("ros__parameters") if isinstance(section, dict) else None
        vehicle = params.get("vehicle") if isinstance(params, dict) else None
        geometry = vehicle.get("geometry") if isinstance(vehicle, dict) else None
        if isinstance(geometry, str) and geometry not in BUILTIN_GEOMETRIES and not Path(geometry).is_absolute():
            vehicle["geometry"] = str(directory / Path(geometry).expanduser())
            moved = True
    return moved


def die_with_parent() -> None:
    """In a child before exec: get SIGTERM when the supervisor dies (Linux), so no node outlives it.

    Also back to normal scheduling: a supervisor whose threads run on SCHED_FIFO (`omni fly`'s
    monitor in realtime) must not hand its priority to every node; each node sets its own.
    """
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass
    try:
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except Exception:  # noqa: BLE001 -- not Linux: the supervisor's own clean-up still applies
        pass


def default_params_files(vehicle_file: str = "vehicle.yaml") -> list[str]:
    """The shipped params files every node loads: control, sim, then the vehicle (the scenario's).

    The vehicle file comes last: besides the vehicle it holds this vehicle's defaults for single
    nodes (``/**/plant`` in hexarotor_lee.yaml, the geometric gains in vehicle.yaml), which win
    over the generic values of control.yaml and sim.yaml -- as in omni sim (omni_harness.node_params).
    """
    from omni_model.paths import default_params_dir

    directory = default_params_dir()
    return [str(directory / n) for n in ("control.yaml", "sim.yaml", vehicle_file) if (directory / n).is_file()]


# Domains free_domain_id() draws from.  20-101 only: higher domains put Fast DDS's ports
# (7400 + 250 d + ...) into the Linux ephemeral range, where a random local socket can take one;
# low ones are left to users.  98-101 are taken by tests with fixed domains (parameter tests: 98,
# 99; the mocap client tests: 100 + pid % 19).
DOMAIN_POOL = tuple(range(20, 98))
# How many domains one process keeps reserved (its most recent ones); an older reservation is
# given back: its graph has long stopped (flights of one process run one after the other).
MAX_RESERVED_DOMAINS = 8
_reserved: list[tuple[int, int]] = []  # (domain, fd of its lock file), oldest first


def _domain_lock_dir() -> Path:
    import tempfile

    directory = Path(tempfile.gettempdir()) / "omni-ros-domains"
    directory.mkdir(mode=0o777, exist_ok=True)
    return directory


def _domain_in_use(domain: int) -> bool:
    """Whether a DDS participant on this host already listens in ``domain``.

    Fast DDS binds the metatraffic unicast port 7410 + 250 d + 2 i for its participant i (RTPS
    port mapping, d0 = 7400, offset 10): one bound for i < 4 means the domain is taken.
    """
    import socket

    for i in range(4):
        port = 7400 + 250 * domain + 10 + 2 * i
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("0.0.0.0", port))
            except OSError:
                return True
    return False


def free_domain_id() -> int:
    """A ROS domain no other graph on this machine uses (tests, bench, demo), reserved for this process.

    Several graphs run side by side on one machine (parallel test runs, a bench beside a flight); a
    random draw (before: one in 82, and the fixed domains of some tests inside the same range) now
    and then put two graphs into one domain, where their plants fed each other's nodes.  A domain is taken only if its lock
    file (``$TMPDIR/omni-ros-domains/<d>.lock``, flock'ed for this process's lifetime) is free
    and no DDS participant listens in it (:func:`_domain_in_use`).
    """
    import fcntl

    rng = random.Random(os.getpid() ^ time.time_ns())
    candidates = list(DOMAIN_POOL)
    rng.shuffle(candidates)
    held = {d for d, _ in _reserved}
    try:
        directory = _domain_lock_dir()
    except OSError:
        directory = None
    for domain in candidates:
        if domain in held:
            continue
        fd = None
        if directory is not None:
            try:
                fd = os.open(directory / f"{domain}.lock", os.O_RDWR | os.O_CREAT, 0o666)
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                if fd is not None:
                    os.close(fd)
                continue  # another process holds it
        if _domain_in_use(domain):
            if fd is not None:
                os.close(fd)
            continue
        if fd is not None:
            _reserved.append((domain, fd))
            while len(_reserved) > MAX_RESERVED_DOMAINS:
                os.close(_reserved.pop(0)[1])
        return domain
    return candidates[0]  # every domain is taken: the old behaviour (a random one)


def add_graph_arguments(parser: Any) -> None:
    """The options `omni launch` and `omni fly` share."""
    parser.add_argument("--params", nargs="+", metavar="FILE", default=None,
                        help="params files for every node, later files winning (default: params/control.yaml, "
                             "sim.yaml, then the scenario's vehicle file)")
    parser.add_argument("--namespace", default=topics.DEFAULT_NAMESPACE, help="vehicle namespace (default /omni)")
    parser.add_argument("--time", choices=topics.TIME_MODES, default="lockstep", dest="time_mode",
                        help="lockstep (deterministic, faster than real time) or realtime")
    parser.add_argument("--profile", default=None,
                        help="runner profile mapped onto the nodes: ideal | paper (default: the scenario's)")
    parser.add_argument("--law", choices=("cascaded", "geometric"), default=None, help="control law")
    parser.add_argument("-p", "--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="override one node parameter, e.g. -p position_controller.tau_pos_s=0.4")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID for the graph")
    parser.add_argument("--private-clock", action="store_true",
                        help="remap /clock to NAMESPACE/clock (a second simulated vehicle in the same domain)")
    parser.add_argument("--compose", default="", metavar="GROUPS",
                        help="run these node groups each in one process on one executor: "
                             f"{', '.join(f'{g} ({chr(43).join(m)})' for g, m in COMPOSE_GROUPS.items())}; "
                             "e.g. --compose onboard,offboard (default: one process per node)")
    parser.add_argument("--offboard-priority", type=int, default=None, metavar="N",
                        help=f"realtime: SCHED_FIFO priority of the offboard node processes (default "
                             f"{OFFBOARD_PRIORITY}; 0: normal scheduling; the plant and the rate loop have their "
                             "realtime.priority parameters)")
    from omni_bringup.cmd_view import foxglove_port

    parser.add_argument("--foxglove", type=foxglove_port, nargs="?", const=8765, default=None, metavar="PORT",
                        help="serve the running graph to Foxglove over its WebSocket protocol (omni view) on PORT "
                             "(default 8765)")
    from omni_ros.node_main import DEFAULT_EXECUTOR, EXECUTORS

    parser.add_argument("--executor", choices=EXECUTORS, default=None,
                        help=f"rclpy executor of the node processes (default: $OMNI_EXECUTOR or {DEFAULT_EXECUTOR}): "
                             "events = rclpy.experimental.EventsExecutor, single = SingleThreadedExecutor")


def parse_sets(items: list[str]) -> dict[str, dict[str, Any]]:
    """``NODE.PARAM=VALUE`` items -> {node: {param: value}} (values parsed as YAML)."""
    from omni_bringup.cli_args import parse_value
    from omni_bringup.param_check import check_override

    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, value = item.partition("=")
        node, dot, param = key.partition(".")
        if not sep or not dot:
            raise ValueError(f"-p {item!r}: expected NODE.PARAM=VALUE")
        if node not in topics.NODES:
            raise ValueError(f"-p {item!r}: unknown node {node!r}; valid: {', '.join(topics.NODES)}")
        try:
            parsed = parse_value(value)
        except ValueError as error:
            raise ValueError(f"-p {item!r}: {error}") from None
        out.setdefault(node, {})[param] = check_override(node, module_of(node), param, parsed)
    return out
