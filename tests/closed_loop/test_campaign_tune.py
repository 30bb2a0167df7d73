"""omni campaign tune: stability pruning, the written params file, the study's resumption."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from omni_campaign.tune import SPACE, gains_of, robust_score
from omni_model.params import ParameterError
from omni_harness.gains_file import gains_from_params, write_gains

ROOT = Path(__file__).resolve().parents[2]
TABLE_IV = {"tau_pos_s": 0.325, "tau_pos_i_s": 1.33, "zeta_pos": 1.0, "tau_att_s": 0.39, "tau_att_i_s": 1.5,
            "tau_omega_s": 0.044}


def test_table_iv_is_inside_the_search_space_and_passes_the_stability_checks():
    for name, (low, high, _) in SPACE.items():
        assert low <= TABLE_IV[name] <= high, name
    gains_of(TABLE_IV)


@pytest.mark.parametrize("change, words", [
    ({"tau_pos_s": 0.1, "zeta_pos": 3.0}, "k_pos,d"),                # 2 zeta/tau + 1/tau_i above 50 1/s
    ({"tau_att_s": 0.2, "tau_omega_s": 0.09}, "slower than the angular-velocity loop"),  # 11.3 > 11.1 1/s
])
def test_gains_that_break_a_stability_condition_are_refused(change, words):
    with pytest.raises(ParameterError, match=words):
        gains_of({**TABLE_IV, **change})


def _row(rmse: float, diverged: bool = False) -> dict:
    return {"diverged": diverged, "error": "", "rmse_position_m": rmse}


def test_a_diverged_sample_scores_the_penalty():
    assert robust_score([_row(0.01), _row(0.2, diverged=True)], 1.0) == pytest.approx(1.0)


def test_the_score_is_the_worst_quarter_so_one_lost_sample_outweighs_many_good_ones():
    steady = [_row(0.05)] * 8
    gambler = [_row(0.01)] * 7 + [_row(0.3)]       # the better mean: 0.046 m against 0.05 m
    assert np.mean([r["rmse_position_m"] for r in gambler]) < 0.05
    assert robust_score(steady, 1.0) == pytest.approx(0.05)
    assert robust_score(gambler, 1.0) == pytest.approx((0.3 + 0.01) / 2)   # worst 2 of 8
    assert robust_score(gambler, 1.0) > robust_score(steady, 1.0)


def test_written_gains_read_back_equal(tmp_path):
    gains = gains_of({**TABLE_IV, "tau_pos_s": 0.3, "tau_omega_s": 0.05})
    path = tmp_path / "tuned.yaml"
    write_gains(path, gains, "a header\nof two lines")
    assert gains_from_params(path) == gains
    text = path.read_text()
    assert text.startswith("# a header\n# of two lines\n") and "/**/rate_loop:" in text


def test_the_shipped_control_file_gives_table_iv():
    gains = gains_from_params(ROOT / "params" / "control.yaml")
    assert gains == gains_of(TABLE_IV)


def test_tune_writes_a_params_file_that_omni_sim_flies_and_resumes_its_study(tmp_path):
    out = tmp_path / "tune"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    args = [sys.executable, "-m", "omni_bringup.cli", "campaign", "tune", "hover", "--vary",
            "mass_kg=±10%,latency_s=0.03..0.05", "--trials", "3", "--robust-samples", "2", "--held-out", "2",
            "--duration", "0.5", "--workers", "1", "--out", str(out), "--json"]
    first = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert first.returncode == 0, first.stderr[-2000:]
    summary = json.loads(first.stdout)
    assert summary["trials"] == 3 and set(summary["best_params"]) == set(SPACE)
    assert summary["held_out"]["table_iv_score_m"] > 0 and summary["held_out"]["tuned_score_m"] > 0
    flown = subprocess.run([sys.executable, "-m", "omni_bringup.cli", "sim", "hover", "--duration", "0.5",
                            "--params", summary["params_file"], "--json"], cwd=ROOT, env=env, capture_output=True,
                           text=True, timeout=120)
    assert flown.returncode == 0 and not json.loads(flown.stdout)["diverged"], flown.stderr
    more = subprocess.run([*args[:args.index("--trials") + 1], "4", *args[args.index("--trials") + 2:]], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=120)
    assert more.returncode == 0, more.stderr[-2000:]
    assert json.loads(more.stdout)["trials"] == 4      # one more trial, the first three kept


def test_geometric_gains_breaking_eq_21_are_pruned_and_a_geometric_file_flies(tmp_path):
    """Seed 003's law on the octorotor: the vehicle file's gains (k_omega 0.1 N m s) break eq. 21
    (k_omega > c2 + 1/4 for this inertia), so that trial is pruned with the inequality named."""
    from omni_campaign.tune import geometric_base, geometric_gains_of
    from omni_model.params import ParameterError

    base, vehicle = geometric_base("hover", None)
    with pytest.raises(ParameterError, match="eq. 21"):
        geometric_gains_of({"k_omega": base.k_omega}, base, vehicle)
    # Gains that meet both conditions give a params file both geometric nodes read back.
    met = geometric_gains_of({"k_omega": 0.6, "k_R": 5.0}, base, vehicle)
    path = tmp_path / "geometric.yaml"
    write_gains(path, met)
    text = path.read_text()
    assert text.count("    geometric:") == 2 and "/**/position_controller:" in text and "/**/rate_loop:" in text
    from omni_harness import node_params

    chosen = node_params.runner_values(node_params.params_file_values([str(path)]), True, "")
    assert chosen["geometric_gains"]["k_omega"] == 0.6 and chosen["geometric_gains"]["k_R"] == 5.0


def test_tune_with_two_objectives_writes_the_front_and_its_least_rmse_trial(tmp_path):
    out = tmp_path / "tune"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    args = [sys.executable, "-m", "omni_bringup.cli", "campaign", "tune", "hover", "--vary", "mass_kg=±10%",
            "--trials", "4", "--robust-samples", "2", "--held-out", "2", "--duration", "0.5", "--workers", "1",
            "--objective", "rmse+energy", "--out", str(out), "--json"]
    done = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout)
    front = summary["pareto"]
    assert summary["objective"] == "rmse+energy" and front
    # A front: sorted by RMSE, the energy never rises along it (else a member would be dominated).
    assert all(a["robust_rmse_m"] <= b["robust_rmse_m"] and a["energy_J"] >= b["energy_J"]
               for a, b in zip(front, front[1:]))
    assert summary["best_params"] == front[0]["params"]
    assert summary["robust_set"]["best_score_m"] == front[0]["robust_rmse_m"]
