"""Issue 9's goal on every shipped scenario and the paper's five, each run with plain DMC beside.

Wherever plain DMC is stable, no AWO-DMC transient may be more than 5 overshoot points worse than
plain DMC's same transient, nor more than 10 % worse in IAE unless it buys at least 5 points less
overshoot (:func:`runtime.studies.goal.harms`). And the paper's results stay.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from studies import FILES
from studies import study_of as study

from configs import PAPER_DIR
from runtime.studies.goal import harms


def _paper(name: str) -> dict:
    return study(PAPER_DIR / f"{name}.yaml").summary["runs"]


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_no_awo_transient_is_worse_than_plain_dmc(path: Path) -> None:
    found = harms(study(path).summary)
    assert found == [], "; ".join(f"step {h.step} at {h.t_s:g} s: {h.why}" for h in found)


def test_the_goal_can_fail() -> None:
    """The checker itself: a transient 6 points worse, or 11 % more IAE without an overshoot cut."""

    def summary(os_awo: float, iae_awo: float) -> dict:
        step = {"t_s": 0.0, "overshoot_pct": 10.0, "iae": 10.0}
        return {
            "runs": {
                "awo": {"stable": True, "steps": [{**step, "overshoot_pct": os_awo, "iae": iae_awo}]},
                "dmc": {"stable": True, "steps": [step]},
            }
        }

    assert harms(summary(16.1, 10.0)) and harms(summary(10.0, 11.1))
    assert not harms(summary(4.9, 30.0))  # 5.1 points less overshoot bought the IAE
    assert not harms(summary(15.0, 11.0))


def test_paper_results_are_kept() -> None:
    sim_a, sim_c, sim_d, example = _paper("sim_a"), _paper("sim_c"), _paper("sim_d"), _paper("example")
    # sim_a: plain DMC unstable; AWO stabilised within the first transient (an online update).
    assert not sim_a["dmc"]["stable"] and sim_a["awo"]["stable"]
    first = sim_a["awo"]["updates"][0]
    assert first["t_s"] < sim_a["awo"]["steps"][1]["t_s"]
    assert sim_a["awo"]["steps"][1]["overshoot_pct"] < 1.0
    # sim_c: a = k̂/k exactly, b = 1.
    assert sim_c["awo"]["a"] == pytest.approx(2.0 / 1.4, rel=1e-4) and sim_c["awo"]["b"] == 1.0
    # sim_d: n = 10, a ≈ 0.755, overshoot < 1 % after the first transient.
    assert sim_d["awo"]["n"] == 10 and sim_d["awo"]["a"] == pytest.approx(0.755, abs=0.01)
    assert all(s["overshoot_pct"] < 1.0 for s in sim_d["awo"]["steps"][1:])
    # example and sim_a: the first-transient a of the initial-slope ratio, unchanged by the gate.
    assert example["awo"]["updates"][0]["a"] == pytest.approx(0.5603, abs=5e-4)
    assert first["a"] == pytest.approx(0.4389, abs=5e-4)
