"""The identified model correction (runtime/studies/identify.py): the plant, not k̂/a.

The goal (issue "do no harm"): on every shipped scenario and paper case whose plant is a FOPDT,
k and τ within 10 % and θ within ±1 sample noise-free, within 20 % with the shipped noise. Where
the slope ratio is far off (sim_a: 4.56 for a plant gain of 2.8), the identified model is not.
A SOPDT plant gets a SOPDT, with k, τ₁ and τ₂ to the same tolerances; a FOPDT plant keeps its FOPDT.
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import yaml
from pydantic import TypeAdapter
from scipy.signal import cont2discrete

from configs import PAPER_DIR
from configs.load import load_scenario
from configs.schema import FopdtModel, ProcessModel, ScenarioConfig, SopdtModel
from plant_sim.config import FopdtPlant, SopdtPlant
from runtime.studies.identify import Identified, dead_time_grid, identify, model_line, sopdt_zoh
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
SOPDT = [f for f in FILES if isinstance(load_scenario(f).plant.model, SopdtPlant)]


def test_every_shipped_sopdt_plant_is_covered() -> None:
    """The SOPDT goal is checked on these; a new SOPDT scenario joins them (and must pass)."""
    assert {f.stem for f in SOPDT} >= {
        "sim_b",
        "structural_sopdt",
        "structural_fast",
        "sopdt_gain_up",
        "sopdt_gain_down",
        "sopdt_noisy",
    }


def _quiet(cfg: ScenarioConfig) -> ScenarioConfig:
    plant = cfg.plant.model_copy(update={"measurement_noise_std": 0.0, "actuator_noise_std": 0.0})
    return cfg.model_copy(update={"plant": plant})


@cache
def _identified(path: Path, noise: bool) -> tuple[Identified, FopdtPlant | SopdtPlant, float]:
    cfg = load_scenario(path)
    if noise and cfg.plant.measurement_noise_std == 0.0 and cfg.plant.actuator_noise_std == 0.0:
        return _identified(path, False)  # the same run
    cfg = cfg if noise else _quiet(cfg)
    res = run_scenario(cfg, path.parent)
    _, theta = model_k_theta(cfg, path.parent)
    ts = cfg.scan_period_s
    plant = cfg.plant.model
    assert isinstance(plant, FopdtPlant | SopdtPlant)
    return identify(res.trend, ts, dead_time_grid(theta, ts)), plant, ts


@pytest.mark.parametrize("noise", [False, True], ids=["noise-free", "shipped noise"])
@pytest.mark.parametrize("path", FOPDT, ids=[f.stem for f in FOPDT])
def test_the_identified_model_is_the_plant(path: Path, noise: bool) -> None:
    found, plant, ts = _identified(path, noise)
    # A SOPDT would have to explain clearly more than this FOPDT: it never does on a FOPDT plant.
    assert found.model_type == "fopdt" and math.isnan(found.tau2_s), found.method
    if plant.tau_s > 800.0:
        # integrating_slow: τ = 1000 s against 800 s transients: only K/τ can be seen, so no
        # suggestion is made (a gain 40 % off would be worse than none).
        assert not found.ok and "integrating-like" in found.refused
        return
    tol = 0.20 if noise else 0.10
    assert found.ok, found.refused
    assert found.method.startswith("FOPDT")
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


@pytest.mark.parametrize("noise", [False, True], ids=["noise-free", "shipped noise"])
@pytest.mark.parametrize("path", SOPDT, ids=[f.stem for f in SOPDT])
def test_a_sopdt_plant_gets_a_sopdt(path: Path, noise: bool) -> None:
    """k, τ₁ and τ₂ within 10 % and θ within ±1 sample noise-free, within 20 % with the shipped
    noise (only sopdt_noisy has any); τ₂ omitted in the config is τ₁.

    Under noise the split of two equal lags is weakly determined (the fit is symmetric in them):
    at sopdt_noisy's noise on other seeds τ₁ comes out up to 28 % long and τ₂ 18 % short, while k,
    θ and τ₁ + τ₂ stay within 8 %, exact and 6 %. The shipped seed gives 25.05 / 25.05."""
    found, plant, ts = _identified(path, noise)
    assert isinstance(plant, SopdtPlant)
    tau1, tau2 = sorted(plant.to_model().time_constants_s, reverse=True)
    tol = 0.20 if noise else 0.10
    assert found.ok, found.refused
    assert found.model_type == "sopdt", found.method
    assert found.method.startswith("SOPDT") and "FOPDT NRMSE" in found.method
    assert found.k == pytest.approx(plant.k, rel=tol)
    assert found.tau_s == pytest.approx(tau1, rel=tol)
    assert found.tau2_s == pytest.approx(tau2, rel=tol)
    assert found.tau2_s <= found.tau_s
    assert abs(found.theta_s - plant.theta_s) <= ts + 1e-9
    if not noise:
        # Noise-free, the SOPDT is the plant: what it leaves is the refinement's tolerance.
        assert found.nrmse < 1e-4


def test_a_noisy_fopdt_plant_whose_sopdt_is_tried_keeps_its_fopdt() -> None:
    """Actuator noise the output's second differences do not see (it is low-passed by the plant)
    leaves the FOPDT well above the measured noise, so the SOPDT is fitted, and rejected: its
    extra freedom buys no more than noise would give it."""
    path = SCENARIOS / "gain_over.yaml"
    cfg = load_scenario(path)
    plant = cfg.plant.model_copy(update={"measurement_noise_std": 0.0, "actuator_noise_std": 0.05})
    cfg = cfg.model_copy(update={"plant": plant})
    res = run_scenario(cfg, path.parent)
    _, theta = model_k_theta(cfg, path.parent)
    found = identify(res.trend, cfg.scan_period_s, dead_time_grid(theta, cfg.scan_period_s))
    assert found.ok and found.model_type == "fopdt"
    assert "a SOPDT explains little more" in found.method
    assert found.k == pytest.approx(1.5, rel=0.1) and found.tau_s == pytest.approx(40.0, rel=0.1)


def test_the_summary_and_the_model_line_name_the_model() -> None:
    """as_dict carries the type and τ₂; model_line is a config's model, for either type."""
    sopdt, _, _ = _identified(SCENARIOS / "structural_fast.yaml", False)
    fopdt, _, _ = _identified(PAPER_DIR / "sim_c.yaml", False)
    adapter: TypeAdapter[object] = TypeAdapter(ProcessModel)
    d = sopdt.as_dict()
    assert set(d) == {"method", "type", "k", "tau_s", "tau2_s", "theta_s", "fit", "transients", "refused"}
    assert d["type"] == "sopdt" and d["tau2_s"] == sopdt.tau2_s
    line = model_line(d)
    assert line.startswith("model: {type: sopdt, k: ") and ", tau2_s: " in line
    model = adapter.validate_python(yaml.safe_load(line)["model"])
    assert isinstance(model, SopdtModel)
    assert (model.k, model.tau_s, model.tau2_s, model.theta_s) == pytest.approx(
        (sopdt.k, sopdt.tau_s, sopdt.tau2_s, sopdt.theta_s), rel=1e-3
    )
    d = fopdt.as_dict()
    assert d["type"] == "fopdt" and isinstance(d["tau2_s"], float) and math.isnan(d["tau2_s"])
    assert model_line(d) == "model: {type: fopdt, k: 1.4, tau_s: 60, theta_s: 10}"
    assert isinstance(adapter.validate_python(yaml.safe_load(model_line(d))["model"]), FopdtModel)


@pytest.mark.parametrize(
    ("tau1", "tau2"),
    [(15.0, 8.0), (25.0, 25.0), (25.0, 25.0 * (1 - 1e-7)), (25.0, 25.0 * (1 - 1e-4)), (40.0, 0.3)],
)
def test_the_discretisation_is_the_exact_zoh(tau1: float, tau2: float) -> None:
    """Equal and nearly equal lags too, where the closed form's quotient loses its digits."""
    b, a = sopdt_zoh(1.0, tau1, tau2)
    num, den, _ = cont2discrete(([1.0], [tau1 * tau2, tau1 + tau2, 1.0]), 1.0, method="zoh")
    np.testing.assert_allclose(a, den, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b, np.ravel(num)[-3:], rtol=0, atol=1e-10)


def test_an_inverse_response_is_refused_not_fitted_with_a_wrong_gain() -> None:
    """inverse_response (a right-half-plane zero): a SOPDT would fit its shape with k = 2.08 where
    the plant's gain is 1.2; the PV first moving against the setpoint in transients that start at
    rest says no FOPDT or SOPDT describes it, and nothing is suggested."""
    path = SCENARIOS / "inverse_response.yaml"
    cfg = load_scenario(path)
    res = run_scenario(cfg, path.parent)
    _, theta = model_k_theta(cfg, path.parent)
    found = identify(res.trend, cfg.scan_period_s, dead_time_grid(theta, cfg.scan_period_s))
    assert not found.ok and found.refused.startswith("inverse response")
