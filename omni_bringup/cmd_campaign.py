"""`omni campaign robustness`: a scenario flown over samples of declared uncertainties, on Dask.

    omni campaign robustness figure8 --vary mass_kg=±20%,inertia=±30%,com_m=±0.01,latency_s=0.02..0.08 \\
        --samples 1000 [--sampling lhs|sobol|uniform|normal] [--seed S] [--out DIR] \\
        [--scheduler tcp://HOST:8786 | --workers N] [--fail-rmse-m 0.1] [--json]

Rows go to DIR/parts/*.parquet as batches finish; re-running the same command flies only the
samples without a row (the campaign's key covers scenario, law, profile, vehicle file, duration,
ranges, sampling, seed, sample count and --abort-error-m).  Then DIR/summary.json and the plots cdf.png,
sensitivity.png, failure_boundary.png.  The flights are omni_harness.runner's (ROS-free); see
omni_campaign.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from omni_bringup.cli_args import positive_seconds
from omni_position_ctrl.trajectory import SCENARIOS

LAW_CHOICES = ("cascaded", "geometric")
PROFILE_CHOICES = ("ideal", "paper")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: allowed: an integer >= 1")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text}: allowed: a finite number > 0")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="campaign", metavar="KIND")
    robust = sub.add_parser("robustness", help="fly a scenario over samples of declared uncertainties",
                            description="fly a scenario over samples of declared uncertainties")
    robust.add_argument("scenario", help=f"one of: {', '.join(SCENARIOS)}")
    robust.add_argument("--vary", required=True, metavar="NAME=RANGE,...|FILE.yaml",
                        help="uncertainties: mass_kg=±20%%, inertia=±30%%, com_m=±0.01, efficacy_thrust=0.7..1, "
                             "efficacy_torque, latency_s=0.02..0.08, mocap_noise_m, gyro_noise_rad_s, tau_mot_s, "
                             "f_max_N, wind_N (±X%% of nominal, ±X around it, or LOW..HIGH); or a YAML file")
    robust.add_argument("--samples", type=_positive_int, default=100, help="number of samples (default 100)")
    robust.add_argument("--sampling", default="lhs", help="lhs (default), sobol, uniform or normal")
    robust.add_argument("--seed", type=int, default=0, help="design and noise seed")
    robust.add_argument("--law", default=None, help="cascaded or geometric (default: the scenario's)")
    robust.add_argument("--profile", default=None, help="ideal or paper (default: the scenario's)")
    robust.add_argument("--vehicle", default=None, metavar="FILE.yaml", help="vehicle params file")
    robust.add_argument("--duration", type=positive_seconds, default=None, help="simulated seconds per flight")
    robust.add_argument("--out", default=None, metavar="DIR", help="output directory (default campaign-SCENARIO)")
    robust.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                        help="run on an existing Dask cluster (default: a LocalCluster, one worker per core)")
    robust.add_argument("--workers", type=_positive_int, default=None,
                        help="LocalCluster worker processes (default: one per core)")
    robust.add_argument("--batch-size", type=_positive_int, default=None, help="samples per task (default: auto)")
    robust.add_argument("--fail-rmse-m", type=_positive_float, default=0.1,
                        help="a sample fails above this position RMSE, or if it diverged (default 0.1 m)")
    robust.add_argument("--abort-error-m", type=_positive_float, default=1.0,
                        help="stop a flight whose position error exceeds this and count it diverged (default 1 m; "
                             "omni sim's bound is 10 m)")
    robust.add_argument("--no-plots", action="store_true", help="skip the plots")
    robust.add_argument("--quiet", action="store_true", help="no progress line")
    robust.add_argument("--json", action="store_true", help="print the summary as one JSON object")

    tune = sub.add_parser("tune", help="tune the cascaded gains with optuna over a robustness set",
                          description="tune the cascaded gains with optuna, each trial scored over a robustness set; "
                                      "writes DIR/tuned.yaml (omni sim --params, omni launch --params)")
    tune.add_argument("scenario", help=f"one of: {', '.join(SCENARIOS)}")
    tune.add_argument("--vary", required=True, metavar="NAME=RANGE,...|FILE.yaml",
                      help="the uncertainties of the robustness sets (as for robustness)")
    tune.add_argument("--law", default="cascaded", help="cascaded (Table IV's time constants) or geometric "
                                                        "(seed 003's k_p, k_v, k_R, k_omega; eq. 12/21 prune)")
    tune.add_argument("--objective", default="rmse",
                      help="rmse, or a Pareto front of the robust RMSE against rmse+energy / rmse+saturation")
    tune.add_argument("--trials", type=_positive_int, default=40, help="optuna trials (default 40; resumes)")
    tune.add_argument("--robust-samples", type=_positive_int, default=16,
                      help="samples each trial is scored over (default 16; its score: the mean of the worst quarter)")
    tune.add_argument("--held-out", type=_positive_int, default=32,
                      help="samples of the held-out set comparing Table IV with the result (default 32)")
    tune.add_argument("--seed", type=int, default=0, help="sampler and robustness-set seed (held-out: seed + 1)")
    tune.add_argument("--profile", default=None, help="ideal or paper (default: the scenario's)")
    tune.add_argument("--duration", type=positive_seconds, default=None, help="simulated seconds per flight")
    tune.add_argument("--out", default=None, metavar="DIR", help="output directory (default tune-SCENARIO)")
    tune.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786", help="an existing Dask cluster")
    tune.add_argument("--workers", type=_positive_int, default=None, help="LocalCluster workers (default: cores)")
    tune.add_argument("--abort-error-m", type=_positive_float, default=1.0,
                      help="a flight beyond this error stops and scores this (default 1 m)")
    tune.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def _choice(value: str | None, valid: tuple[str, ...], what: str) -> str | None:
    if value is not None and value not in valid:
        raise ValueError(f"unknown {what} {value!r}; valid: {', '.join(valid)}")
    return value


def campaign_from_args(args: argparse.Namespace):
    """The Campaign the arguments declare (every value checked before any flight)."""
    from omni_campaign.flight import nominal_of
    from omni_campaign.space import SAMPLINGS, Campaign, parse_vary
    from omni_model import params_file

    if args.scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {args.scenario!r}; valid: {', '.join(SCENARIOS)}")
    law = _choice(args.law, LAW_CHOICES, "law")
    profile = _choice(args.profile, PROFILE_CHOICES, "profile")
    _choice(args.sampling, SAMPLINGS, "--sampling")
    if args.scheduler and args.workers:
        raise ValueError("--scheduler and --workers: the cluster decides its workers; give one of them")
    nominal = nominal_of(args.scenario, law, profile, args.vehicle)
    uncertainties = parse_vary(args.vary, nominal)
    import hashlib

    from omni_position_ctrl.trajectory import make_scenario

    vehicle_path = params_file(args.vehicle or make_scenario(args.scenario).vehicle_file)
    digest = hashlib.sha256(Path(vehicle_path).read_bytes()).hexdigest()[:16]
    return Campaign(args.scenario, uncertainties, args.samples, args.sampling, args.seed, law, profile,
                    args.vehicle, args.duration, digest, args.abort_error_m)


def run_tune(args: argparse.Namespace) -> int:
    from omni_campaign.engine import connect
    from omni_campaign.flight import nominal_of
    from omni_campaign.space import parse_vary
    from omni_campaign.store import write_json
    from omni_campaign.tune import tune

    if args.scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {args.scenario!r}; valid: {', '.join(SCENARIOS)}")
    profile = _choice(args.profile, PROFILE_CHOICES, "profile")
    if args.scheduler and args.workers:
        raise ValueError("--scheduler and --workers: the cluster decides its workers; give one of them")
    from omni_campaign.tune import OBJECTIVES, SPACES

    law = _choice(args.law, tuple(SPACES), "law")
    objective = _choice(args.objective, OBJECTIVES, "objective")
    uncertainties = parse_vary(args.vary, nominal_of(args.scenario, law, profile))
    out = Path(args.out or f"tune-{args.scenario}")
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a directory")
    client, cluster = connect(args.scheduler, args.workers)
    try:
        summary = tune(args.scenario, uncertainties, out, client, trials=args.trials,
                       robust_samples=args.robust_samples, held_out_samples=args.held_out, seed=args.seed,
                       profile=profile, duration_s=args.duration, abort_position_error_m=args.abort_error_m,
                       progress=lambda line: print(line, file=sys.stderr, flush=True), law=law,
                       objective=objective)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    write_json(out / "summary.json", summary)
    if args.json:
        print(json.dumps(summary, default=float))
    else:
        held = summary["held_out"]
        baseline = "Table IV" if law == "cascaded" else "the vehicle's geometric gains"
        print(f"held-out robust RMSE ({held['samples']} samples): {baseline} {held['table_iv_score_m']:.4g} m, "
              f"tuned {held['tuned_score_m']:.4g} m; gains in {summary['params_file']}")
    return 0


def run(args: argparse.Namespace) -> int:
    kind = getattr(args, "campaign", None)
    if kind == "tune":
        return run_tune(args)
    if kind != "robustness":
        print("omni campaign: choose one of: robustness, tune", file=sys.stderr)
        return 2
    from omni_bringup.cli_args import check_output_file

    campaign = campaign_from_args(args)
    out = Path(args.out or f"campaign-{args.scenario}")
    check_output_file(str(out / "summary.json") if out.is_dir() else str(out), "--out")
    from omni_campaign.engine import run_campaign
    from omni_campaign.store import CampaignStore, write_json
    from omni_campaign.summary import columns_of, plot, summarize

    report = run_campaign(campaign, str(out), scheduler=args.scheduler, workers=args.workers,
                          batch_size=args.batch_size, progress=None if args.quiet else sys.stderr)
    table = CampaignStore(out, campaign).read()
    columns = columns_of(table)
    summary = summarize(columns, campaign.columns, campaign.samples, args.fail_rmse_m)
    summary.update(campaign=campaign.key, scenario=campaign.scenario, sampling=campaign.sampling,
                   seed=campaign.seed, vary={u.name: [u.low, u.high] for u in campaign.uncertainties},
                   run={"finished_before": report.finished_before, "flown": report.flown, "workers": report.workers,
                        "wall_s": report.wall_s, "samples_per_s": report.rate_per_s,
                        "batches_failed": report.batches_failed})
    if not args.no_plots:
        summary["plots"] = plot(columns, campaign.columns, summary, args.fail_rmse_m, out)
    write_json(out / "summary.json", summary)
    for error in report.errors[:5]:
        print(f"omni campaign: {error}", file=sys.stderr)
    unflown = [e for e in columns.get("error", []) if e]
    if unflown:
        print(f"omni campaign: {len(unflown)} samples could not be flown (counted failed); first: {unflown[0]}",
              file=sys.stderr)
    if args.json:
        print(json.dumps(summary, default=float))
    else:
        f = summary["failure"]
        q = summary["metrics"].get("rmse_position_m", {})
        print(f"{summary['finished']}/{campaign.samples} samples in {out} (campaign {campaign.key}); "
              f"failure rate {f['rate']:.4f} (95 % CI {f['wilson_95'][0]:.4f}..{f['wilson_95'][1]:.4f}); "
              f"rmse_position_m p50 {q.get('p50', float('nan')):.4g} p95 {q.get('p95', float('nan')):.4g}")
    if not summary["complete"]:
        print(f"omni campaign: {campaign.samples - summary['finished']} samples not flown "
              f"(re-run the same command to fly them)", file=sys.stderr)
        return 1
    return 0
