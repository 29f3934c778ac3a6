"""The identified model correction (runtime/studies/identify.py): the plant, not k̂/a.

The goal (issue "do no harm"): on every shipped scenario and paper case whose plant is a FOPDT,
k and τ within 10 % and θ within ±1 sample noise-free, within 20 % with the shipped noise. Where
the slope ratio is far off (sim_a: 4.56 for a plant gain of 2.8), the identified model is not.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from configs import PAPER_DIR
from configs.load import load_scenario
from configs.schema import ScenarioConfig
from plant_sim.config import FopdtPlant
from runtime.studies.identify import Identified, dead_time_grid, identify
from runtime.studies.sim import run_scenario
from runtime.studies.study import model_k_theta

SCENARIOS = Path(__file__).resolve().parents[1] / "configs" / "scenarios"
FILES = sorted([*PAPER_DIR.glob("*.yaml"), *SCENARIOS.glob("*.yaml")])
# A FOPDT plant behind a static input nonlinearity (the dead-zone scenario) is not a FOPDT.
FOPDT = [
    f
    for f in FILES
    if isinstance(load_scenario(f).plant.model, FopdtPlant)
    and load_scenario(f).plant.input_nonlinearity is None
]


def _quiet(cfg: ScenarioConfig) -> ScenarioConfig:
    plant = cfg.plant.model_copy(update={"measurement_noise_std": 0.0, "actuator_noise_std": 0.0})
    return cfg.model_copy(update={"plant": plant})


@cache
def _identified(path: Path, noise: bool) -> tuple[Identified, FopdtPlant, float]:
    cfg = load_scenario(path)
    cfg = cfg if noise else _quiet(cfg)
    res = run_scenario(cfg, path.parent)
    _, theta = model_k_theta(cfg, path.parent)
    ts = cfg.scan_period_s
    plant = cfg.plant.model
    assert isinstance(plant, FopdtPlant)
    return identify(res.trend, ts, dead_time_grid(theta, ts)), plant, ts


@pytest.mark.parametrize("noise", [False, True], ids=["noise-free", "shipped noise"])
@pytest.mark.parametrize("path", FOPDT, ids=[f.stem for f in FOPDT])
def test_the_identified_model_is_the_plant(path: Path, noise: bool) -> None:
    found, plant, ts = _identified(path, noise)
    if plant.tau_s > 800.0:
        # integrating_slow: τ = 1000 s against 800 s transients: only K/τ can be seen, so no
        # suggestion is made (a gain 40 % off would be worse than none).
        assert not found.ok and "integrating-like" in found.refused
        return
    tol = 0.20 if noise else 0.10
    assert found.ok, found.refused
    assert found.k == pytest.approx(plant.k, rel=tol)
    assert found.tau_s == pytest.approx(plant.tau_s, rel=tol)
    assert abs(found.theta_s - plant.theta_s) <= ts + 1e-9


def test_a_disturbance_inside_a_transient_does_not_bend_the_gain() -> None:
    """sim_a's output steps by 0.2 at 600 s, inside its second transient: that window is left out."""
    found, plant, _ = _identified(PAPER_DIR / "sim_a.yaml", True)
    assert found.transients < 5
    assert found.k == pytest.approx(plant.k, rel=0.02)


def test_no_suggestion_without_excitation() -> None:
    n = 400
    flat = {"pv": np.zeros(n), "mv": np.full(n, 0.3), "sp_target": np.r_[np.zeros(100), np.ones(n - 100)]}
    found = identify(flat, 1.0, 20)
    assert not found.ok and "too little excitation" in found.refused
    nothing = {"pv": np.zeros(n), "mv": np.zeros(n), "sp_target": np.zeros(n)}
    assert identify(nothing, 1.0, 20).refused == "no complete transient recorded"


def test_no_suggestion_when_the_fit_explains_little() -> None:
    rng = np.random.default_rng(3)
    n = 600
    sp = np.r_[np.zeros(100), np.ones(250), np.zeros(n - 350)]
    noise = {"pv": rng.normal(0.0, 1.0, n), "mv": sp.copy(), "sp_target": sp}
    found = identify(noise, 1.0, 20)
    assert not found.ok and "unexplained" in found.refused
