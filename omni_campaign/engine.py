"""Flying a campaign on Dask distributed: an embedded LocalCluster, or an existing scheduler.

The client (this process) draws the design, leaves out the samples already on disk, submits the
rest in batches (:func:`omni_campaign.flight.fly_batch`, which imports the ROS-free cores only)
and writes each finished batch as its own Parquet part (omni_campaign.store) the moment it
arrives.  Workers never write: a sample's row exists once, written by the one client, so

* a worker killed mid-batch: the scheduler runs the batch again on another worker; its rows reach
  the client once (a batch may be flown twice, it is recorded once);
* the client killed: the parts on disk are finished batches; re-running the same campaign
  (same key) flies only the samples without a row.

Default cluster: one worker process per core, one thread each (the closed loop holds the GIL in
Python between its compiled segments, so threads would not run flights side by side).
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
import uuid
from dataclasses import dataclass, field
from typing import Any, Callable, TextIO

from omni_campaign.space import Campaign
from omni_campaign.store import CampaignStore


@dataclass
class RunReport:
    """What one run of a campaign did."""

    samples: int
    finished_before: int
    flown: int = 0
    batches_failed: int = 0
    errors: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    workers: int = 0

    @property
    def complete(self) -> bool:
        return self.finished_before + self.flown == self.samples

    @property
    def rate_per_s(self) -> float:
        return self.flown / self.wall_s if self.wall_s > 0 else float("nan")


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def local_cluster(workers: int):
    """A LocalCluster of ``workers`` processes with one thread each, no dashboard, quiet logs."""
    from dask.distributed import LocalCluster

    if workers < 1:
        raise ValueError(f"--workers {workers}; allowed: an integer >= 1")
    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                        silence_logs=logging.ERROR)


def connect(scheduler: str | None, workers: int | None):
    """(client, cluster or None): a client of ``scheduler`` (tcp://HOST:PORT) or of a new LocalCluster."""
    from dask.distributed import Client

    if scheduler:
        if "://" not in scheduler:
            raise ValueError(f"--scheduler {scheduler!r}: expected an address like tcp://HOST:8786")
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as error:
            raise ValueError(f"--scheduler {scheduler}: cannot connect ({error})") from None
    cluster = local_cluster(workers or default_workers())
    return Client(cluster), cluster


def batch_size_for(todo: int, workers: int) -> int:
    """Batches of about a quarter of each worker's share, at most 16 samples: the engine's cost per
    batch (about 50 ms: scheduling, the result's round trip, a Parquet part) stays small beside the
    flights (a sixteenth made 48 figure8 flights on one worker 14 % slower than a bare loop), and a
    lost worker or client costs at most 16 flights."""
    return max(1, min(16, math.ceil(todo / max(1, workers * 4))))


class Progress:
    """A one-line progress report (done / total, failures, rate, ETA) rewritten in place."""

    def __init__(self, total: int, done: int, stream: TextIO | None, every_s: float = 0.5) -> None:
        self.total, self.done, self.failed = total, done, 0
        self.start_done = done
        self.stream = stream
        self.every_s = every_s
        self.t0 = time.perf_counter()
        self._last = 0.0

    def update(self, rows: list[dict[str, Any]], force: bool = False) -> None:
        self.done += len(rows)
        self.failed += sum(1 for r in rows if r.get("diverged") or r.get("error"))
        now = time.perf_counter()
        if self.stream is None or not (force or now - self._last >= self.every_s or self.done == self.total):
            return
        self._last = now
        rate = (self.done - self.start_done) / max(now - self.t0, 1e-9)
        left = (self.total - self.done) / rate if rate > 0 else float("inf")
        eta = "--" if not math.isfinite(left) else f"{int(left // 60)}m{int(left % 60):02d}s"
        width = 24
        filled = int(width * self.done / max(self.total, 1))
        self.stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} samples, "
                          f"{self.failed} diverged, {rate:.1f}/s, ETA {eta}   ")
        self.stream.flush()

    def close(self) -> None:
        if self.stream is not None:
            self.stream.write("\n")
            self.stream.flush()


def run_campaign(campaign: Campaign, out_dir: str, *, client=None, scheduler: str | None = None,
                 workers: int | None = None, batch_size: int | None = None, progress: TextIO | None = sys.stderr,
                 on_part: Callable[[int], None] | None = None) -> RunReport:
    """Fly every sample of ``campaign`` without a row in ``out_dir``; see the module docstring.

    ``client``: an existing dask Client (the bench reuses one); else ``scheduler`` or a LocalCluster of
    ``workers`` processes.  ``on_part(parts_written)`` is called after each part (the tests use it).
    """
    from dask.distributed import as_completed

    from omni_campaign.flight import fly_batch

    store = CampaignStore(out_dir, campaign)
    store.open()
    store.clear_temporaries()
    done = store.finished()
    todo = [i for i in range(campaign.samples) if i not in done]
    report = RunReport(campaign.samples, len(done))
    if not todo:
        return report
    design = campaign.design()
    own_client = client is None
    cluster = None
    if own_client:
        client, cluster = connect(scheduler, workers)
    t0 = time.perf_counter()
    bar = Progress(campaign.samples, len(done), progress)
    try:
        n_workers = max(1, len(client.scheduler_info().get("workers", {})))
        report.workers = n_workers
        size = batch_size or batch_size_for(len(todo), n_workers)
        if size < 1:
            raise ValueError(f"--batch-size {size}; allowed: an integer >= 1")
        # The declaration travels with each task (a few hundred bytes): scattered once instead, it would
        # be lost with the last worker holding it, and every batch after that with it.
        data = campaign.to_dict()
        run_id = uuid.uuid4().hex[:8]
        futures = []
        for start in range(0, len(todo), size):
            indices = todo[start:start + size]
            futures.append(client.submit(fly_batch, data, indices, design[indices],
                                         key=f"fly-{campaign.key}-{indices[0]}-{run_id}", pure=False))
        parts = 0
        for future in as_completed(futures):
            try:
                rows = future.result()
            except Exception as error:   # a batch the cluster gave up on (e.g. KilledWorker): re-run flies it
                report.batches_failed += 1
                report.errors.append(f"batch {future.key}: {type(error).__name__}: {error}")
                future.release()
                continue
            future.release()
            store.write(rows)
            parts += 1
            report.flown += len(rows)
            bar.update(rows)
            if on_part is not None:
                on_part(parts)
    finally:
        report.wall_s = time.perf_counter() - t0
        bar.close()
        if own_client:
            client.close()
            if cluster is not None:
                cluster.close()
    return report


def design_evaluator(client) -> Callable:
    """An ``evaluate`` for omni_model.design.optimize_configuration: the random starts of eq. 9
    solved on the client's workers, in the order given (``omni design optimize --workers N`` or
    ``--scheduler``).  The design space, the equality basis and the facet subsets go to every
    worker once."""
    from omni_model.design import local_solution

    shared: dict[int, list] = {}

    def evaluate(design, basis, subsets, starts: list) -> list:
        if id(design) not in shared:
            shared[id(design)] = client.scatter([design, basis, subsets], broadcast=True)
        d, b, s = shared[id(design)]
        n = len(starts)
        futures = client.map(local_solution, [d] * n, [b] * n, starts, [s] * n, pure=False)
        return client.gather(futures)

    return evaluate


def worker_count(client) -> int:
    """Threads the client's cluster offers (one per worker process by default)."""
    return max(1, sum(client.nthreads().values()))
