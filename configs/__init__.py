"""Configuration: pydantic models (:mod:`configs.schema`) loaded from YAML (:mod:`configs.load`).

The scenario files of the paper live in ``configs/paper/``.
"""

from pathlib import Path

PAPER_DIR = Path(__file__).resolve().parent / "paper"
PAPER_SCENARIOS = ("example", "sim_a", "sim_b", "sim_c", "sim_d")
