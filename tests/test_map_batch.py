"""A batch of cases in lockstep (runtime.studies.sim.run_batch) equals each case run alone.

The trends are equal to 1e-9 of each column's scale (the DMC's batched dot products round
differently from the scalar one in the last bit, and an unstable case carries that along its
growth); events, updates and the final weights are the same.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from configs import PAPER_DIR
from configs.load import load_scenario
from runtime.studies import robustness
from runtime.studies.sim import SimResult, run_batch, run_scenario

SCENARIOS = PAPER_DIR.parent / "scenarios"
GRID = robustness.Grid(gain=(0.6, 1.7), tau=(0.7, 1.4), theta=(0, 2))


def _assert_same(batch: SimResult, alone: SimResult, what: str) -> None:
    for col, want in alone.trend.items():
        got = batch.trend[col]
        assert np.array_equal(np.isnan(got), np.isnan(want)), (what, col)
        scale = max(1.0, float(np.nanmax(np.abs(want)))) if np.isfinite(want).any() else 1.0
        assert np.nanmax(np.abs(got - want), initial=0.0) <= 1e-9 * scale, (what, col)
    assert [(e["t_s"], e["kind"], e["signal"]) for e in batch.events] == [
        (e["t_s"], e["kind"], e["signal"]) for e in alone.events
    ], what
    assert [(u["t_s"], u["n"]) for u in batch.updates] == [(u["t_s"], u["n"]) for u in alone.updates], what
    assert batch.final == pytest.approx(alone.final, rel=1e-9), what
    assert batch.qp_solves == alone.qp_solves, what


@pytest.mark.parametrize(
    "path",
    [
        PAPER_DIR / "sim_a.yaml",
        SCENARIOS / "sopdt_noisy.yaml",
        SCENARIOS / "rate_limited.yaml",
        SCENARIOS / "disturbance_in_transient.yaml",
        SCENARIOS / "input_dead_band.yaml",
    ],
    ids=lambda p: Path(p).stem,
)
@pytest.mark.parametrize("adapt", [True, False], ids=["awo", "dmc"])
def test_a_batch_equals_its_cases_run_alone(path: Path, adapt: bool) -> None:
    cfg = load_scenario(path)
    cases = GRID.cases()
    configs = [robustness.case_config(cfg, c) for c in cases]
    batch = run_batch(configs, path.parent, adapt=adapt)
    assert len(batch) == len(cases)
    for case, c, got in zip(cases, configs, batch, strict=True):
        _assert_same(got, run_scenario(c, path.parent, adapt=adapt), f"{path.stem} {case}")


def test_a_rate_limited_loop_solves_its_qp_in_the_batch_too() -> None:
    path = SCENARIOS / "rate_limited.yaml"
    cfg = load_scenario(path)
    configs = [robustness.case_config(cfg, c) for c in GRID.cases()[:2]]
    assert all(r.qp_solves > 0 for r in run_batch(configs, path.parent, adapt=True))


def test_a_batch_of_different_loops_is_refused() -> None:
    cfg = load_scenario(PAPER_DIR / "sim_a.yaml")
    other = cfg.model_copy(update={"duration_s": cfg.duration_s + 10.0})
    with pytest.raises(ValueError, match="only the plant and the seed may differ"):
        run_batch([cfg, other], PAPER_DIR)
