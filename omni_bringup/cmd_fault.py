"""``omni fault rotor N stop|stuck F|efficiency X|no-reverse --at T``: inject a rotor fault into the running plant.

The fault goes to the plant node's service ``inject_fault`` (omni_msgs/srv/InjectFault; the same as
``ros2 service call /omni/plant/inject_fault omni_msgs/srv/InjectFault "{spec: 'rotor:3:stop@5'}"``) as its
spec ``rotor:N:KIND[=VALUE]@T`` (omni_model.faults); the plant adds it to its ``faults`` parameter
(omni_sim.node.PlantNodeParams) and applies it from simulated time T (``--at``, required: the command does not
read the graph's clock).  ``omni fault clear`` removes them all.  A spec the plant refuses (a rotor the vehicle
lacks, a malformed value) prints its reason and exits 1.
"""

from __future__ import annotations

import argparse
import sys

from omni_model.faults import FAULT_KINDS, RotorFault

_VALUE_KINDS = {"stuck": "F_N", "efficiency": "X"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", choices=("rotor", "clear"), help="rotor: add a fault; clear: remove every fault")
    parser.add_argument("rotor", nargs="?", type=int, help="rotor number, 1-based")
    parser.add_argument("kind", nargs="?", choices=FAULT_KINDS, help="the fault")
    parser.add_argument("value", nargs="?", type=float, help="stuck: thrust in N; efficiency: fraction in (0, 1)")
    parser.add_argument("--at", type=float, default=None, metavar="T",
                        help="simulated time the fault starts, s (required with rotor)")
    parser.add_argument("--namespace", default="/omni", help="namespace of the graph (default /omni)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID of the graph")
    parser.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the plant (default 5)")


def fault_from_args(args: argparse.Namespace) -> RotorFault:
    """The RotorFault the arguments describe (ValueError naming a missing or bad one)."""
    if args.rotor is None or args.kind is None:
        raise ValueError("omni fault rotor needs a rotor number and a kind: " + ", ".join(FAULT_KINDS))
    if args.kind in _VALUE_KINDS and args.value is None:
        raise ValueError(f"omni fault rotor {args.rotor} {args.kind} needs a value ({_VALUE_KINDS[args.kind]})")
    if args.kind not in _VALUE_KINDS and args.value is not None:
        raise ValueError(f"omni fault rotor {args.rotor} {args.kind} takes no value")
    if args.at is None:
        raise ValueError("omni fault rotor needs --at T, the simulated time the fault starts (s)")
    return RotorFault(args.rotor, args.kind, 0.0 if args.value is None else args.value, args.at)


def run(args: argparse.Namespace) -> int:
    from omni_msgs.srv import InjectFault

    from omni_bringup.param_client import ParamClient
    from omni_ros import topics

    fault = None if args.what == "clear" else fault_from_args(args)   # checked before any ROS work
    with ParamClient(args.namespace, args.domain_id, args.timeout) as client:
        request = InjectFault.Request(spec="clear" if fault is None else fault.spec_text())
        answer = client.call("plant", topics.INJECT_FAULT_SERVICE, InjectFault, request)
        if not answer.accepted:
            print(f"omni fault: {answer.message}", file=sys.stderr)
            return 1
        print(f"{client.full_name('plant')}: {answer.message}")
    return 0

