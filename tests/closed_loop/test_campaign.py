"""omni_campaign cores without a cluster: declarations, designs, the flight's mapping, the store, the summary."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from omni_campaign import space
from omni_campaign.flight import fly_batch, nominal_of, sample_config
from omni_campaign.space import Campaign, parse_vary
from omni_campaign.store import CampaignStore
from omni_campaign.summary import summarize, wilson_interval
from omni_harness.runner import SimConfig, VehicleTruth, run

ROOT = Path(__file__).resolve().parents[2]
NOMINAL = nominal_of("hover")     # profile paper, the octorotor
SHORT_S = 0.5


def _campaign(samples: int = 8, sampling: str = "lhs", seed: int = 3, vary: str = "mass_kg=±20%,com_m=±0.01",
              **kwargs) -> Campaign:
    return Campaign("hover", parse_vary(vary, NOMINAL), samples, sampling, seed, duration_s=SHORT_S, **kwargs)


# -- declarations -------------------------------------------------------------------------------------------


def test_percent_range_is_relative_to_the_scenarios_nominal_value():
    (mass,) = parse_vary("mass_kg=±20%", NOMINAL)
    assert mass.low == pytest.approx(0.8 * NOMINAL.mass_kg) and mass.high == pytest.approx(1.2 * NOMINAL.mass_kg)
    (latency,) = parse_vary("latency_s=+-0.01", NOMINAL)
    assert (latency.low, latency.high) == pytest.approx((NOMINAL.latency_s - 0.01, NOMINAL.latency_s + 0.01))
    (efficacy,) = parse_vary("efficacy_thrust=0.7..1", NOMINAL)
    assert (efficacy.low, efficacy.high) == (0.7, 1.0)


@pytest.mark.parametrize("text, words", [
    ("mass_kg=±200%", "allowed range"),            # a negative mass
    ("latency_s=0.001..0.05", "allowed range"),    # below the mocap delay
    ("efficacy_thrust=1..0.7", "below"),
    ("com_m=±5%", "nominal com_m is 0"),
    ("masss_kg=±20%", "unknown parameter"),
    ("mass_kg", "expected NAME=RANGE"),
    ("mass_kg=heavy", "expected ±X%"),
])
def test_a_bad_declaration_is_refused_naming_it(text, words):
    with pytest.raises(ValueError, match=words) as error:
        parse_vary(text, NOMINAL)
    assert text.partition("=")[0] in str(error.value)


def test_sensor_uncertainties_need_a_profile_with_sensors():
    ideal = dataclasses.replace(NOMINAL, perfect_state=True)
    with pytest.raises(ValueError, match="perfect state"):
        parse_vary("mocap_noise_m=0..0.001", ideal)


def test_yaml_declaration_equals_the_command_line_one(tmp_path):
    path = tmp_path / "vary.yaml"
    path.write_text("mass_kg: ±20%\ncom_m: [-0.01, 0.01]\n", encoding="utf-8")
    from_file = parse_vary(str(path), NOMINAL)
    inline = parse_vary("mass_kg=±20%,com_m=-0.01..0.01", NOMINAL)
    assert [(u.name, u.low, u.high) for u in from_file] == [(u.name, u.low, u.high) for u in inline]


# -- designs ------------------------------------------------------------------------------------------------


def test_latin_hypercube_puts_one_sample_in_every_stratum_of_every_parameter():
    n = 16
    design = _campaign(samples=n, sampling="lhs").design()
    lows = np.array([u.low for u in _campaign().uncertainties for _ in u.columns()])
    highs = np.array([u.high for u in _campaign().uncertainties for _ in u.columns()])
    strata = np.floor((design - lows) / (highs - lows) * n).astype(int)
    for column in strata.T:
        assert sorted(column) == list(range(n))


@pytest.mark.parametrize("sampling", space.SAMPLINGS)
def test_every_sampling_stays_inside_the_ranges_and_is_fixed_by_its_seed(sampling):
    campaign = _campaign(samples=64, sampling=sampling)
    design = campaign.design()
    lows = np.array([u.low for u in campaign.uncertainties for _ in u.columns()])
    highs = np.array([u.high for u in campaign.uncertainties for _ in u.columns()])
    assert design.shape == (64, len(campaign.columns))
    assert np.all(design >= lows) and np.all(design <= highs)
    assert np.array_equal(design, _campaign(samples=64, sampling=sampling).design())
    assert not np.array_equal(design, _campaign(samples=64, sampling=sampling, seed=4).design())


def test_normal_sampling_concentrates_on_the_middle_of_the_range():
    design = _campaign(samples=2000, sampling="normal", vary="efficacy_thrust=0.6..1").design()[:, 0]
    uniform = _campaign(samples=2000, sampling="uniform", vary="efficacy_thrust=0.6..1").design()[:, 0]
    # +-2 sigma over the range: about 68 % within the middle half-width (+-1 sigma), against 50 % if uniform.
    middle = np.mean(np.abs(design - 0.8) < 0.1)
    assert 0.62 < middle < 0.74 and abs(np.mean(np.abs(uniform - 0.8) < 0.1) - 0.5) < 0.05


def test_the_key_changes_with_what_is_flown_and_not_with_how_a_range_is_written():
    assert _campaign().key == _campaign().key
    assert _campaign().key != _campaign(samples=9).key
    assert _campaign().key != _campaign(seed=4).key
    assert _campaign().key != _campaign(vary="mass_kg=±21%,com_m=±0.01").key
    low, high = 0.8 * NOMINAL.mass_kg, 1.2 * NOMINAL.mass_kg
    assert _campaign(vary=f"mass_kg={low!r}..{high!r},com_m=±0.01").key == _campaign().key


# -- the flight ---------------------------------------------------------------------------------------------


def test_drawn_values_reach_the_plant_and_not_the_controllers():
    campaign = _campaign(vary="mass_kg=±20%,latency_s=0.02..0.08,efficacy_thrust=0.7..1,f_max_N=±10%")
    values = {"mass_kg": 1.0, "latency_s": 0.06, "efficacy_thrust": 0.75, "f_max_N": 6.0}
    config = sample_config(campaign, 5, values, NOMINAL)
    assert config.truth.mass_scale == pytest.approx(1.0 / NOMINAL.mass_kg)
    assert config.truth.latency_error_s == pytest.approx(0.06 - NOMINAL.latency_s)
    assert config.plant_overrides["thrust_efficacy"] == 0.75
    assert config.vehicle_overrides == {"rotor.f_max_N": 6.0}
    assert config.seed == campaign.flight_seed(5) != campaign.flight_seed(6)


def test_centre_of_mass_offset_makes_a_torque_the_nominal_vehicle_does_not_have():
    from omni_model import load_vehicle, params_file

    vehicle = load_vehicle(params_file("vehicle.yaml"))
    offset = np.array([0.01, 0.0, 0.0])
    shifted = VehicleTruth(com_offset_m=tuple(offset)).apply(vehicle)
    thrusts = np.full(vehicle.rotor_count, vehicle.hover_thrust_N / vehicle.rotor_count)
    force = vehicle.wrench_map[:3] @ thrusts
    torque_change = shifted.wrench_map[3:] @ thrusts - vehicle.wrench_map[3:] @ thrusts
    assert np.allclose(torque_change, np.cross(-offset, force), atol=1e-12)


def test_an_uncertain_vehicle_tracks_worse_than_the_nominal_one():
    nominal = run(SimConfig(scenario="hover", duration_s=1.0)).metrics["rmse_position_m"]
    worse = run(SimConfig(scenario="hover", duration_s=1.0, truth=VehicleTruth(mass_scale=1.2),
                          plant_overrides={"thrust_efficacy": 0.75})).metrics["rmse_position_m"]
    assert worse > 5 * nominal


def test_a_batch_returns_one_row_per_sample_with_its_values_and_metrics():
    campaign = _campaign(samples=3)
    design = campaign.design()
    rows = fly_batch(campaign.to_dict(), [0, 2], design[[0, 2]])
    assert [r["sample"] for r in rows] == [0, 2]
    assert rows[1]["mass_kg"] == pytest.approx(design[2, 0])
    for row in rows:
        assert row["error"] == "" and not row["diverged"] and row["sim_s"] == pytest.approx(SHORT_S)
        assert 0.0 < row["rmse_position_m"] < 0.5 and row["energy_J"] > 0.0


def test_a_flight_that_cannot_be_flown_is_a_failed_row_not_a_lost_sample():
    campaign = _campaign(samples=1, vary="tau_mot_s=0.02..0.05")
    (row,) = fly_batch(campaign.to_dict(), [0], np.array([[0.2]]))   # beyond tau_int / 2: the plant refuses
    assert row["sample"] == 0 and row["diverged"] and "tau_mot" in row["error"]


# -- the store ----------------------------------------------------------------------------------------------


def test_parts_are_read_back_by_campaign_key_and_a_half_written_one_is_not_a_result(tmp_path):
    campaign = _campaign(samples=4)
    store = CampaignStore(tmp_path, campaign)
    store.open()
    store.write([{"sample": 0, "campaign": campaign.key, "rmse_position_m": 0.1},
                 {"sample": 1, "campaign": campaign.key, "rmse_position_m": 0.2}])
    other = CampaignStore(tmp_path, _campaign(samples=5))
    other.write([{"sample": 2, "campaign": other.key, "rmse_position_m": 0.3}])
    (tmp_path / "parts" / f".{campaign.key}-000000003-1-dead.parquet.tmp").write_bytes(b"PAR1 half")
    assert store.finished() == {0, 1}
    assert other.finished() == {2}
    assert store.clear_temporaries() == 1
    assert store.read().column("sample").to_pylist() == [0, 1]


# -- the summary --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("failures, n", [(0, 100), (3, 100), (50, 100), (100, 100), (1, 7)])
def test_wilson_interval_contains_the_rate_and_narrows_with_samples(failures, n):
    low, high = wilson_interval(failures, n)
    assert 0.0 <= low <= failures / n <= high <= 1.0
    big_low, big_high = wilson_interval(failures * 10, n * 10)
    assert big_high - big_low < high - low
    if failures == 0:
        assert 0.0 < high < 0.05     # 0 of 100 is not certainty


def test_summary_finds_the_parameter_that_decides_failure():
    rng = np.random.default_rng(0)
    n = 200
    decisive, idle = rng.uniform(0, 1, n), rng.uniform(0, 1, n)
    rmse = 0.01 + 0.2 * decisive ** 4 + 0.002 * rng.random(n)
    columns = {"sample": np.arange(n), "decisive": decisive, "idle": idle, "rmse_position_m": rmse,
               "rmse_attitude_rad": rmse, "diverged": np.zeros(n, bool), "error": np.array([""] * n)}
    summary = summarize(columns, ("idle", "decisive"), n, fail_rmse_position_m=0.1)
    expected = int(np.sum(rmse > 0.1))
    assert summary["failure"]["failed"] == expected and summary["complete"]
    assert summary["most_influential"][0] == "decisive"
    assert summary["sensitivity"]["decisive"]["rho_failure"] > 0.5 > abs(summary["sensitivity"]["idle"]["rho_failure"])
    assert summary["metrics"]["rmse_position_m"]["p50"] == pytest.approx(np.median(rmse))


# -- the command line ---------------------------------------------------------------------------------------


def _omni(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "omni_bringup.cli", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})


def test_a_bad_range_on_the_command_line_costs_one_line_and_exit_2(tmp_path):
    result = _omni("campaign", "robustness", "hover", "--vary", "mass_kg=±200%", "--out", str(tmp_path / "c"))
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "mass_kg" in result.stderr and "allowed range" in result.stderr
    assert not (tmp_path / "c").exists()


def test_the_command_writes_rows_summary_and_plots_and_a_rerun_flies_nothing(tmp_path):
    out = tmp_path / "c"
    args = ("campaign", "robustness", "hover", "--vary", "mass_kg=±20%,inertia=±30%,efficacy_thrust=0.7..1",
            "--samples", "12", "--duration", "0.5", "--workers", "1", "--out", str(out), "--json", "--quiet")
    first = _omni(*args)
    assert first.returncode == 0, first.stderr
    summary = json.loads(first.stdout)
    assert summary["finished"] == 12 and summary["run"]["flown"] == 12 and summary["duplicates"] == 0
    assert {Path(p).name for p in summary["plots"]} == {"cdf.png", "sensitivity.png", "failure_boundary.png"}
    assert json.loads((out / "summary.json").read_text())["campaign"] == summary["campaign"]
    again = json.loads(_omni(*args).stdout)
    assert again["run"]["flown"] == 0 and again["run"]["finished_before"] == 12


def test_a_flight_that_loses_its_trajectory_is_stopped_at_the_abort_bound_and_counted_diverged():
    vary = "efficacy_thrust=0.3..0.4"      # far too little thrust: the vehicle sinks
    kept = _campaign(samples=1, vary=vary, abort_position_error_m=100.0)
    stopped = _campaign(samples=1, vary=vary, abort_position_error_m=0.05)
    (long_row,) = fly_batch(kept.to_dict(), [0], np.array([[0.35]]))
    (short_row,) = fly_batch(stopped.to_dict(), [0], np.array([[0.35]]))
    assert not long_row["diverged"] and long_row["max_position_error_m"] > 0.05
    assert short_row["diverged"] and short_row["diverged_at_s"] < SHORT_S
