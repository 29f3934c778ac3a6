"""Scenarios beyond the paper: the do-no-harm guard keeps AWO-DMC from ending worse than plain DMC."""

from __future__ import annotations

from pathlib import Path

import pytest
from studies import study_of

from runtime.studies.study import Study

SCENARIOS = Path(__file__).resolve().parents[1] / "configs" / "scenarios"
NAMES = sorted(p.stem for p in SCENARIOS.glob("*.yaml"))


def study(name: str) -> Study:
    return study_of(SCENARIOS / f"{name}.yaml")


def test_there_are_own_scenarios() -> None:
    """Structural mismatch of every kind the issue names, dead time off both ways, gain errors, noise
    and a disturbance inside a transient are all covered; each file says why it is there."""
    assert {
        "structural_sopdt", "structural_fast", "sopdt_gain_up", "sopdt_gain_down", "lag_behind_deadtime",
        "deadtime_behind_lag", "inverse_response", "integrating_slow", "input_dead_band", "sopdt_noisy",
        "disturbance_in_transient", "dead_time_over", "dead_time_under", "gain_over",
    } <= set(NAMES)  # fmt: skip
    for name in NAMES:
        assert (SCENARIOS / f"{name}.yaml").read_text().startswith("#"), name


LIMIT_PCT = 5.0  # the accepted overshoot (AwoConfig.overshoot_limit)


@pytest.mark.parametrize("name", NAMES)
def test_awo_never_ends_worse_than_plain_dmc(name: str) -> None:
    """The last step of AWO-DMC is no worse than plain DMC's, judged as the guard judges.

    Overshoot acceptance first: a loop brought inside the accepted overshoot from outside it is
    better unless its IAE more than doubled; otherwise neither overshoot nor IAE may grow.
    """
    runs = study(name).summary["runs"]
    awo, dmc = runs["awo"]["steps"][-1], runs["dmc"]["steps"][-1]
    assert runs["awo"]["stable"]
    assert awo["overshoot_pct"] <= max(dmc["overshoot_pct"] + 1.0, LIMIT_PCT)
    if dmc["overshoot_pct"] > LIMIT_PCT >= awo["overshoot_pct"]:
        assert awo["iae"] <= 2.0 * dmc["iae"]
    else:
        assert awo["iae"] <= dmc["iae"] * 1.05 + 0.05


@pytest.mark.parametrize(
    "name", ["structural_sopdt", "sopdt_gain_down", "sopdt_noisy", "lag_behind_deadtime"]
)
def test_structural_mismatch_is_declined_before_it_harms(name: str) -> None:
    """A higher-order (or lag-dominant) plant behind a FOPDT model misleads the slope ratio: it
    asks for more gain while the loop overshoots. The update is declined before it is applied —
    never made and rolled back — so every transient is plain DMC's."""
    runs = study(name).summary["runs"]
    awo, dmc = runs["awo"], runs["dmc"]
    assert (awo["final_state"], awo["updates"]) == ("declined", [])
    assert "raise the loop gain while the loop overshoots" in awo["final_reason"]
    assert (awo["a"], awo["b"], awo["n"]) == (1.0, 1.0, 0)
    for x, y in zip(awo["steps"], dmc["steps"], strict=True):
        assert x["overshoot_pct"] == pytest.approx(y["overshoot_pct"], abs=1e-9)


def test_dead_time_over_estimated_is_shifted() -> None:
    """The plant leads by 12 s: n = 12 and the loop is stable where plain DMC is not."""
    runs = study("dead_time_over").summary["runs"]
    assert runs["awo"]["n"] == 12
    assert runs["dmc"]["stable"] is False
    assert runs["awo"]["slope_ratio_model"]["theta_s"] == pytest.approx(8.0)
    assert runs["awo"]["suggested_model"]["theta_s"] == pytest.approx(8.0)


def test_dead_time_under_estimated_is_reported_not_shifted() -> None:
    """The plant lags by 12 s: no shift can help; the model correction (+12 s) is suggested instead."""
    run = study("dead_time_under").summary["runs"]["awo"]
    assert run["n"] == 0
    assert run["dead_time_hint_samples"] == 12
    assert run["slope_ratio_model"]["theta_s"] == pytest.approx(20.0)
    assert run["suggested_model"]["theta_s"] == pytest.approx(20.0)
    assert "dead time too short" in run["final_reason"]


def test_over_estimated_gain_speeds_the_loop_up() -> None:
    """A 2x over-estimated gain: a rises above 1 and the loop's IAE falls."""
    runs = study("gain_over").summary["runs"]
    assert runs["awo"]["a"] > 1.4
    assert runs["awo"]["iae_total"] < 0.8 * runs["dmc"]["iae_total"]


def test_rate_limited_loop_still_adapts() -> None:
    """Rate limits shape every first move; only position saturation freezes adaptation, so a changes
    and the 21 % overshoot of plain DMC goes (at some IAE: the faster plant biases the slope ratio)."""
    runs = study("rate_limited").summary["runs"]
    assert runs["awo"]["a"] < 0.95
    assert runs["dmc"]["steps"][-1]["overshoot_pct"] > 15.0
    assert runs["awo"]["steps"][-1]["overshoot_pct"] < 1.0
