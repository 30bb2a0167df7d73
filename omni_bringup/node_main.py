"""The one ``main()`` every node of the graph uses (STYLE item 10).

rclpy's default signal handlers turn SIGINT and SIGTERM into a context shutdown, which makes
``spin`` raise ``ExternalShutdownException``; a Ctrl-C that arrives before the handlers are in
place is a ``KeyboardInterrupt``.  Both end the node quietly with exit code 0.  A bad
parameter (missing file, unknown key, value out of range) is reported in one line naming the
file, the key and the allowed range, and the process exits with code 2, so a launcher can
say which node failed and why.
"""

from __future__ import annotations

import os
import sys
from typing import Callable, Sequence

EXIT_OK = 0
EXIT_BAD_PARAMETER = 2
EXIT_CRASH = 1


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
    rclpy.init(args=argv)
    node = None
    code = EXIT_OK
    try:
        node = factory()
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
                profiler.runcall(executor.spin)
            finally:
                profiler.dump_stats(os.path.join(profile_dir, f"{name}.prof"))
        else:
            executor.spin()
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
            node.destroy_node()
        rclpy.try_shutdown()
    return code
