"""`omni sim <scenario>`: fly a scenario in the ROS-free cores and print its metrics.

    omni sim figure8 [--law cascaded|geometric] [--rotor-compensation on|off] [--vehicle FILE]
                     [--params FILE...] [-p NODE.PARAM=VALUE] [--profile ideal|paper] [--json]
                     [--plot out.png] [--seed S]

``--params`` and ``-p`` take the graph's params files and overrides (omni launch's); the
values the ROS-free loop flies with are mapped onto its cores by omni_harness.node_params.
The loop is omni_harness.runner: the same controller, rate-loop and allocator classes the nodes
run.  Geometric gains that violate seed 003's conditions eq. 12 / eq. 21 are reported as
warnings naming the inequality; a divergent run reports when and why (exit status 1).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from omni_bringup.cli_args import output_file, positive_seconds
from omni_position_ctrl.trajectory import SCENARIOS

LAW_CHOICES = ("cascaded", "geometric")
PROFILE_CHOICES = ("ideal", "paper")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help=f"one of: {', '.join(SCENARIOS)}")
    parser.add_argument("--law", default=None, help="cascaded (seed 000, default for the octorotor) or geometric "
                                                    "(seed 003, default for lee-circle)")
    parser.add_argument("--rotor-compensation", default="on", help="geometric law: on (alpha dF/dt, alpha dM/dt) "
                                                                   "or off (seed 003's conventional law)")
    parser.add_argument("--profile", default=None, help="ideal or paper (default: the scenario's; paper for "
                                                        "the octorotor scenarios, ideal for lee-circle)")
    parser.add_argument("--seed", type=int, default=0, help="noise and random-attitude seed")
    parser.add_argument("--duration", type=positive_seconds, default=None,
                        help="simulated seconds (default: the scenario's)")
    parser.add_argument("--vehicle", default=None, metavar="FILE.yaml",
                        help="vehicle params file (params/vehicle.yaml layout; default: the scenario's vehicle)")
    parser.add_argument("--params", nargs="+", metavar="FILE", default=None,
                        help="params files of the graph (params/control.yaml layout), later files winning: the "
                             "values omni sim flies with (the controllers', the allocator's, the plant's) are taken")
    parser.add_argument("-p", "--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="override one node parameter, as in omni launch: -p position_controller.tau_pos_s=0.4")
    parser.add_argument("--count", type=int, default=None, help="hover-attitudes: number of attitudes (default 100)")
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC",
                        help="a rotor fault in the plant, e.g. rotor:3:stop@5, rotor:2:stuck=1.5@4, "
                             "rotor:1:efficiency=0.6@3, rotor:4:no-reverse@2 (repeatable); rotor:all:stop@5 flies "
                             "once per rotor and prints the sweep against the fault-free flight")
    parser.add_argument("--fault-detection", default=None, metavar="MODE",
                        help="onboard detection and reallocation: esc (ESC telemetry and torque residual), "
                             "residual (residual only) or off (default: esc with --fault, else off)")
    parser.add_argument("--fault-attitude", default="margin", metavar="MODE",
                        help="after a detection: margin (turn to the attitude of most torque margin of the rotors "
                             "left, omni_model.fault_attitude; default) or keep (fly the scenario's attitude)")
    parser.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    parser.add_argument("--plot", type=output_file, default=None, metavar="OUT.png",
                        help="write Fig. 15-17 style plots of the run")


def _choice(value: str | None, valid: tuple[str, ...], what: str) -> str | None:
    if value is not None and value not in valid:
        raise ValueError(f"unknown {what} {value!r}; valid: {', '.join(valid)}")
    return value


def node_parameters(files: list[str], sets: list[str], profile: str) -> dict:
    """{node: {name: value}} of ``--params`` files then ``-p`` items, each checked against what the
    runner flies with (omni_harness.node_params): a -p the runner would not use is refused.

    As in omni launch, the profile's values (omni_bringup.graph.profile_overrides: the plant's
    efficacies, its sensors) win over the files', and ``-p`` wins over the profile.
    """
    from omni_bringup.cli_args import parse_value
    from omni_bringup.graph import profile_overrides
    from omni_harness import node_params

    values = node_params.params_file_values(files) if files else {}
    for node, owned in profile_overrides(profile).items():
        for name in owned:
            values.get(node, {}).pop(name, None)
    node_params.runner_values(values, strict=False, where="--params:")  # types and ranges, named
    for item in sets:
        key, sep, text = item.partition("=")
        node, dot, name = key.partition(".")
        if not sep or not dot or not name:
            raise ValueError(f"-p {item!r}: expected NODE.PARAM=VALUE, e.g. position_controller.tau_pos_s=0.4")
        value = parse_value(text)
        node_params.runner_values({node: {name: value}}, strict=True, where="-p")
        values.setdefault(node, {})[name] = value
    return values


def run(args: argparse.Namespace) -> int:
    from omni_harness.runner import SimConfig, run as run_sim

    if args.scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {args.scenario!r}; valid: {', '.join(SCENARIOS)}")
    law = _choice(args.law, LAW_CHOICES, "law")
    profile = _choice(args.profile, PROFILE_CHOICES, "profile")
    compensation = _choice(args.rotor_compensation, ("on", "off"), "--rotor-compensation value")
    options = {}
    if args.count is not None:
        if args.scenario != "hover-attitudes":
            raise ValueError("--count applies to hover-attitudes only")
        if args.count < 1:
            raise ValueError(f"--count {args.count}: at least one attitude")
        options["count"] = args.count
    from omni_model.faults import parse_fault
    from omni_harness.runner import FAULT_ATTITUDE, FAULT_DETECTION

    sweep = [text for text in args.fault if text.strip().startswith("rotor:all:")]
    if len(sweep) > 1:
        raise ValueError(f"--fault {sweep[1]!r}: one rotor:all fault at a time")
    faults = tuple(parse_fault(text) for text in args.fault if text not in sweep)
    detection = _choice(args.fault_detection, FAULT_DETECTION, "--fault-detection mode") \
        or ("esc" if faults or sweep else "off")
    fault_attitude = _choice(args.fault_attitude, FAULT_ATTITUDE, "--fault-attitude mode")
    config = SimConfig(scenario=args.scenario, law=law, rotor_compensation=compensation == "on", profile=profile,
                       seed=args.seed, duration_s=args.duration, trajectory_options=options,
                       vehicle_file=args.vehicle, faults=faults, fault_detection=detection,
                       fault_attitude=fault_attitude)
    if args.params or args.set:
        from omni_harness.runner import resolve

        chosen = resolve(config)[2].name
        config = dataclasses.replace(config, node_parameters=node_parameters(args.params or [], args.set, chosen))
    if sweep:
        return _fault_sweep(config, sweep[0], args.json)
    result = run_sim(config)
    for warning in result.warnings:
        print(f"omni sim: warning: {warning}", file=sys.stderr)
    metrics = result.metrics
    if args.plot:
        from omni_bringup.sim_plot import plot_run

        plot_run(result, args.plot)
        metrics["plot"] = args.plot
    if args.json:
        print(json.dumps(metrics, default=float))
    else:
        for key, value in metrics.items():
            print(f"{key}: {value:.6g}" if isinstance(value, float) else f"{key}: {value}")
    if metrics.get("diverged"):
        print(f"omni sim: run diverged at t = {metrics['diverged_at_s']:.3f} s: {metrics['divergence_reason']}",
              file=sys.stderr)
        return 1
    return 0


# The bound a stop is judged by (issue 15): RMSE after the fault at most this many times the fault-free flight's
# over the same time.
SWEEP_RMSE_FACTOR = 3.0


def _fault_sweep(config, spec: str, as_json: bool) -> int:
    """``--fault rotor:all:KIND@T``: the flight once without the fault and once per rotor with it; per rotor the
    detection, the RMSE after the fault against ``SWEEP_RMSE_FACTOR`` x the fault-free RMSE over the same time,
    the largest error after it.  Exit status 1 if a flight diverged or broke the bound."""
    import math

    import numpy as np

    from omni_harness.runner import resolve, run as run_sim
    from omni_model.faults import parse_fault

    rotors = resolve(config)[3].rotor_count
    faults = [parse_fault(spec.replace("rotor:all:", f"rotor:{i}:", 1)) for i in range(1, rotors + 1)]
    start = faults[0].start_s
    nominal = run_sim(dataclasses.replace(config, faults=config.faults))

    def rmse_after(result) -> float:
        t, err = result.record["t"], np.linalg.norm(result.record["p"] - result.record["p_ref"], axis=1)
        after = err[t >= start]
        return float(np.sqrt(np.mean(after ** 2))) if after.size else math.nan

    base = rmse_after(nominal)
    rows = []
    for fault in faults:
        m = run_sim(dataclasses.replace(config, faults=config.faults + (fault,))).metrics
        after = m.get("rmse_position_after_fault_m", math.nan)
        rows.append({"fault": fault.spec_text(), "rotor": fault.rotor, "detected_rotor": m.get("fault_detected_rotor"),
                     "detected_kind": m.get("fault_detected_kind"), "fault_detected_s": m.get("fault_detected_s"),
                     "rmse_position_after_fault_m": after,
                     "max_position_error_after_fault_m": m.get("max_position_error_after_fault_m"),
                     "diverged": bool(m.get("diverged")),
                     "within_bound": bool(not m.get("diverged") and after <= SWEEP_RMSE_FACTOR * base)})
    summary = {"scenario": config.scenario, "sweep": spec, "fault_detection": config.fault_detection,
               "rmse_position_after_fault_nominal_m": base, "bound_m": SWEEP_RMSE_FACTOR * base,
               "rotors_within_bound": sum(r["within_bound"] for r in rows), "rotors": rows}
    if as_json:
        print(json.dumps(summary, default=float))
    else:
        print(f"{config.scenario}, {spec}: fault-free RMSE after {start:g} s {base * 1e3:.2f} mm, bound "
              f"{SWEEP_RMSE_FACTOR:g}x = {SWEEP_RMSE_FACTOR * base * 1e3:.2f} mm")
        print("rotor  detected          after (s)  RMSE after (mm)  max after (mm)")
        for r in rows:
            seen = f"{r['detected_rotor']} {r['detected_kind']}" if r["detected_rotor"] else "-"
            when = f"{r['fault_detected_s']:.3f}" if r["fault_detected_s"] is not None else "-"
            flag = "diverged" if r["diverged"] else ("" if r["within_bound"] else "over the bound")
            print(f"{r['rotor']:5d}  {seen:16s}  {when:>9s}  {r['rmse_position_after_fault_m'] * 1e3:15.2f}  "
                  f"{(r['max_position_error_after_fault_m'] or math.nan) * 1e3:14.1f}  {flag}")
        print(f"{summary['rotors_within_bound']} of {rotors} rotors within the bound")
    return 0 if summary["rotors_within_bound"] == rotors else 1
