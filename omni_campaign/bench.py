"""`omni bench campaign`: campaign throughput on 1 and 2 local workers, and the engine's overhead.

The same samples are flown three times: a bare loop in this process (``fly_batch`` over all of
them, no Dask, no Parquet), a campaign on a LocalCluster of one worker and one of two workers
(after each worker has loaded the compiled kernels, so start-up is not counted).

* ``scaling_2_workers`` = rate with two workers / rate with one;
* ``overhead_fraction`` = (one-worker campaign time - bare loop time) / bare loop time: what
  scheduling, serialisation and the Parquet parts add per sample;
* ``overhead_cpu_fraction``: the CPU time of the one-worker campaign (worker and client processes:
  scheduler, serialisation, Parquet) beyond the bare loop's CPU time, over the latter -- the same
  question asked of CPU time, which the neighbours' load does not inflate.

Flights are CPU-bound; on a shared machine the neighbours' load enters every figure, so the
load average is reported beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

DEFAULT_SAMPLES = 48
VARY = "mass_kg=±20%,inertia=±30%,com_m=±0.005,efficacy_thrust=0.75..0.95,latency_s=0.03..0.06"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="figure8", help="scenario flown (default figure8)")
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds per flight "
                                                                      "(default: the scenario's)")


def _cpu_s() -> float:
    return time.process_time()


def _campaign_time(campaign, workers: int, out: str) -> dict:
    """Wall time of the campaign on a fresh LocalCluster, and the CPU time it took everywhere."""
    from dask.distributed import Client

    from omni_campaign.engine import local_cluster, run_campaign
    from omni_campaign.flight import warm_up
    from omni_campaign.store import CampaignStore

    with local_cluster(workers) as cluster, Client(cluster) as client:
        client.wait_for_workers(workers)
        client.run(warm_up)
        worker_cpu0 = sum(client.run(_cpu_s).values())
        client_cpu0 = time.process_time()   # the scheduler's threads and the Parquet writes
        report = run_campaign(campaign, out, client=client, progress=None)
        client_cpu = time.process_time() - client_cpu0
        worker_cpu = sum(client.run(_cpu_s).values()) - worker_cpu0
    if not report.complete:
        raise RuntimeError(f"campaign on {workers} worker(s) incomplete: {report.errors[:3]}")
    flight_cpu = sum(CampaignStore(out, campaign).read().column("cpu_s").to_pylist())
    return {"wall_s": report.wall_s, "samples_per_s": report.flown / report.wall_s, "flight_cpu_s": flight_cpu,
            "worker_cpu_s": worker_cpu, "client_cpu_s": client_cpu}


def measure(scenario: str, samples: int, duration_s: float | None) -> dict:
    from omni_campaign.flight import fly_batch, nominal_of, warm_up
    from omni_campaign.space import Campaign, parse_vary

    if samples < 2:
        raise ValueError(f"--count {samples}; allowed: at least 2 samples")
    campaign = Campaign(scenario, parse_vary(VARY, nominal_of(scenario)), samples, "lhs", 0, duration_s=duration_s)
    load_before = os.getloadavg()
    warm_up()
    design = campaign.design()
    t0, cpu0 = time.perf_counter(), time.process_time()
    rows = fly_batch(campaign.to_dict(), list(range(samples)), design)
    bare_s, bare_cpu_s = time.perf_counter() - t0, time.process_time() - cpu0
    with tempfile.TemporaryDirectory(prefix="omni-bench-campaign-") as tmp:
        one = _campaign_time(campaign, 1, os.path.join(tmp, "w1"))
        two = _campaign_time(campaign, 2, os.path.join(tmp, "w2"))
    one_s, two_s = one["wall_s"], two["wall_s"]
    return {
        "scenario": scenario, "samples": samples, "sim_s_per_flight": rows[0]["sim_s"],
        "bare_loop": {"wall_s": bare_s, "samples_per_s": samples / bare_s, "cpu_s": bare_cpu_s},
        "workers_1": one,
        "workers_2": two,
        "scaling_2_workers": one_s / two_s,
        "overhead_fraction": (one_s - bare_s) / bare_s,
        "overhead_per_sample_ms": 1e3 * (one_s - bare_s) / samples,
        # CPU seconds of the campaign beyond the bare loop's, over the latter: the engine's cost whatever the load
        "overhead_cpu_fraction": (one["worker_cpu_s"] + one["client_cpu_s"] - bare_cpu_s) / bare_cpu_s,
        "cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "loadavg_before": list(load_before), "loadavg_after": list(os.getloadavg()),
    }


def run(args: argparse.Namespace) -> int:
    result = measure(args.scenario, args.count or DEFAULT_SAMPLES, args.duration)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{result['samples']} {result['scenario']} flights: bare loop {result['bare_loop']['samples_per_s']:.2f}/s, "
              f"1 worker {result['workers_1']['samples_per_s']:.2f}/s, 2 workers {result['workers_2']['samples_per_s']:.2f}/s; "
              f"scaling_2_workers {result['scaling_2_workers']:.2f}, overhead_fraction {result['overhead_fraction']:.3f} "
              f"(load {result['loadavg_before'][0]:.2f})")
    return 0
