"""The paper's five scenarios give the results ALGORITHM.md §5 expects (simulated time, real blocks)."""

from __future__ import annotations

from pathlib import Path

import pytest
from studies import study_of

from configs import PAPER_DIR
from configs.load import load_scenario
from configs.schema import ScenarioConfig
from runtime.studies.study import Study, run_study


def scenario(name: str) -> ScenarioConfig:
    return load_scenario(PAPER_DIR / f"{name}.yaml")


def study(name: str) -> Study:
    return study_of(PAPER_DIR / f"{name}.yaml")


def test_sim_c_gain_weight_is_the_gain_ratio() -> None:
    """sim_c: a = k̂/k = 2/1.4 to 1e-3 and b stays 1."""
    awo = study("sim_c").summary["runs"]["awo"]
    assert awo["a"] == pytest.approx(2.0 / 1.4, abs=1e-3)
    assert awo["b"] == 1.0
    assert awo["n"] == 0


def test_sim_d_shift_and_weight() -> None:
    """sim_d: n = 10 (θ̂ − θ = 10 s at Ts = 1 s) and a between 0.73 and 0.78."""
    awo = study("sim_d").summary["runs"]["awo"]
    assert awo["n"] == 10
    assert 0.73 <= awo["a"] <= 0.78


def test_sim_d_overshoot_after_the_first_transient() -> None:
    """sim_d: once compensated, every later step overshoots by less than 1 %."""
    steps = study("sim_d").summary["runs"]["awo"]["steps"]
    assert len(steps) == len(scenario("sim_d").setpoints)  # one per scheduled setpoint change
    assert all(s["overshoot_pct"] < 1.0 for s in steps[1:])


def test_sim_a_plain_dmc_unstable_awo_stable() -> None:
    """sim_a with noise and the disturbance: plain DMC unstable, AWO-DMC stable."""
    runs = study("sim_a").summary["runs"]
    assert runs["dmc"]["stable"] is False
    assert runs["awo"]["stable"] is True


def test_sim_a_without_noise() -> None:
    """sim_a without noise or disturbance: the same verdicts."""
    cfg = scenario("sim_a")
    quiet = cfg.model_copy(
        update={
            "plant": cfg.plant.model_copy(
                update={"measurement_noise_std": 0.0, "actuator_noise_std": 0.0, "disturbances": []}
            )
        }
    )
    runs = run_study(quiet, PAPER_DIR, compare=True).summary["runs"]
    assert runs["dmc"]["stable"] is False
    assert runs["awo"]["stable"] is True
    assert runs["awo"]["a"] == pytest.approx(0.431, abs=0.02)  # the initial-slope ratio


@pytest.mark.parametrize("seed", [2, 3, 4])
def test_sim_a_stable_for_other_noise_seeds(seed: int) -> None:
    """sim_a: AWO-DMC is stable whatever the noise realisation."""
    runs = run_study(scenario("sim_a"), PAPER_DIR, compare=False, seed=seed).summary["runs"]
    assert runs["awo"]["stable"] is True


def test_sim_b_awo_does_no_harm() -> None:
    """sim_b: plain DMC overshoots little; AWO changes nothing and ends exactly as plain DMC."""
    runs = study("sim_b").summary["runs"]
    assert runs["awo"]["a"] == 1.0
    assert runs["awo"]["iae_total"] == pytest.approx(runs["dmc"]["iae_total"], rel=1e-9)


@pytest.mark.parametrize("name", ["example", "sim_a", "sim_c", "sim_d"])
def test_awo_improves_the_mismatched_loops(name: str) -> None:
    """Where the model is off, AWO-DMC's total IAE is lower than plain DMC's on the same plant and noise."""
    runs = study(name).summary["runs"]
    assert runs["awo"]["iae_total"] < runs["dmc"]["iae_total"]


def test_slope_ratio_model_points_at_the_plant_where_only_the_gain_or_the_dead_time_is_wrong() -> None:
    """ALGORITHM.md §4's estimate: sim_c's gain k̂/a is the plant's 1.4, sim_d's dead time the plant's 30 s."""
    assert study("sim_c").summary["runs"]["awo"]["slope_ratio_model"]["k"] == pytest.approx(1.4, abs=1e-3)
    assert study("sim_d").summary["runs"]["awo"]["slope_ratio_model"]["theta_s"] == pytest.approx(30.0)


def test_paper_configs_are_all_present() -> None:
    """The five scenario files exist and name themselves."""
    for name in ("example", "sim_a", "sim_b", "sim_c", "sim_d"):
        assert scenario(name).scenario == name
    assert Path(PAPER_DIR).is_dir()
