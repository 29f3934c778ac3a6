"""One cached study per scenario file for the whole test session (several test files read them)."""

from __future__ import annotations

from functools import cache
from pathlib import Path

from configs import PAPER_DIR
from configs.load import load_scenario
from runtime.studies.study import Study, run_study

SCENARIOS = Path(__file__).resolve().parents[1] / "configs" / "scenarios"
FILES = sorted([*PAPER_DIR.glob("*.yaml"), *SCENARIOS.glob("*.yaml")])


@cache
def study_of(path: Path) -> Study:
    """AWO-DMC and plain DMC on the scenario at ``path``, run once per session."""
    return run_study(load_scenario(path), path.parent, compare=True)
