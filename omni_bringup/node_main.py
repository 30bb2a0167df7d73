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


def run_node(factory: Callable[[], object], name: str, argv: Sequence[str] | None = None) -> int:
    """Create the node with ``factory`` and spin it until shutdown; returns the exit code."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from omni_model.params import ParameterError

    argv = list(sys.argv if argv is None else argv)
    for path in params_files(argv):
        if not os.path.isfile(path):
            print(f"{name}: error: params file {path} does not exist", file=sys.stderr)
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

    node = None
    code = EXIT_OK
    try:
        node = factory()
        from omni_bringup.clock_guard import guard_clock

        guard_clock(node)  # one bad /clock message must not kill the node
        # OMNI_EXECUTOR=events: rclpy's experimental EventsExecutor.  Not the default: on these
        # wheels a lockstep graph with it did not make progress (sim-time timers, transient local).
        if os.environ.get("OMNI_EXECUTOR", "") == "events":
            from rclpy.experimental import EventsExecutor

            executor = EventsExecutor()
        else:
            executor = SingleThreadedExecutor()
        executor.add_node(node)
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
        print(f"{name}: error: {error}{where}", file=sys.stderr)
        code = EXIT_BAD_PARAMETER
    except Exception as error:  # noqa: BLE001 -- report any crash in one line, then exit non-zero
        import traceback

        traceback.print_exc()
        print(f"{name}: crashed: {type(error).__name__}: {error}", file=sys.stderr)
        code = EXIT_CRASH
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                try:
                    close()
                except Exception:  # noqa: BLE001 -- shutting down anyway
                    pass
            if rclpy.ok():
                wait_for_acknowledgements(node)
            node.destroy_node()
        rclpy.try_shutdown()
    return code
