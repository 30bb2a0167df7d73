"""``omni fc offboard|arm|disarm|land``: the operator's requests to the flight computer, through the bridge.

Calls the ``mavlink_bridge`` node's std_srvs/Trigger service of that name (``<namespace>/mavlink_bridge/
<action>``) and prints its answer: the COMMAND_ACK result, or why the bridge could not send it (no
flight computer, no fresh offboard commands to stream first, an autopilot it has no mode for).  Exit
0 when the flight computer accepted, 1 when it refused or did not answer, 2 when no bridge is running.

The bridge never asks for OFFBOARD or ARM again by itself after the flight computer left offboard
or disarmed (pilot, RC, failsafe): ``omni fc offboard`` is how control is taken back.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

ACTIONS = ("offboard", "arm", "disarm", "land")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=ACTIONS)
    parser.add_argument("--namespace", default="/omni", help="namespace of the mavlink_bridge node (default /omni)")
    parser.add_argument("--node", default="mavlink_bridge", help="bridge node name (default mavlink_bridge)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID of the graph")
    parser.add_argument("--timeout", type=float, default=20.0,
                        help="seconds to wait for the bridge and its answer (default 20)")


def service_name(namespace: str, node: str, action: str) -> str:
    return f"{namespace.rstrip('/')}/{node}/{action}"


def run(args: argparse.Namespace) -> int:
    if args.domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    import rclpy
    from std_srvs.srv import Trigger

    name = service_name(args.namespace, args.node, args.action)
    rclpy.init()
    node = rclpy.create_node("omni_fc_cli")
    try:
        client = node.create_client(Trigger, name)
        deadline = time.monotonic() + args.timeout
        if not client.wait_for_service(timeout_sec=min(args.timeout, 5.0)):
            print(f"omni fc {args.action}: no service {name} (is the bridge running: `omni launch --link mavlink`, "
                  f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}?)", file=sys.stderr)
            return 2
        future = client.call_async(Trigger.Request())
        while not future.done() and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        if not future.done():
            print(f"omni fc {args.action}: no answer from {name} within {args.timeout:g} s", file=sys.stderr)
            return 1
        answer = future.result()
        print(f"{args.action}: {'accepted' if answer.success else 'FAILED'}: {answer.message}")
        return 0 if answer.success else 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
