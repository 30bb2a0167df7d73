"""``omni view``: serve the running graph to Foxglove, live (Foxglove WebSocket protocol).

    omni view [--port 8765] [--host 127.0.0.1] [--namespace /omni] [--vehicle FILE] [--duration S]

Open Foxglove, "Open connection", ``ws://HOST:PORT``; the layout ``docs/foxglove_layout.json``
shows the 3-D scene, the errors, the thrusts and the biases (it opens a bag of ``omni fly`` too).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

from omni_ros import topics
from omni_bringup.cli_args import positive_seconds


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765; 0: any free port)")
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1; 0.0.0.0: all)")
    parser.add_argument("--namespace", default=topics.DEFAULT_NAMESPACE, help="vehicle namespace (default /omni)")
    parser.add_argument("--vehicle", default=None, help="vehicle params file, for the rotor arrows (default: the shipped one)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID of the graph")
    parser.add_argument("--duration", type=positive_seconds, default=None, help="stop after S wall seconds")


def foxglove_port(text: str) -> int:
    """``--foxglove [PORT]`` of omni launch|fly: a TCP port, 0 for any free one."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--foxglove {text!r}: a port number 0..65535") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"--foxglove {port}: allowed 0..65535")
    return port


class ViewProcess:
    """``omni view`` beside a graph (``omni launch|fly --foxglove``): its own process, so that
    serving Foxglove takes no time from the launcher's monitor, stopped with the graph."""

    def __init__(self, env: dict[str, str], namespace: str, port: int, vehicle: str | None = None) -> None:
        argv = [sys.executable, "-m", "omni_bringup.cli", "view", "--port", str(port), "--namespace", namespace]
        if vehicle:
            argv += ["--vehicle", vehicle]
        # Its lines go to stderr: the launcher's stdout may be a --json summary.
        self.process = subprocess.Popen(argv, env=env, stdout=sys.stderr.fileno())

    def stop(self, timeout_s: float = 5.0) -> int:
        """Stop it as Ctrl-C does; its exit code (0: served until stopped)."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return self.process.returncode


def run(args: argparse.Namespace) -> int:
    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port {args.port}: allowed 0..65535")
    if args.domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    from omni_model import default_vehicle_file, load_vehicle, params_file

    vehicle = load_vehicle(params_file(args.vehicle) if args.vehicle else default_vehicle_file())
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from omni_bringup.live_view import LiveView

    rclpy.init()
    node = rclpy.create_node("omni_live_view", namespace=args.namespace)
    view = None
    try:
        view = LiveView(node, args.namespace, vehicle, args.host, args.port)
        print(f"omni view: serving {args.namespace} on ws://{args.host}:{view.port} (Foxglove: Open connection)",
              flush=True)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        end = None if args.duration is None else time.monotonic() + args.duration
        while rclpy.ok() and (end is None or time.monotonic() < end):
            executor.spin_once(timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    finally:
        if view is not None:
            print(f"omni view: forwarded {sum(view.forwarded.values())} messages, {view.scenes} scenes", file=sys.stderr)
            view.stop()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
