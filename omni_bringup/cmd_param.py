"""``omni param list|get|set|dump NODE [NAME] [VALUE]``: a running node's parameters, over the standard services.

NODE is a node name under ``--namespace`` (default /omni) or an absolute name.  ``set`` parses
VALUE as YAML (``0.5``, ``true``, ``[0, 0, 1]``) and converts it to the declared type; a refused
value prints the node's reason (value and allowed range) and exits 1 -- the node keeps its old
value.  ``dump`` prints a ``--params-file`` document.  An unknown node or parameter lists the
valid ones.
"""

from __future__ import annotations

import argparse
import sys

import yaml

from omni_bringup.cli_args import parse_value

ACTIONS = ("list", "get", "set", "dump")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=ACTIONS)
    parser.add_argument("node", help="node name (relative to --namespace) or absolute")
    parser.add_argument("name", nargs="?", help="parameter name (get, set)")
    parser.add_argument("value", nargs="?", help="new value, YAML (set)")
    parser.add_argument("--namespace", default="/omni", help="namespace of relative node names (default /omni)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID of the graph")
    parser.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the node (default 5)")


def _nest(flat: dict) -> dict:
    out: dict = {}
    for key, value in flat.items():
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out


def run(args: argparse.Namespace) -> int:
    from omni_bringup.param_client import ParamClient

    if args.action in ("get", "set") and not args.name:
        raise ValueError(f"omni param {args.action} needs a parameter NAME")
    if args.action == "set" and args.value is None:
        raise ValueError("omni param set needs a VALUE")
    with ParamClient(args.namespace, args.domain_id, args.timeout) as client:
        if args.action == "list":
            names = client.list(args.node)
            for name, d in zip(names, client.describe(args.node, names)):
                extra = f"  ({d.additional_constraints})" if d.additional_constraints else ""
                print(f"{name}: {d.description}{extra}" if d.description else name)
        elif args.action == "get":
            value = client.get(args.node, [args.name])[args.name]
            print(f"{args.name} = {value!r}")
        elif args.action == "set":
            value = parse_value(args.value)
            ok, reason = client.set(args.node, args.name, value)
            if not ok:
                print(f"refused: {args.name} = {value!r}: {reason or 'no reason given'}", file=sys.stderr)
                return 1
            print(f"set {client.full_name(args.node)} {args.name} = {value!r}")
        else:
            names = client.list(args.node)
            values = client.get(args.node, names)
            values.pop("start_type_description_service", None)
            doc = {f"/**/{client.full_name(args.node).rsplit('/', 1)[-1]}": {"ros__parameters": _nest(values)}}
            print(yaml.safe_dump(doc, sort_keys=False), end="")
    return 0
