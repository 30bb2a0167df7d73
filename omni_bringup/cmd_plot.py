"""``omni plot BAG [--out report.png]``: Fig. 15-17 style report of a recorded flight, prints RMSE."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 bag directory (or its .mcap file)")
    parser.add_argument("--out", default=None, help="figure to write (PNG/PDF/SVG; default: BAG/../report.png)")
    parser.add_argument("--json", action="store_true", help="print the metrics as one JSON object")


def run(args: argparse.Namespace) -> int:
    from omni_bringup.report import report

    from omni_bringup.bag import check_readable
    from omni_bringup.cli_args import check_output_file

    bag = check_readable(args.bag)
    out = Path(check_output_file(args.out, "--out")) if args.out else (bag.parent / "report.png")
    metrics = report(bag, out)
    if args.json:
        print(json.dumps(metrics))
        return 0
    if "rmse_position_m" in metrics:
        print(f"RMSE position {metrics['rmse_position_m']:.4f} m (max {metrics['max_position_error_m']:.4f}), "
              f"attitude {metrics['rmse_attitude_rad']:.4f} rad (max {metrics['max_attitude_error_rad']:.4f}) "
              f"over {metrics['evaluated_span_s']:.1f} s, {metrics['state_source']} vs reference/setpoint")
    else:
        print("no RMSE: the bag lacks a state topic (sim/ground_truth or state/odometry) or reference/setpoint")
    if "rotor_reversals" in metrics:
        print(f"rotor reversals {metrics['rotor_reversals']}, saturated {100 * metrics['saturated_fraction']:.1f} % of ticks")
    for name, t in sorted(metrics["topics"].items()):
        print(f"  {name:36s} {t['count']:7d} msgs  {t['rate_hz']:8.1f} Hz")
    print(f"figure: {out}")
    return 0
