"""``omni launch``: start the whole node graph as separate processes and watch it.

Prints which nodes are up, forwards their output with a ``[node]`` prefix, and stops all of
them on Ctrl-C / SIGTERM, or as soon as one of them ends (saying which, with what exit code and
its last error line).  Exit code: 0 after Ctrl-C or ``--duration``, 1 when a node died.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from omni_bringup.graph import add_graph_arguments

    add_graph_arguments(parser)
    parser.add_argument("--scenario", default="hover", help="scenario to fly (default hover)")
    parser.add_argument("--duration", type=float, default=None,
                        help="stop the graph after this many seconds of wall time (default: until Ctrl-C)")
    parser.add_argument("--end-time", type=float, default=None,
                        help="the plant stops advancing at this simulation time")


def _raise_interrupt(signum, frame):  # SIGTERM -> the same clean stop as Ctrl-C
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    from omni_bringup.graph import Graph, parse_sets

    graph = Graph(namespace=args.namespace, params_files=args.params, time_mode=args.time_mode,
                  scenario=args.scenario, profile=args.profile or None, law=args.law,
                  overrides=parse_sets(args.set), domain_id=args.domain_id, end_time_s=args.end_time,
                  private_clock=args.private_clock)
    print(f"[omni] launching {len(graph.processes)} nodes in {graph.namespace} ({args.time_mode}, "
          f"scenario {args.scenario}, profile {args.profile}); params: {', '.join(graph.source_params_files)}", flush=True)
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    code = 0
    try:
        graph.start()
        if graph.wait_up(timeout_s=90.0):
            print(f"[omni] all {len(graph.processes)} nodes up; Ctrl-C stops them", flush=True)
        start = time.monotonic()
        while True:
            if graph.poll():
                print(f"[omni] {graph.describe_exit()}; stopping the others", file=sys.stderr, flush=True)
                code = 1
                break
            if args.duration is not None and time.monotonic() - start >= args.duration:
                print(f"[omni] --duration {args.duration:g} s over; stopping", flush=True)
                break
            time.sleep(0.1)
    except KeyboardInterrupt:
        print("[omni] interrupted; stopping all nodes", flush=True)
    finally:
        signal.signal(signal.SIGTERM, previous)
        graph.stop()
        print("[omni] all nodes stopped", flush=True)
    return code
