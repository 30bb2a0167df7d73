"""The one ``main()`` every node of the graph uses (STYLE item 10).

SIGINT and SIGTERM end the node quietly with exit code 0 (a Ctrl-C that arrives before the
handlers are in place is a ``KeyboardInterrupt``, also exit code 0).  The node handles them
itself instead of rclpy's handlers, which shut the context down at once: after the spin has
stopped it first waits (up to ``ACK_WAIT_S``) until every reliable reader has acknowledged
every sample its publishers wrote, then shuts down.  A graph stopped right after a lockstep
flight thus leaves everything it published in the histories of the readers still listening
(the test's monitor, a recorder): on a loaded machine a reader's shared-memory port overflows
now and then, the middleware repairs the loss from the writer's history at its next heartbeat
-- which, at the end of a flight, came after the writer had exited.  The graph's writers send a
heartbeat every 100 ms (omni_bringup/fastdds_graph.xml, set by omni_bringup.graph), so the
wait is short; with Fast DDS's default of 3 s it took 1-2 s per node.  A bad
parameter (missing file, unknown key, value out of range) is reported in one line naming the
file, the key and the allowed range, and the process exits with code 2, so a launcher can
say which node failed and why.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from typing import Callable, Sequence

EXIT_OK = 0
EXIT_BAD_PARAMETER = 2
EXIT_CRASH = 1

# Longest wait at shutdown for the readers' acknowledgements (the supervisor sends SIGTERM 5 s
# after SIGINT); a reader that vanished without saying so is not waited for beyond it.
ACK_WAIT_S = 2.0
# The spin wakes at least this often to notice a stop signal (Python runs signal handlers only
# between bytecodes, not inside rcl_wait).
SPIN_POLL_S = 0.1


def wait_for_acknowledgements(node, timeout_s: float = ACK_WAIT_S) -> bool:
    """Wait until every sample ``node``'s reliable publishers wrote is acknowledged; False on timeout."""
    import time

    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s
    ok = True
    for publisher in list(node.publishers):
        remaining = deadline - time.monotonic()
        try:
            ok = publisher.wait_for_all_acked(Duration(nanoseconds=max(0, int(remaining * 1e9)))) and ok
        except Exception:  # noqa: BLE001 -- a destroyed or invalid publisher: nothing left to deliver
            pass
    return ok


def params_files(argv: Sequence[str] | None = None) -> list[str]:
    """The ``--params-file`` arguments of this process (for error messages)."""
    argv = list(sys.argv if argv is None else argv)
    return [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--params-file"]


# The executor every node process spins (OMNI_EXECUTOR): "events" is rclpy's EventsExecutor
# (rclpy.experimental, C++: no wait set rebuilt in Python on every wake-up, which profiled at
# 19-29 % of a 500 Hz node's time); "single" the SingleThreadedExecutor.  Both fly identical
# lockstep data (tests/graph/test_compose.py runs the determinism check with each).
EXECUTORS = ("events", "single")
DEFAULT_EXECUTOR = "events"

# Node name -> "module:Class": what a composed process (several nodes, one executor) builds.
NODE_CLASSES: dict[str, str] = {
    "plant": "omni_sim.node:PlantNode",
    "mocap_bridge": "omni_mocap_bridge.node:MocapBridgeNode",
    "trajectory": "omni_position_ctrl.trajectory_node:TrajectoryNode",
    "position_controller": "omni_position_ctrl.node:PositionControllerNode",
    "attitude_controller": "omni_attitude_ctrl.node:AttitudeControllerNode",
    "rate_loop": "omni_allocator.node:RateLoopNode",
}


def executor_name() -> str:
    """The executor OMNI_EXECUTOR asks for; a clear error naming the value otherwise."""
    name = os.environ.get("OMNI_EXECUTOR", "") or DEFAULT_EXECUTOR
    if name not in EXECUTORS:
        raise ValueError(f"OMNI_EXECUTOR = {name!r}; allowed: {', '.join(EXECUTORS)}")
    return name


def make_executor(name: str | None = None, context=None):
    name = name or executor_name()
    kwargs = {} if context is None else {"context": context}
    if name == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(**kwargs)
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(**kwargs)


def quiet_garbage_collector() -> None:
    """After start-up: collect once and freeze what survived (gc.freeze).

    The objects made while building the nodes (modules, numba dispatchers, parameter
    descriptors) are never garbage; frozen, a collection no longer walks them, so the
    collections that still run in a loop take microseconds, not the milliseconds a full
    traversal of a ROS node process takes.  The young-generation threshold is raised so they
    also run rarely: the hot paths allocate few container objects.
    """
    import gc

    gc.collect()
    gc.freeze()
    gc.set_threshold(50_000, 20, 100)


def realtime_from_environment(name: str) -> None:
    """OMNI_REALTIME_PRIORITY / OMNI_REALTIME_CPUS (set by the launcher in realtime mode for the nodes
    without scheduling parameters of their own): SCHED_FIFO / CPU affinity for this process, or a
    one-line note why not."""
    priority = os.environ.get("OMNI_REALTIME_PRIORITY", "")
    cpus = os.environ.get("OMNI_REALTIME_CPUS", "")
    if not (priority or cpus):
        return
    from omni_ros.deadline import RealtimeParams, apply_realtime

    try:
        params = RealtimeParams(priority=int(priority or 0), cpus=cpus)
    except ValueError as error:
        print(f"{name}: OMNI_REALTIME_PRIORITY / OMNI_REALTIME_CPUS ignored: {error}", file=sys.stderr)
        return
    note = apply_realtime(params, name)
    if note:
        print(note, flush=True)


def run_node(factory: Callable[[], object], name: str, argv: Sequence[str] | None = None) -> int:
    """Create the node with ``factory`` and spin it until shutdown; returns the exit code."""
    return run_nodes([(name, factory)], name, argv)


def run_nodes(factories: Sequence[tuple[str, Callable[[], object]]], name: str,
              argv: Sequence[str] | None = None) -> int:
    """Create the nodes, spin them all on one executor until shutdown; returns the exit code.

    One node: the usual node process.  Several: a composed process (the way ROS 2 component
    containers are used), the same node classes sharing one process and one executor, so a
    message between them never leaves the process's DDS participant.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from omni_model.params import ParameterError

    argv = list(sys.argv if argv is None else argv)
    for path in params_files(argv):
        if not os.path.isfile(path):
            print(f"{name}: error: params file {path} does not exist", file=sys.stderr)
            return EXIT_BAD_PARAMETER
    try:
        which = executor_name()
    except ValueError as error:
        print(f"{name}: error: {error}", file=sys.stderr)
        return EXIT_BAD_PARAMETER
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()

    def on_signal(signum, frame) -> None:
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)

    def spin(executor) -> None:
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_POLL_S)

    nodes: list = []
    code = EXIT_OK
    current = name
    try:
        from omni_ros.clock_guard import guard_clock

        for node_name, factory in factories:
            current = node_name
            nodes.append(factory())
            guard_clock(nodes[-1])  # one bad /clock message must not kill the node
        current = name
        executor = make_executor(which)
        for node in nodes:
            executor.add_node(node)
        quiet_garbage_collector()
        realtime_from_environment(name)
        for node in nodes:  # start hooks that must run after the GC is quiet (realtime loop threads)
            started = getattr(node, "after_start_up", None)
            if callable(started):
                started()
        profile_dir = os.environ.get("OMNI_PROFILE_DIR")
        if profile_dir:  # developer aid: cProfile of the spin, written at shutdown
            import cProfile

            profiler = cProfile.Profile()
            try:
                profiler.runcall(spin, executor)
            finally:
                profiler.dump_stats(os.path.join(profile_dir, f"{name}.prof"))
        else:
            spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ParameterError, ValueError) as error:
        files = params_files(argv)
        where = f" (params files: {', '.join(files)})" if files else ""
        print(f"{current}: error: {error}{where}", file=sys.stderr)
        code = EXIT_BAD_PARAMETER
    except Exception as error:  # noqa: BLE001 -- report any crash in one line, then exit non-zero
        import traceback

        traceback.print_exc()
        print(f"{current}: crashed: {type(error).__name__}: {error}", file=sys.stderr)
        code = EXIT_CRASH
    finally:
        for node in nodes:
            close = getattr(node, "close", None)
            if callable(close):
                try:
                    close()
                except Exception:  # noqa: BLE001 -- shutting down anyway
                    pass
        for node in nodes:
            if rclpy.ok():
                wait_for_acknowledgements(node)
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def node_class(node: str):
    """The class of graph node ``node`` (NODE_CLASSES)."""
    import importlib

    if node not in NODE_CLASSES:
        raise ValueError(f"unknown node {node!r}; valid: {', '.join(NODE_CLASSES)}")
    module, _, cls = NODE_CLASSES[node].partition(":")
    return getattr(importlib.import_module(module), cls)


def main(args: list[str] | None = None) -> int:
    """``python -m omni_ros.node_main NODE [NODE ...] --ros-args ...``: the nodes in one process."""
    argv = list(sys.argv if args is None else args)
    ros = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    names = argv[1:ros]
    if not names:
        print("node_main: error: name the nodes to compose, e.g. plant rate_loop", file=sys.stderr)
        return EXIT_BAD_PARAMETER
    try:
        factories = [(n, node_class(n)) for n in names]
    except ValueError as error:
        print(f"node_main: error: {error}", file=sys.stderr)
        return EXIT_BAD_PARAMETER
    return run_nodes(factories, "+".join(names), [argv[0], *argv[ros:]])


if __name__ == "__main__":
    raise SystemExit(main())
