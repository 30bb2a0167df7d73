"""``omni record DIR [TOPIC...]``: record topics into a rosbag2-compatible MCAP bag.

Relative topic names are resolved under ``--namespace`` (default /omni); with no topic every
discovered topic is recorded.  Stops on Ctrl-C / SIGTERM (bag closed and indexed) or after
``--duration``.  ``omni record --recover DIR`` re-indexes a bag left by a killed recorder.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="bag directory to create (rosbag2 layout: metadata.yaml + DIR_0.mcap)")
    parser.add_argument("topics", nargs="*", help="topics to record (relative ones under --namespace); default: all")
    parser.add_argument("--namespace", default="/omni", help="namespace for relative topic names (default /omni)")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds of wall time")
    parser.add_argument("--use-sim-time", action="store_true", help="stamp messages with /clock time (like rosbag2)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing bag directory")
    parser.add_argument("--progress", type=float, default=0.0, metavar="S", help="print a progress line every S seconds")
    parser.add_argument("--time", choices=("lockstep", "realtime"), default="lockstep", dest="time_mode",
                        help="the graph's time mode: its topics are subscribed at start with the matching QoS "
                             "(lockstep: reliable + transient local; realtime: best effort)")
    parser.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE",
                        help="store KEY=VALUE in the bag's custom_data (metadata.yaml), e.g. scenario=figure8")
    parser.add_argument("--recover", action="store_true",
                        help="do not record: rewrite the bag DIR (left by a killed recorder) with a full index")


def resolve_topics(topics: list[str], namespace: str) -> list[str]:
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return [t if t.startswith("/") else f"{ns}/{t}" for t in topics]


def run(args: argparse.Namespace) -> int:
    from omni_bringup import bag

    if args.recover:
        result = bag.recover(args.bag)
        print(f"recovered {result['messages']} messages in {len(result['topics'])} topics"
              + (f" (stopped at: {result['problem']})" if result["problem"] else ""))
        for topic, n in sorted(result["topics"].items()):
            print(f"  {topic:40s} {n:8d}")
        return 0

    from omni_bringup.recorder import graph_topics, record

    topics = resolve_topics(args.topics, args.namespace) or None
    custom = {}
    for item in args.meta:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--meta {item!r}: expected KEY=VALUE")
        custom[key] = value
    result = record(args.bag, topics, duration_s=args.duration, use_sim_time=args.use_sim_time,
                    overwrite=args.overwrite, progress_period_s=args.progress, custom_data=custom,
                    known=graph_topics(args.namespace, lockstep=args.time_mode == "lockstep"),
                    node_namespace=args.namespace)
    size = sum(f.stat().st_size for f in Path(args.bag).glob("*.mcap"))
    print(f"recorded {result['messages']} messages, {size / 1024:.1f} KiB, into {args.bag}")
    for topic, n in sorted(result["counts"].items()):
        if n:
            print(f"  {topic:40s} {n:8d}")
    if result["missing"]:
        print(f"never published (not recorded): {', '.join(result['missing'])}")
    return 0
