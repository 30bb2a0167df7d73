"""A campaign on a real Dask cluster (a `dask scheduler` and two `dask worker` processes on localhost).

Each sample's row must be in the Parquet exactly once although (1) one worker is SIGKILLed while the
campaign runs, (2) the client is SIGKILLed and the same command is run again.  Flights are 1 s
hovers so that 200 of them take seconds; two samples per task so that the kill lands mid-campaign.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = 200
VARY = "mass_kg=±20%,inertia=±30%,com_m=±0.005,latency_s=0.02..0.08,tau_mot_s=0.02..0.05"
START_TIMEOUT_S = 60.0
RUN_TIMEOUT_S = 120.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, (str(ROOT), env.get("PYTHONPATH"))))
    return env


def _start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *args], env=_env(), cwd=ROOT, stdout=log.open("wb"),
                            stderr=subprocess.STDOUT, start_new_session=True)


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(10)


@pytest.fixture
def cluster(tmp_path):
    """(scheduler address, [worker processes]) of a scheduler and two single-thread workers, no nanny."""
    from dask.distributed import Client

    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    scheduler = _start(["-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", str(port),
                        "--no-dashboard"], tmp_path / "scheduler.log")
    workers: list[subprocess.Popen] = []
    try:
        for k in range(2):
            workers.append(_start(["-m", "dask", "worker", address, "--nthreads", "1", "--no-nanny",
                                   "--no-dashboard", "--name", f"w{k}"], tmp_path / f"worker{k}.log"))
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            try:
                with Client(address, timeout="5s") as client:
                    client.wait_for_workers(2, timeout=max(1.0, deadline - time.monotonic()))
                    # Load the compiled kernels on both before the campaign starts its clock.
                    client.run(__import__("omni_campaign.flight", fromlist=["warm_up"]).warm_up)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        yield address, workers
    finally:
        for process in [*workers, scheduler]:
            _stop(process)


def _campaign_command(address: str, out: Path) -> list[str]:
    return ["-m", "omni_bringup.cli", "campaign", "robustness", "hover", "--vary", VARY, "--samples", str(SAMPLES),
            "--duration", "1", "--seed", "7", "--scheduler", address, "--out", str(out), "--batch-size", "2",
            "--no-plots", "--json"]


def _parts(out: Path) -> list[Path]:
    return sorted((out / "parts").glob("*.parquet")) if (out / "parts").is_dir() else []


def _wait_for_parts(out: Path, count: int, process: subprocess.Popen) -> int:
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while len(parts := _parts(out)) < count:
        assert process.poll() is None, f"the campaign ended before {count} parts ({len(parts)} written)"
        assert time.monotonic() < deadline, f"only {len(parts)} parts after {RUN_TIMEOUT_S} s"
        time.sleep(0.01)
    return len(parts)


def _samples(out: Path) -> list[int]:
    return [i for p in _parts(out) for i in pq.read_table(p, columns=["sample"]).column("sample").to_pylist()]


def _workers_seen(out: Path) -> set[str]:
    return {w for p in _parts(out) for w in pq.read_table(p, columns=["worker"]).column("worker").to_pylist()}


def test_a_killed_worker_loses_no_sample_and_duplicates_none(cluster, tmp_path):
    address, workers = cluster
    out = tmp_path / "run"
    client = _start(_campaign_command(address, out), tmp_path / "client.log")
    try:
        written = _wait_for_parts(out, 10, client)
        os.kill(workers[0].pid, signal.SIGKILL)
        assert client.wait(RUN_TIMEOUT_S) == 0, (tmp_path / "client.log").read_text()[-2000:]
    finally:
        _stop(client)
    samples = _samples(out)
    assert written < SAMPLES // 2, f"the worker died after {written} of {SAMPLES // 2} parts: not mid-campaign"
    assert sorted(samples) == list(range(SAMPLES)), f"{len(samples)} rows, {len(set(samples))} distinct"
    assert len(_workers_seen(out)) == 2, "both workers should have flown samples before the kill"


def test_a_killed_client_resumes_flying_only_the_missing_samples(cluster, tmp_path):
    address, _ = cluster
    out = tmp_path / "run"
    log = tmp_path / "client1.log"
    first = _start(_campaign_command(address, out), log)
    try:
        _wait_for_parts(out, 15, first)
        os.kill(first.pid, signal.SIGKILL)
        first.wait(10)
    finally:
        _stop(first)
    before = _samples(out)
    assert 0 < len(before) < SAMPLES, f"{len(before)} samples before the resume: the kill was not mid-campaign"
    assert len(before) == len(set(before)), "a duplicate row before the resume"
    second = subprocess.run([sys.executable, *_campaign_command(address, out)], env=_env(), cwd=ROOT,
                            capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert second.returncode == 0, second.stderr[-2000:]
    import json

    summary = json.loads(second.stdout)
    assert summary["run"]["finished_before"] == len(before)
    assert summary["run"]["flown"] == SAMPLES - len(before)
    samples = _samples(out)
    assert sorted(samples) == list(range(SAMPLES)), f"{len(samples)} rows, {len(set(samples))} distinct"
    assert summary["duplicates"] == 0 and summary["finished"] == SAMPLES
