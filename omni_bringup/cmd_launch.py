"""``omni launch``: start the whole node graph as separate processes and watch it.

Prints which nodes are up, forwards their output with a ``[node]`` prefix, and stops all of
them on Ctrl-C / SIGTERM, or as soon as one of them ends (saying which, with what exit code and
its last error line).  Exit code: 0 after Ctrl-C or ``--duration``, 1 when a node died, 2 for bad
input.

``--link topics`` (default): the six-node graph, everything on ROS topics.
``--link mavlink``: the offboard nodes talk to the flight computer over MAVLink 2
(:mod:`omni_bringup.mavlink_launch`): without ``--fc-url`` the whole loop flies in sim through
mavlink_bridge -> link_emulator -> fc_endpoint (FC rate loop + plant), lockstep by default
(``--wall-clock`` / ``--rate-factor``: on wall time); with
``--fc-url URL`` the offboard nodes and the bridge go to the external flight computer at URL
(``udpout:HOST:PORT``, ``udpin:HOST:PORT``, ``serial:DEVICE[:BAUD]``), on wall time.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from omni_bringup.cli_args import positive_seconds


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from omni_bringup.graph import add_graph_arguments

    add_graph_arguments(parser)
    parser.add_argument("--scenario", default="hover", help="scenario to fly (default hover)")
    parser.add_argument("--duration", type=positive_seconds, default=None,
                        help="simulated seconds, as in omni fly: the plant stops there and the graph is stopped "
                             "(with --link mavlink, where the flight computer flies in real time: wall seconds)")
    parser.add_argument("--wall-time", type=positive_seconds, default=None, metavar="S",
                        help="stop the graph after S seconds of wall time (default: until Ctrl-C)")
    parser.add_argument("--end-time", type=positive_seconds, default=None,
                        help="the plant stops advancing at this simulation time; the graph keeps running")
    add_link_arguments(parser)


LINKS = ("topics", "mavlink")


def add_link_arguments(parser: argparse.ArgumentParser) -> None:
    """``--link`` and the MAVLink options (shared with ``omni fly``)."""
    from omni_bringup import mavlink_launch as link_launch

    parser.add_argument("--link", default="topics", metavar="{topics,mavlink}",
                        help="topics: the six-node graph on ROS topics; mavlink: offboard nodes -> MAVLink 2 -> "
                             "flight computer (emulated fc_endpoint, or --fc-url)")
    link_launch.add_arguments(parser)


def check_link_arguments(args: argparse.Namespace) -> None:
    """Refuse an unknown link, a bad flight-computer URL, or link options without ``--link mavlink``."""
    from omni_mavlink.link import parse_url

    if args.link not in LINKS:
        raise ValueError(f"unknown link {args.link!r}; valid: {', '.join(LINKS)}")
    if args.link == "topics":
        if args.fc_url:
            raise ValueError(f"--fc-url {args.fc_url} needs --link mavlink (--link is {args.link!r})")
        return
    if args.fc_url:
        parse_url(args.fc_url)  # LinkError (a ValueError) names the URL and the valid forms
    if args.rate_factor <= 0 or args.rate_factor > 1:
        raise ValueError(f"--rate-factor {args.rate_factor:g} outside (0, 1]")
    from omni_bringup import mavlink_launch as link_launch

    link_launch.lockstep(args)  # --lockstep with --fc-url or --rate-factor: a ValueError naming both


def _say_degraded(process: str, line: str) -> None:
    """The rate loop's DEGRADED verdict (deadline monitor), repeated as the launcher's own line."""
    if process in ("rate_loop", "onboard") and "DEGRADED" in line:  # onboard: the composed group
        print(f"[omni] rate loop {line[line.index('DEGRADED'):]}", file=sys.stderr, flush=True)


# What the plant logs when it reaches its end_time_s (omni_sim.node); onboard: the composed group.
PLANT_END_LINE = "end_time_s reached"
PLANT_PROCESSES = ("plant", "onboard")


def _raise_interrupt(signum, frame):  # SIGTERM -> the same clean stop as Ctrl-C
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    from omni_bringup.graph import Graph, parse_compose, parse_sets

    if not hasattr(args, "link"):  # called with another parser's namespace
        args.link, args.fc_url = "topics", None
    check_link_arguments(args)
    duration = getattr(args, "duration", None)
    wall_time = getattr(args, "wall_time", None)
    if duration is not None and args.end_time is not None:
        raise ValueError(f"--duration {duration:g} and --end-time {args.end_time:g}: give one (--duration stops "
                         "the graph at that simulation time, --end-time only the plant)")
    if args.link == "mavlink":
        if duration is not None and wall_time is not None:
            raise ValueError("--link mavlink: the flight computer flies in real time; give --duration or --wall-time")
        args.duration = wall_time if wall_time is not None else duration
        return _run_link(args)

    reached_end = threading.Event()

    def on_line(process: str, line: str) -> None:
        _say_degraded(process, line)
        if process in PLANT_PROCESSES and PLANT_END_LINE in line:
            reached_end.set()

    graph = Graph(namespace=args.namespace, params_files=args.params, time_mode=args.time_mode,
                  scenario=args.scenario, profile=args.profile or None, law=args.law,
                  overrides=parse_sets(args.set), domain_id=args.domain_id,
                  end_time_s=duration if duration is not None else args.end_time,
                  private_clock=args.private_clock, compose=parse_compose(getattr(args, "compose", "")),
                  executor=getattr(args, "executor", None), on_line=on_line,
                  offboard_priority=getattr(args, "offboard_priority", None))
    nodes = sum(len(p.members) for p in graph.processes.values())
    composed = "".join(f"; {name}: {'+'.join(p.members)} in one process" for name, p in graph.processes.items()
                       if len(p.members) > 1)
    print(f"[omni] launching {nodes} nodes in {len(graph.processes)} processes in {graph.namespace} ({args.time_mode}, "
          f"scenario {args.scenario}, profile {args.profile}{composed}); params: "
          f"{', '.join(graph.source_params_files)}", flush=True)
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    code = 0
    view = None
    try:
        graph.start()
        if getattr(args, "foxglove", None) is not None:
            from omni_bringup.cmd_view import ViewProcess

            view = ViewProcess(graph.env, graph.namespace, args.foxglove)
        if graph.wait_up(timeout_s=90.0):
            print(f"[omni] all {nodes} nodes up; Ctrl-C stops them", flush=True)
        start = time.monotonic()
        while True:
            if graph.poll():
                print(f"[omni] {graph.describe_exit()}; stopping the others", file=sys.stderr, flush=True)
                code = 1
                break
            if duration is not None and reached_end.is_set():
                print(f"[omni] --duration: simulation time {duration:g} s reached; stopping", flush=True)
                break
            if wall_time is not None and time.monotonic() - start >= wall_time:
                print(f"[omni] --wall-time {wall_time:g} s over; stopping", flush=True)
                break
            time.sleep(0.1)
    except KeyboardInterrupt:
        print("[omni] interrupted; stopping all nodes", flush=True)
    finally:
        signal.signal(signal.SIGTERM, previous)
        if view is not None:
            view.stop()
        graph.stop()
        print("[omni] all nodes stopped", flush=True)
    return code


def _run_link(args: argparse.Namespace) -> int:
    """``--link mavlink``: omni_bringup.mavlink_launch supervises the offboard graph + bridge (+ emulator, FC)."""
    from omni_bringup import mavlink_launch as link_launch

    where = f"flight computer at {args.fc_url}" if args.fc_url else "emulated flight computer (fc_endpoint)"
    clock = "lockstep" if link_launch.lockstep(args) else f"wall clock, rate factor {args.rate_factor:g}"
    print(f"[omni] launching the offboard graph in {args.namespace} over MAVLink to the {where} "
          f"({clock}, scenario {args.scenario})", flush=True)
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        return link_launch.run(args)
    finally:
        signal.signal(signal.SIGTERM, previous)
