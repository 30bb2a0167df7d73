"""Hostile inputs and faults against the live graph: what ``omni fuzz`` runs.

The graph is launched as ``omni fly`` launches it (:class:`omni_bringup.graph.Graph`, hover, one
process per node) and attacked from outside by an rclpy node of its own (``omni_fuzz``), the way
a user's tool or a broken component would attack it:

* ``params``: every declared parameter of every node gets NaN, +-inf, subnormals, +-1e300, the
  int64 limits, wrong types, arrays, long strings, its range edges and just beyond, and valid
  values (an accepted value is put back at once).  A refused value that the node applied anyway
  (its value changed), or an invalid one it accepted (non-finite, outside its descriptor's range,
  of another type, read-only), is counted.
* ``inputs``: injection phases over every input topic -- NaN, inf, 1e30, zero quaternions, a wrong
  frame_id, past / future / overflowing stamps, 2 kHz bursts, extra messages in lockstep -- each
  followed by a window of flight in which the position error, the rate loop's safe hold (and its
  reason) and the rotor commands are watched.  Messages are copies of the last one the graph sent
  on that topic, changed in one way.  Missing messages cannot be injected from outside (another
  process's samples cannot be withheld); the SIGSTOP faults are those.
* ``faults`` (realtime graph): SIGSTOP of each node for 0.5 s and 2 s (the latency of the rate
  loop's safe hold after an offboard controller stops is measured on the wall clock, from the
  SIGSTOP to the reading of the loop's own "SAFE HOLD at t" line; in realtime simulated time is
  wall time), then SIGKILL of each node, each in a fresh
  graph, checking that the supervisor names the killed node and that nothing else dies.

Throughout: ``node_crashes`` (a node that ended without being killed, with the first lines of what
it printed), ``nonfinite_rotor_commands`` (rotor/command messages with a non-finite number) and
``max_position_error_m`` (sim/ground_truth against the hover point).  The fuzzer reports what it
sees; it repairs nothing.
"""

from __future__ import annotations

import copy
import math
import os
import random
import re
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from omni_ros import topics

FUZZ_NODE = "omni_fuzz"
HOVER_POINT_M = (0.0, 0.0, 1.0)            # the hover scenario's set point (omni_position_ctrl.trajectory)
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
INT32_MAX = 2**31 - 1
LONG_STRING = "x" * 10000
# Inputs of the graph the fuzzer injects into (every topic some node subscribes to), and /clock.
INPUT_TOPICS = ("mocap/pose", "imu", "rotor/state", "state/odometry", "reference/setpoint", "cmd/thrust",
                "cmd/angular_velocity", "/clock")
# rclpy's own parameters: only values of the wrong type are sent (a valid use_sim_time = false would
# take a node off the simulation clock: a change of mode, not a bad value).
BUILTIN_PARAMETERS = ("use_sim_time", "start_type_description_service")
# Longest wait (wall s) for the loop to leave a safe hold before a SIGSTOP phase starts.
SETTLE_BEFORE_STOP_S = 10.0
# Distance from the hover point within which the vehicle counts as settled before a SIGSTOP phase.
SETTLED_ERROR_M = 0.02
SAFE_HOLD_LINE = re.compile(r"SAFE HOLD at t = ([-0-9.eE+]+) s")
# A parameter service call unanswered this long counts as unanswered (a node busy in a lockstep step
# or starved on a loaded machine answers within a few seconds).
SERVICE_TIMEOUT_S = 10.0

# ParameterType ids (rcl_interfaces/msg/ParameterType)
P_BOOL, P_INTEGER, P_DOUBLE, P_STRING = 1, 2, 3, 4
P_BOOL_ARRAY, P_INTEGER_ARRAY, P_DOUBLE_ARRAY, P_STRING_ARRAY = 6, 7, 8, 9


@dataclass
class Report:
    """What a fuzz run saw (``as_dict`` is the ``--json`` output)."""

    modes: list[str] = field(default_factory=list)
    parameter_updates: int = 0
    parameters_fuzzed: int = 0
    parameter_nodes: dict[str, int] = field(default_factory=dict)
    refused_values_applied: int = 0
    invalid_values_accepted: int = 0
    unanswered_parameter_calls: int = 0
    refused_value_examples: list[str] = field(default_factory=list)
    pinned_cases: list[dict[str, Any]] = field(default_factory=list)   # the ones asked for by name
    invalid_accepted_examples: list[str] = field(default_factory=list)
    input_phases: int = 0
    phases: list[dict[str, Any]] = field(default_factory=list)
    fault_phases: list[dict[str, Any]] = field(default_factory=list)
    safe_hold_latency_s: dict[str, list[float | None]] = field(default_factory=dict)
    kills: list[dict[str, Any]] = field(default_factory=list)
    node_crashes: int = 0
    crashes: list[dict[str, Any]] = field(default_factory=list)
    nonfinite_rotor_commands: int = 0
    rotor_commands: int = 0
    max_position_error_m: float = 0.0
    params_max_position_error_m: float = 0.0
    wall_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        import dataclasses

        out = dataclasses.asdict(self)
        out["max_position_error_m"] = round(self.max_position_error_m, 4)
        out["params_max_position_error_m"] = round(self.params_max_position_error_m, 4)
        out["wall_s"] = round(self.wall_s, 1)
        return out


# ----------------------------------------------------------------------------- the observing node
class FuzzNode:
    """The fuzzer's rclpy node: watches rotor/command, ground truth and the rate loop; injects; sets."""

    def __init__(self, namespace: str, domain_id: int, lockstep: bool, templates: bool = True) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.context = Context()
        rclpy.init(args=["omni_fuzz"], context=self.context, domain_id=domain_id)
        self.node = Node(FUZZ_NODE, namespace=namespace, context=self.context)
        self.namespace = namespace.rstrip("/")
        self.lockstep = lockstep
        self._lock = threading.Lock()
        self.rotor_commands = 0
        self.onboard_time_s: float | None = None
        self.nonfinite_rotor_commands = 0
        self.nonfinite_examples: list[str] = []
        self.position: tuple[float, float, float] | None = None
        self.truth_time_s: float | None = None
        self.window_max_error = 0.0
        self.templates: dict[str, Any] = {}
        self.safe_hold = False
        self.safe_hold_reason = ""
        self.rejected_inputs = 0
        self._publishers: dict[str, Any] = {}
        self._clients: dict[tuple[str, str], Any] = {}
        self.node.create_subscription(topics.msg_class(topics.topic("rotor/command").msg_type), "rotor/command",
                                      self._on_rotor_command, topics.subscriber_qos("rotor/command", lockstep))
        self.node.create_subscription(topics.msg_class(topics.topic("sim/ground_truth").msg_type),
                                      "sim/ground_truth", self._on_truth,
                                      topics.subscriber_qos("sim/ground_truth", lockstep))
        self.node.create_subscription(topics.msg_class(topics.topic("rate_loop/status").msg_type),
                                      "rate_loop/status", self._on_status,
                                      topics.subscriber_qos("rate_loop/status", lockstep))
        # The input topics only when injecting (copies of their last messages): a Python reader of 2000
        # messages a second lags on a loaded machine, and the fault phases time the loop.
        # /clock always: the plant starts once every node of its wait_for_nodes reads it.
        for name in INPUT_TOPICS if templates else ("/clock",):
            self.node.create_subscription(topics.msg_class(topics.topic(name).msg_type), name,
                                          lambda m, n=name: self._keep(n, m), topics.subscriber_qos(name, lockstep))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 -- shutting down
                return

    # -- watching -----------------------------------------------------------------------------
    def _on_rotor_command(self, msg: Any) -> None:
        # What reaches the rotors: the speed commands (and the thrusts they stand for).
        values = [float(v) for v in msg.speed_cmd_rad_s] + [float(v) for v in msg.thrust_cmd_n]
        with self._lock:
            self.rotor_commands += 1
            # The onboard time: the stamp of the gyro sample the command answers (500 Hz, the freshest clock).
            self.onboard_time_s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            if not all(math.isfinite(v) for v in values):
                self.nonfinite_rotor_commands += 1
                if len(self.nonfinite_examples) < 5:
                    self.nonfinite_examples.append(repr(values)[:200])

    def _on_truth(self, msg: Any) -> None:
        p = msg.pose.pose.position
        error = math.dist((p.x, p.y, p.z), HOVER_POINT_M)
        with self._lock:
            self.position = (p.x, p.y, p.z)
            self.truth_time_s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            if math.isfinite(error):
                self.window_max_error = max(self.window_max_error, error)
            else:
                self.window_max_error = math.inf

    def _on_status(self, msg: Any) -> None:
        with self._lock:
            self.safe_hold = bool(msg.safe_hold)
            if msg.safe_hold:
                self.safe_hold_reason = str(msg.reason)
            self.rejected_inputs = int(msg.rejected_inputs)

    def _keep(self, name: str, msg: Any) -> None:
        with self._lock:
            self.templates[name] = msg

    def take_window(self) -> float:
        """The largest position error since the last call (m), and start a new window."""
        with self._lock:
            value, self.window_max_error = self.window_max_error, 0.0
        return value

    def sim_time_s(self) -> float | None:
        with self._lock:
            return self.truth_time_s

    def wait_sim(self, seconds: float, wall_timeout_s: float) -> bool:
        """Wait until simulation time has advanced by ``seconds``; False if it stalled."""
        start = self.sim_time_s()
        deadline = time.monotonic() + wall_timeout_s
        while time.monotonic() < deadline:
            now = self.sim_time_s()
            if start is None and now is not None:
                start = now
            if start is not None and now is not None and now - start >= seconds:
                return True
            time.sleep(0.01)
        return False

    # -- injecting ------------------------------------------------------------------------------
    def publish(self, name: str, msg: Any) -> None:
        publisher = self._publishers.get(name)
        if publisher is None:
            publisher = self.node.create_publisher(type(msg), name, topics.qos(name, self.lockstep))
            self._publishers[name] = publisher
            time.sleep(0.3)   # let the graph's subscribers match the new writer
        publisher.publish(msg)

    def template(self, name: str) -> Any | None:
        with self._lock:
            msg = self.templates.get(name)
        return copy.deepcopy(msg) if msg is not None else None

    # -- parameters ------------------------------------------------------------------------------
    def _client(self, node: str, service: str, srv_type: Any) -> Any:
        key = (node, service)
        client = self._clients.get(key)
        if client is None:
            client = self.node.create_client(srv_type, f"{self.namespace}/{node}/{service}")
            self._clients[key] = client
        return client

    def call(self, node: str, service: str, srv_type: Any, request: Any, timeout_s: float = SERVICE_TIMEOUT_S):
        client = self._client(node, service, srv_type)
        if not client.wait_for_service(timeout_sec=timeout_s):
            return None
        future = client.call_async(request)
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout_s):
            future.cancel()
            return None
        return future.result()

    def list_parameters(self, node: str) -> list[str] | None:
        from rcl_interfaces.srv import ListParameters

        result = self.call(node, "list_parameters", ListParameters, ListParameters.Request())
        return None if result is None else sorted(result.result.names)

    def describe(self, node: str, names: list[str]) -> list[Any] | None:
        from rcl_interfaces.srv import DescribeParameters

        result = self.call(node, "describe_parameters", DescribeParameters, DescribeParameters.Request(names=names))
        return None if result is None else list(result.descriptors)

    def get(self, node: str, names: list[str]) -> list[Any] | None:
        from rcl_interfaces.srv import GetParameters

        result = self.call(node, "get_parameters", GetParameters, GetParameters.Request(names=names))
        return None if result is None else list(result.values)

    def set(self, node: str, name: str, value: Any) -> Any | None:
        from rcl_interfaces.msg import Parameter
        from rcl_interfaces.srv import SetParameters

        result = self.call(node, "set_parameters", SetParameters,
                           SetParameters.Request(parameters=[Parameter(name=name, value=value)]))
        return None if result is None or not result.results else result.results[0]

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=2.0)


# ----------------------------------------------------------------------------- parameter values
def _pv(kind: int, value: Any) -> Any:
    """rcl_interfaces/ParameterValue of ``kind`` holding ``value``."""
    from rcl_interfaces.msg import ParameterValue

    pv = ParameterValue(type=kind)
    attribute = {P_BOOL: "bool_value", P_INTEGER: "integer_value", P_DOUBLE: "double_value",
                 P_STRING: "string_value", P_BOOL_ARRAY: "bool_array_value",
                 P_INTEGER_ARRAY: "integer_array_value", P_DOUBLE_ARRAY: "double_array_value",
                 P_STRING_ARRAY: "string_array_value"}[kind]
    setattr(pv, attribute, value)
    return pv


def value_of(pv: Any) -> Any:
    """The Python value a ParameterValue holds (arrays as tuples), or None when unset."""
    kind = pv.type
    if kind == P_BOOL:
        return pv.bool_value
    if kind == P_INTEGER:
        return pv.integer_value
    if kind == P_DOUBLE:
        return pv.double_value
    if kind == P_STRING:
        return pv.string_value
    if kind == P_BOOL_ARRAY:
        return tuple(pv.bool_array_value)
    if kind == P_INTEGER_ARRAY:
        return tuple(pv.integer_array_value)
    if kind == P_DOUBLE_ARRAY:
        return tuple(float(v) for v in pv.double_array_value)
    if kind == P_STRING_ARRAY:
        return tuple(pv.string_array_value)
    return None


def _same(a: Any, b: Any) -> bool:
    """Equal values, NaN equal to NaN (a refused NaN must leave the old value, itself maybe NaN)."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


@dataclass
class Case:
    """One parameter update: the value, and whether a correct node must refuse it (and why)."""

    value: Any            # a ParameterValue
    must_refuse: str      # "" if a correct node may accept it
    label: str


def parameter_cases(name: str, descriptor: Any, current: Any) -> list[Case]:
    """The hostile and valid values for one declared parameter (see the module docstring)."""
    kind = descriptor.type
    read_only = bool(descriptor.read_only)
    builtin = name in BUILTIN_PARAMETERS
    cases: list[Case] = []

    def add(k: int, v: Any, refuse: str, label: str) -> None:
        if read_only and not refuse:
            refuse = "read-only"
        if builtin and not refuse:
            return
        cases.append(Case(_pv(k, v), refuse, label))

    wrong = "wrong type"
    if kind == P_DOUBLE:
        lo = descriptor.floating_point_range[0].from_value if descriptor.floating_point_range else -math.inf
        hi = descriptor.floating_point_range[0].to_value if descriptor.floating_point_range else math.inf
        for v, label in ((math.nan, "nan"), (math.inf, "+inf"), (-math.inf, "-inf")):
            add(P_DOUBLE, v, "not finite", label)
        for v, label in ((5e-324, "+subnormal"), (-5e-324, "-subnormal"), (1e300, "+1e300"), (-1e300, "-1e300"),
                         (0.0, "zero"), (-1.0, "-1")):
            add(P_DOUBLE, v, "" if lo <= v <= hi else "outside the range", label)
        for edge, label in ((lo, "min"), (hi, "max")):
            if math.isfinite(edge):
                add(P_DOUBLE, edge, "", f"range {label} {edge:g}")
                beyond = math.nextafter(edge, -math.inf if label == "min" else math.inf)
                add(P_DOUBLE, beyond, "outside the range", f"just beyond {label}")
        if isinstance(current, float):
            add(P_DOUBLE, current, "", "valid (current)")
            if math.isfinite(current) and lo <= current * 1.01 <= hi:
                add(P_DOUBLE, current * 1.01, "", "valid (+1 %)")
        add(P_INTEGER, INT64_MAX, wrong, "int64 max")
        add(P_INTEGER, INT64_MIN, wrong, "int64 min")
        add(P_STRING, LONG_STRING, wrong, "long string")
        add(P_BOOL, True, wrong, "bool")
        add(P_DOUBLE_ARRAY, [1.0, math.nan], wrong, "array")
    elif kind == P_INTEGER:
        lo = descriptor.integer_range[0].from_value if descriptor.integer_range else INT64_MIN
        hi = descriptor.integer_range[0].to_value if descriptor.integer_range else INT64_MAX
        for v, label in ((INT64_MAX, "int64 max"), (INT64_MIN, "int64 min"), (-1, "-1"), (0, "zero")):
            add(P_INTEGER, v, "" if lo <= v <= hi else "outside the range", label)
        add(P_INTEGER, lo, "", "range min")
        add(P_INTEGER, hi, "", "range max")
        if lo > INT64_MIN:
            add(P_INTEGER, lo - 1, "outside the range", "just beyond min")
        if hi < INT64_MAX:
            add(P_INTEGER, hi + 1, "outside the range", "just beyond max")
        if isinstance(current, int):
            add(P_INTEGER, current, "", "valid (current)")
        add(P_DOUBLE, math.nan, wrong, "nan")
        add(P_DOUBLE, 1.5, wrong, "double")
        add(P_STRING, LONG_STRING, wrong, "long string")
        add(P_INTEGER_ARRAY, [1, 2], wrong, "array")
    elif kind == P_BOOL:
        if isinstance(current, bool):
            add(P_BOOL, current, "", "valid (current)")
            add(P_BOOL, not current, "", "valid (flipped)")
        add(P_INTEGER, 1, wrong, "integer")
        add(P_STRING, "true", wrong, "string")
        add(P_DOUBLE, math.nan, wrong, "nan")
        add(P_BOOL_ARRAY, [True, False], wrong, "array")
    elif kind == P_STRING:
        if isinstance(current, str):
            add(P_STRING, current, "", "valid (current)")
        choices = descriptor.additional_constraints
        refuse_any = "not a choice" if choices.startswith("one of:") else ""
        add(P_STRING, "", refuse_any, "empty string")
        add(P_STRING, LONG_STRING, refuse_any, "long string")
        add(P_STRING, "héllo wörld ✓", refuse_any, "unicode")
        add(P_INTEGER, INT64_MAX, wrong, "int64 max")
        add(P_DOUBLE, math.inf, wrong, "inf")
        add(P_STRING_ARRAY, ["a", "b"], wrong, "array")
    elif kind in (P_DOUBLE_ARRAY, P_INTEGER_ARRAY, P_BOOL_ARRAY, P_STRING_ARRAY):
        length = len(current) if isinstance(current, tuple) else 3
        fixed = "values" in descriptor.additional_constraints
        if isinstance(current, tuple):
            add(kind, list(current), "", "valid (current)")
        if kind == P_DOUBLE_ARRAY:
            add(P_DOUBLE_ARRAY, [math.nan] * length, "not finite", "nan elements")
            add(P_DOUBLE_ARRAY, [math.inf] * length, "not finite", "inf elements")
            add(P_DOUBLE_ARRAY, [1e300] * length, "outside the range" if descriptor.additional_constraints
                else "", "1e300 elements")
            add(P_DOUBLE_ARRAY, [5e-324] * length, "", "subnormal elements")
            add(P_DOUBLE_ARRAY, [0.0] * 1000, "wrong length" if fixed else "", "1000 elements")
            add(P_DOUBLE_ARRAY, [], "wrong length" if fixed else "", "empty")
        add(P_DOUBLE, 1.0, wrong, "scalar")
        add(P_STRING, LONG_STRING, wrong, "long string")
    else:
        add(P_DOUBLE, math.nan, wrong, "nan")
    return cases


def input_phase_names() -> list[tuple[str, str]]:
    """(topic, variant) of every input phase ``omni fuzz inputs`` runs."""
    return [(topic, variant) for topic, variant, _ in Fuzzer(Report()).input_phases()]


# ----------------------------------------------------------------------------- the three modes
class Fuzzer:
    """One fuzz run over a graph it launches (and relaunches after each SIGKILL)."""

    def __init__(self, report: Report, max_updates: int | None = None, max_phases: int | None = None,
                 duration_s: float | None = None,
                 kills: tuple[str, ...] | None = None, stops: tuple[float, ...] = (0.5, 2.0),
                 stop_nodes: tuple[str, ...] | None = None, seed: int = 0, output: Any = None,
                 domain_id: int | None = None) -> None:
        self.report = report
        self.duration_s = duration_s     # wall-time cap of each mode's loop (None: no cap)
        self.max_updates = max_updates
        self.max_phases = max_phases
        self.kills = tuple(topics.NODES) if kills is None else kills
        self.stops = stops
        self.stop_nodes = tuple(topics.NODES) if stop_nodes is None else stop_nodes
        self.rng = random.Random(seed)
        self.output = output
        self.domain_id = domain_id
        self.graph = None
        self.fuzz: FuzzNode | None = None
        # Wall (monotonic) time each "SAFE HOLD at t" line of the rate loop was read.
        self._hold_lines: list[float] = []
        self._killed: set[str] = set()
        self._counted_exits = 0

    def say(self, text: str) -> None:
        if self.output is not None:
            self.output.write(f"[omni fuzz] {text}\n")
            self.output.flush()

    # -- the graph ------------------------------------------------------------------------------
    def launch(self, time_mode: str) -> None:
        from omni_bringup.graph import Graph, free_domain_id

        domain = self.domain_id if self.domain_id is not None else free_domain_id()
        self._hold_lines = []

        def on_line(node: str, line: str) -> None:
            if node == "rate_loop":
                match = SAFE_HOLD_LINE.search(line)
                if match:
                    self._hold_lines.append(time.monotonic())

        self.graph = Graph(time_mode=time_mode, scenario="hover", domain_id=domain, output=None, on_line=on_line,
                           overrides={"plant": {"wait_for_nodes": FUZZ_NODE}})
        self.fuzz = FuzzNode(self.graph.namespace, domain, time_mode == "lockstep",
                             templates=time_mode == "lockstep")
        self._killed = set()
        self._counted_exits = 0
        self.graph.start()
        if not self.graph.wait_up(timeout_s=120.0, report=False):
            self.collect_exits()
            raise RuntimeError(f"graph did not come up: {self.graph.describe_exit() or self.graph.up()}")
        # Flying: ground truth arrives and a second of flight has passed.
        if not self.fuzz.wait_sim(1.0, 60.0):
            raise RuntimeError("the graph came up but simulation time does not advance")
        self.fuzz.take_window()
        self.say(f"graph up ({time_mode}, domain {domain})")

    def shutdown(self) -> None:
        if self.fuzz is not None:
            self.report.rotor_commands += self.fuzz.rotor_commands
            self.report.nonfinite_rotor_commands += self.fuzz.nonfinite_rotor_commands
            self.report.max_position_error_m = max(self.report.max_position_error_m, self.fuzz.take_window())
        if self.graph is not None:
            self.collect_exits()
            self.graph.stop()
        if self.fuzz is not None:
            self.fuzz.close()
        self.graph = None
        self.fuzz = None

    def collect_exits(self) -> list[str]:
        """Nodes that ended since the last look; the ones nobody killed are crashes (with their first lines)."""
        if self.graph is None:
            return []
        exits = self.graph.poll()
        new = exits[self._counted_exits:]
        self._counted_exits = len(exits)
        crashed = []
        for name, code, why in new:
            if name in self._killed:
                continue
            tail = list(self.graph.processes[name].tail)
            start = next((i for i, line in enumerate(tail) if "Traceback" in line or "rror" in line), max(0, len(tail) - 6))
            self.report.node_crashes += 1
            self.report.crashes.append({"node": name, "exit_code": code, "why": why, "first_lines": tail[start:start + 8]})
            crashed.append(name)
        return crashed

    def alive(self) -> list[str]:
        return [p.name for p in self.graph.processes.values() if p.process is not None and p.process.poll() is None]

    # -- params ---------------------------------------------------------------------------------
    def run_params(self) -> None:
        fuzz = self.fuzz
        work: list[tuple[str, str, Any, Case]] = []
        for node in topics.NODES:
            names = fuzz.list_parameters(node)
            if names is None:
                self.report.unanswered_parameter_calls += 1
                continue
            descriptors = fuzz.describe(node, names) or []
            values = fuzz.get(node, names) or []
            self.report.parameter_nodes[node] = len(names)
            for name, descriptor, pv in zip(names, descriptors, values):
                if name.startswith("qos_overrides."):
                    continue
                self.report.parameters_fuzzed += 1
                for case in parameter_cases(name, descriptor, value_of(pv)):
                    work.append((node, name, pv, case))
        # The values held at start, of every parameter (not only the sampled ones): a pinned update is
        # made whatever the sample holds.
        originals = {(node, name): pv for node, name, pv, _ in work}
        if self.max_updates is not None and len(work) > self.max_updates:
            # A sample that still reaches every parameter once before it repeats any.
            by_param: dict[tuple[str, str], list] = {}
            for item in work:
                by_param.setdefault((item[0], item[1]), []).append(item)
            for items in by_param.values():
                self.rng.shuffle(items)
            groups = list(by_param.values())
            self.rng.shuffle(groups)
            sample: list = []
            while len(sample) < self.max_updates and any(groups):
                for items in groups:
                    if items and len(sample) < self.max_updates:
                        sample.append(items.pop())
            work = sample
        for node, name, value in getattr(self, "pinned", ()) or ():
            if (node, name) in originals:
                kind = P_DOUBLE if isinstance(value, float) else P_INTEGER if isinstance(value, int) else P_STRING
                work.append((node, name, originals[(node, name)], Case(_pv(kind, value), "pinned", f"pinned {value!r}")))
        self.say(f"params: {len(work)} updates over {self.report.parameters_fuzzed} parameters")
        dead: set[str] = set()
        deadline = time.monotonic() + self.duration_s if self.duration_s is not None else math.inf
        current: dict[tuple[str, str], Any] = {}
        for k, (node, name, original, case) in enumerate(work):
            if time.monotonic() > deadline:
                self.report.notes.append(f"params: --duration reached after {k} of {len(work)} updates")
                break
            if node in dead:
                continue
            self.report.parameter_updates += 1
            result = fuzz.set(node, name, case.value)
            after = fuzz.get(node, [name])
            if result is None or after is None:
                self.report.unanswered_parameter_calls += 1
                if self.collect_exits():
                    dead |= set(self.graph.processes) - set(self.alive())
                continue
            now = value_of(after[0])
            before = current.get((node, name), value_of(original))   # what it held just before this set
            sent = value_of(case.value)
            if case.must_refuse == "pinned":
                self.report.pinned_cases.append({"node": node, "name": name, "value": sent,
                                                 "accepted": bool(result.successful), "reason": result.reason,
                                                 "value_after": now})
            if not result.successful:
                if not _same(now, before):
                    self.report.refused_values_applied += 1
                    if len(self.report.refused_value_examples) < 10:
                        self.report.refused_value_examples.append(
                            f"{node} {name} = {_short(sent)} ({case.label}): refused ({result.reason[:120]}) "
                            f"but the value is now {_short(now)}")
            else:
                if case.must_refuse and case.must_refuse != "pinned":
                    self.report.invalid_values_accepted += 1
                    if len(self.report.invalid_accepted_examples) < 10:
                        self.report.invalid_accepted_examples.append(
                            f"{node} {name} = {_short(sent)} ({case.label}: {case.must_refuse}) accepted")
                if not _same(now, value_of(original)):
                    restored = fuzz.set(node, name, original)
                    if restored is None or not restored.successful:
                        self.report.notes.append(f"could not restore {node} {name} to {_short(value_of(original))}: "
                                                 f"{getattr(restored, 'reason', 'no answer')}")
                    held = fuzz.get(node, [name])
                    if held is not None:
                        current[(node, name)] = value_of(held[0])
            if k % 500 == 0:
                self.say(f"params: {k} of {len(work)} updates")
            if k % 50 == 0 and self.collect_exits():
                dead |= set(self.graph.processes) - set(self.alive())
        self.collect_exits()
        self.report.params_max_position_error_m = max(self.report.params_max_position_error_m,
                                                      self.fuzz.take_window())

    # -- inputs ---------------------------------------------------------------------------------
    def input_phases(self) -> list[tuple[str, str, Callable[[Any], list[Any]]]]:
        """(topic, variant, make(template) -> messages to publish) for every input topic."""
        phases: list[tuple[str, str, Callable[[Any], list[Any]]]] = []
        for name in INPUT_TOPICS:
            if name == "/clock":
                phases += [
                    (name, "backwards", lambda m: [_clock(m, 0, 0)]),
                    (name, "future +100 s", lambda m: [_clock(m, m.clock.sec + 100, m.clock.nanosec)]),
                    (name, "overflowing (int32 max s)", lambda m: [_clock(m, INT32_MAX, 999_999_999)]),
                    (name, "negative", lambda m: [_clock(m, -5, 0)]),
                    (name, "2 kHz burst", lambda m: [m] * 40),
                ]
                continue
            phases += [
                (name, "nan", lambda m: [_set_floats(m, math.nan)]),
                (name, "inf", lambda m: [_set_floats(m, math.inf)]),
                (name, "1e30", lambda m: [_set_floats(m, 1e30)]),
                (name, "wrong frame_id", lambda m: [_frame(m, "fuzz_frame")]),
                (name, "past stamp (-10 s)", lambda m: [_shift(m, -10.0)]),
                (name, "future stamp (+100 s)", lambda m: [_shift(m, 100.0)]),
                (name, "overflowing stamp (int32 max s)", lambda m: [_stamp(m, INT32_MAX, 999_999_999)]),
                (name, "2 kHz burst (40 copies)", lambda m: [m] * 40),
                (name, "one extra message", lambda m: [m]),
                (name, "25 extra messages", lambda m: [m] * 25),
            ]
            if _has_quaternion(topics.msg_class(topics.topic(name).msg_type)()):
                phases.append((name, "zero quaternion", lambda m: [_zero_quaternion(m)]))
        return phases

    def run_inputs(self, window_s: float = 0.6) -> None:
        """Each phase: inject, fly ``window_s`` of simulation time watching, then let the loop settle."""
        phases = self.input_phases()
        if getattr(self, "only_phases", None):
            wanted = set(self.only_phases)
            phases = [p for p in phases if (p[0], p[1]) in wanted]
        elif self.max_phases is not None and len(phases) > self.max_phases:
            # Every topic keeps at least one phase.
            self.rng.shuffle(phases)
            by_topic: dict[str, list] = {}
            for phase in phases:
                by_topic.setdefault(phase[0], []).append(phase)
            chosen = [items.pop() for items in by_topic.values()]
            rest = [p for items in by_topic.values() for p in items]
            phases = chosen + rest[:max(0, self.max_phases - len(chosen))]
        self.say(f"inputs: {len(phases)} phases over {len({p[0] for p in phases})} topics")
        deadline = time.monotonic() + self.duration_s if self.duration_s is not None else math.inf
        for index, (name, variant, make) in enumerate(phases):
            if index % 10 == 0:
                self.say(f"inputs: phase {index + 1} of {len(phases)}")
            if time.monotonic() > deadline:
                self.report.notes.append(f"inputs: --duration reached after {self.report.input_phases} phases")
                break
            if "rate_loop" not in self.alive() or "plant" not in self.alive():
                self.report.notes.append(f"input phases stopped before {name} {variant}: the graph lost a node")
                break
            template = self.fuzz.template(name)
            entry: dict[str, Any] = {"topic": name, "variant": variant}
            if template is None:
                entry["skipped"] = "no message seen on this topic yet"
                self.report.phases.append(entry)
                continue
            self.fuzz.take_window()
            rejected_before = self.fuzz.rejected_inputs
            try:
                messages = make(template)
                for msg in messages:
                    self.fuzz.publish(name, msg)
                    if len(messages) > 1:
                        time.sleep(0.0005)   # 2 kHz
            except Exception as error:  # noqa: BLE001 -- a message rclpy cannot even build: say so
                entry["not_sent"] = f"{type(error).__name__}: {error}"
            advanced = self.fuzz.wait_sim(window_s, 15.0)
            entry["max_position_error_m"] = round(self.fuzz.take_window(), 4)
            entry["sim_time_advanced"] = advanced
            entry["safe_hold"] = self.fuzz.safe_hold
            if self.fuzz.safe_hold:
                entry["safe_hold_reason"] = self.fuzz.safe_hold_reason
            entry["rejected_inputs"] = self.fuzz.rejected_inputs - rejected_before
            crashed = self.collect_exits()
            if crashed:
                entry["crashed"] = crashed
            self.report.max_position_error_m = max(self.report.max_position_error_m, entry["max_position_error_m"])
            self.report.phases.append(entry)
            self.report.input_phases += 1
            # Let the loop settle before the next phase (a phase's error stays its own).
            self.fuzz.wait_sim(window_s, 10.0)
            self.report.max_position_error_m = max(self.report.max_position_error_m, self.fuzz.take_window())

    # -- faults ---------------------------------------------------------------------------------
    def run_stops(self) -> None:
        for node in self.stop_nodes:
            for pause in self.stops:
                if node not in self.alive():
                    continue
                process = self.graph.processes[node].process
                # A stop is timed from a flying loop: one still holding (the previous stop, or DEGRADED on a
                # loaded machine) would print no new SAFE HOLD line, and the next hold -- another phase's --
                # would be taken for this one's (3.6 s after a 0.5 s stop, seen at load 6).
                settled = self._wait_flying(SETTLE_BEFORE_STOP_S)
                self.fuzz.take_window()
                holds_before = len(self._hold_lines)
                held_before = self.fuzz.safe_hold
                # Timed on the wall clock, from the signal to the moment the loop's line is read (its
                # output pipe is unbuffered; in realtime simulated time is wall time).  Not from the stamps
                # this process receives: its 500 Hz subscriptions fall behind on a loaded machine, and the
                # onboard time it saw at the stop was 0.3-1.6 s old after a few phases.
                t_stop = time.monotonic()
                os.kill(process.pid, signal.SIGSTOP)
                time.sleep(pause)
                os.kill(process.pid, signal.SIGCONT)
                self.fuzz.wait_sim(1.5, 10.0)
                entry: dict[str, Any] = {"node": node, "sigstop_s": pause,
                                         "max_position_error_m": round(self.fuzz.take_window(), 4),
                                         "safe_hold_before": held_before, "settled_before": settled}
                if held_before:
                    entry["safe_hold_reason_before"] = self.fuzz.safe_hold_reason
                holds = self._hold_lines[holds_before:]
                entry["safe_holds_after_stop_s"] = [round(h - t_stop, 3) for h in holds[:3]]
                if node in ("position_controller", "attitude_controller", "mocap_bridge"):
                    latency = None
                    # Only a hold that began while the node was stopped (or just after: the watchdog's
                    # timeout may exceed a short stop) is this stop's.
                    own = [h for h in holds if 0.0 <= h - t_stop <= pause + 1.0]
                    if own and not held_before:
                        latency = round(own[0] - t_stop, 4)
                    entry["safe_hold_latency_s"] = latency
                    self.report.safe_hold_latency_s.setdefault(f"{node} {pause:g} s", []).append(latency)
                crashed = self.collect_exits()
                if crashed:
                    entry["crashed"] = crashed
                self.report.fault_phases.append(entry)
                self.report.max_position_error_m = max(self.report.max_position_error_m, entry["max_position_error_m"])

    def _wait_flying(self, timeout_s: float) -> bool:
        """Wait (wall time) until the rate loop reports no safe hold and the vehicle is back within
        SETTLED_ERROR_M of the hover point (a phase's error is its own, not the last one's recovery:
        a 0.5 s trajectory stop read 0.29 m while the vehicle was still coming back from the mocap
        bridge's 2 s stop); False if it did not settle in time."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            position = self.fuzz.position
            settled = position is not None and math.dist(position, HOVER_POINT_M) < SETTLED_ERROR_M
            if settled and not self.fuzz.safe_hold:
                return True
            time.sleep(0.02)
        return False

    def kill(self, node: str) -> None:
        process = self.graph.processes[node].process
        self._killed.add(node)
        os.kill(process.pid, signal.SIGKILL)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and process.poll() is None:
            time.sleep(0.05)
        time.sleep(1.0)  # what the others do without it
        exits = self.graph.poll()
        named = [e for e in exits if e[0] == node]
        entry = {"node": node, "supervisor_named_it": bool(named and named[0][1] == -signal.SIGKILL),
                 "exit": self.graph.describe_exit()}
        others = self.collect_exits()
        if others:
            entry["others_crashed"] = others
        self.report.kills.append(entry)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# ----------------------------------------------------------------------------- message mutations
def _set_floats(msg: Any, value: float) -> Any:
    """Every float field of ``msg`` (not the stamp) set to ``value``."""
    for name, kind in msg.get_fields_and_field_types().items():
        current = getattr(msg, name)
        if name == "header" or kind.startswith("builtin_interfaces"):
            continue
        if isinstance(current, float):
            setattr(msg, name, value)
        elif hasattr(current, "get_fields_and_field_types"):
            _set_floats(current, value)
        elif kind.startswith(("sequence<double", "double[", "sequence<float", "float[")):
            setattr(msg, name, [value] * len(current))
    return msg


def _header(msg: Any) -> Any | None:
    return getattr(msg, "header", None)


def _frame(msg: Any, frame: str) -> Any:
    header = _header(msg)
    if header is not None:
        header.frame_id = frame
    return msg


def _stamp(msg: Any, sec: int, nanosec: int) -> Any:
    header = _header(msg)
    if header is not None:
        header.stamp.sec = int(sec)
        header.stamp.nanosec = int(nanosec)
    return msg


def _shift(msg: Any, seconds: float) -> Any:
    header = _header(msg)
    if header is not None:
        total = header.stamp.sec * 1_000_000_000 + header.stamp.nanosec + int(seconds * 1e9)
        total = max(0, min(total, INT32_MAX * 1_000_000_000))
        header.stamp.sec, header.stamp.nanosec = divmod(total, 1_000_000_000)
    return msg


def _clock(msg: Any, sec: int, nanosec: int) -> Any:
    msg.clock.sec = int(sec)
    msg.clock.nanosec = int(nanosec)
    return msg


def _has_quaternion(msg: Any) -> bool:
    for name, kind in msg.get_fields_and_field_types().items():
        if kind == "geometry_msgs/Quaternion":
            return True
        value = getattr(msg, name)
        if hasattr(value, "get_fields_and_field_types") and _has_quaternion(value):
            return True
    return False


def _zero_quaternion(msg: Any) -> Any:
    for name, kind in msg.get_fields_and_field_types().items():
        value = getattr(msg, name)
        if kind == "geometry_msgs/Quaternion":
            value.x = value.y = value.z = value.w = 0.0
        elif hasattr(value, "get_fields_and_field_types"):
            _zero_quaternion(value)
    return msg


# ----------------------------------------------------------------------------- entry point
MODES = ("params", "inputs", "faults")


def run(mode: str, duration_s: float | None = None, short: bool = False, output: Any = None,
        domain_id: int | None = None, seed: int = 0, only_phases: tuple[tuple[str, str], ...] | None = None,
        stop_nodes: tuple[str, ...] | None = None, kills: tuple[str, ...] | None = None,
        pinned: tuple[tuple[str, str, Any], ...] = ()) -> Report:
    """Fuzz the live graph in ``mode`` (params | inputs | faults | all, or "params+inputs").

    ``short``: the test suite's size -- 120 parameter updates, 10 input phases (on the same lockstep
    graph), a 0.5 s SIGSTOP of position_controller and a SIGKILL of trajectory (on one realtime graph).
    ``only_phases``: (topic, variant) input phases to run instead of all; ``stop_nodes`` / ``kills``:
    the nodes to SIGSTOP / SIGKILL instead of every node; ``pinned``: (node, parameter, value) updates
    made besides the sample, each reported in ``pinned_cases``.
    """
    names = mode.split("+")
    if any(n not in MODES + ("all",) for n in names):
        raise ValueError(f"unknown fuzz mode {mode!r}; valid: {', '.join(MODES + ('all',))}")
    modes = list(MODES) if "all" in names else [m for m in MODES if m in names]
    report = Report(modes=modes)
    start = time.monotonic()
    fuzzer = Fuzzer(report, max_updates=120 if short else None, max_phases=10 if short else None,
                    duration_s=duration_s,
                    kills=kills if kills is not None else (("trajectory",) if short else None),
                    stops=(0.5,) if short else (0.5, 2.0),
                    stop_nodes=stop_nodes if stop_nodes is not None else (("position_controller",) if short else None),
                    seed=seed, output=output, domain_id=domain_id)
    fuzzer.only_phases = only_phases
    fuzzer.pinned = pinned
    try:
        if "params" in modes or "inputs" in modes:
            fuzzer.launch("lockstep")
            if "params" in modes:
                fuzzer.run_params()
            if "inputs" in modes:
                if "params" in modes and not short:
                    # Parameter fuzzing may leave the vehicle off its point (valid edge values were applied,
                    # briefly): the input phases start from a fresh graph.
                    fuzzer.shutdown()
                    fuzzer.launch("lockstep")
                fuzzer.run_inputs(window_s=0.3 if short else 0.6)
            fuzzer.shutdown()
        if "faults" in modes:
            fuzzer.launch("realtime")
            fuzzer.run_stops()
            for k, node in enumerate(fuzzer.kills):
                if k > 0:   # each SIGKILL in a graph of its own: the others see one node die at a time
                    fuzzer.shutdown()
                    fuzzer.launch("realtime")
                fuzzer.kill(node)
            fuzzer.shutdown()
    finally:
        fuzzer.shutdown()
        report.wall_s = time.monotonic() - start
    return report
