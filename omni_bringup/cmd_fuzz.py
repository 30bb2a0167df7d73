"""``omni fuzz params|inputs|faults|all``: attack the live graph and report what broke (omni_bringup.fuzz).

Exit code 0 when nothing broke (no node crash, no non-finite rotor command, no refused value
applied, no invalid value accepted), 1 otherwise, 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mode", choices=("params", "inputs", "faults", "all"),
                        help="params: every declared parameter of every node; inputs: injection phases on every "
                             "input topic; faults: SIGSTOP / SIGKILL of each node; all: the three")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="wall-time cap of each mode's loop, s (default: run every case)")
    parser.add_argument("--short", action="store_true",
                        help="the test suite's size: 120 parameter updates, 10 input phases, one SIGSTOP, one SIGKILL")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampling (--short) (default 0)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID for the graph (default: a free one)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    from omni_bringup import fuzz

    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration {args.duration!r}: allowed range (0, inf) s")
    report = fuzz.run(args.mode, duration_s=args.duration, short=args.short, output=sys.stderr,
                      domain_id=args.domain_id, seed=args.seed)
    out = report.as_dict()
    if args.json:
        print(json.dumps(out, indent=2, default=str))
    else:
        for key in ("modes", "parameter_updates", "parameters_fuzzed", "refused_values_applied",
                    "invalid_values_accepted", "input_phases", "node_crashes", "nonfinite_rotor_commands",
                    "rotor_commands", "max_position_error_m", "params_max_position_error_m", "safe_hold_latency_s"):
            print(f"{key}: {out[key]}")
        for crash in out["crashes"]:
            print(f"crash: {crash['node']} ({crash['exit_code']}): " + " | ".join(crash["first_lines"]))
        for note in out["notes"]:
            print(f"note: {note}")
    broken = report.node_crashes or report.nonfinite_rotor_commands or report.refused_values_applied \
        or report.invalid_values_accepted
    return 1 if broken else 0
