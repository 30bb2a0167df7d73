"""Eq. 9's random starts solved elsewhere (``omni design optimize --workers N`` / ``--scheduler``)
give the sequential run's result exactly: the same starts in the same order, the stopping rule
applied to them in that order, the generator put back where the batch overshot, the same hops."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from omni_model import design

REPO = Path(__file__).resolve().parents[2]
OMNI = REPO / ".venv" / "bin" / "omni"


def _in_batches(calls: list):
    def evaluate(space, basis, subsets, starts):
        calls.append(len(starts))
        return [design.local_solution(space, basis, x0, subsets) for x0 in starts]
    return evaluate


@pytest.mark.parametrize("options", [{}, {"starts": 7, "hops": 3}, {"patience": 4, "hops": 2, "seed": 3}],
                         ids=["defaults", "starts-end-inside-a-batch", "patience-and-hops"])
def test_batched_starts_give_the_sequential_result(options):
    sequential = design.optimize_configuration("octahedron", **options)
    calls: list[int] = []
    batched = design.optimize_configuration("octahedron", evaluate=_in_batches(calls), batch=5, **options)
    assert calls and max(calls) <= 5 and sum(calls) >= sequential.runs - options.get("hops", design.DEFAULT_HOPS.get(
        "octahedron", 0))
    assert batched.run_values == sequential.run_values
    assert (batched.r_max, batched.runs, batched.best_run) == (sequential.r_max, sequential.runs, sequential.best_run)
    assert (batched.normals == sequential.normals).all()


@pytest.mark.graph
def test_omni_design_optimize_on_two_dask_workers_equals_the_sequential_run():
    argv = [str(OMNI), "design", "optimize", "--positions", "octahedron", "--json"]
    sequential = json.loads(subprocess.run(argv, capture_output=True, text=True, check=True, timeout=300).stdout)
    on_workers = json.loads(subprocess.run([*argv, "--workers", "2"], capture_output=True, text=True, check=True,
                                           timeout=300).stdout)
    for key in ("r_max", "runs", "best_run", "normals", "singular_values"):
        assert on_workers[key] == sequential[key], key
    assert abs(sequential["r_max"] - 2 ** 0.5) < 1e-6  # Fig. 3a: sqrt(2) for the octahedron
