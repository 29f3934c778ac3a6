"""Issue 10's scale figures as they stand: the plant simulator's 500-unit start, and the robustness
map's throughput against the goal.

- **Plant start.** ``softdcs plant`` with 500 copies of sim_a's unit, spawned as a real process on
  a free loopback port: spawn to its ``plant_ready`` event (imports included), three times. The
  baseline in the same run is the same process with one unit: what the imports and the server's
  own start cost before any unit.
- **Map throughput.** :func:`runtime.studies.robustness.run_map` on sim_a: the baseline is the
  per-case loop (``batched=False``) over an 8 × 8 grid of gain and τ factors from 0.5 to 2 (64
  cases, two 1500-sample runs each), serially and on every local core; then the batched map over
  the same 64 cases and over the goal's 1000 (a 40 × 25 grid), on every core: case-samples per
  second against 1000 cases × 1500 samples in 5 s (300k/s), and the ratio to the per-case loop.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import yaml

from bench.timing import Goal, Section
from configs import PAPER_DIR
from configs.load import load_scenario
from runtime.cli.procs import ROOT, free_port, spawn
from runtime.studies.robustness import Grid, run_map

UNITS = 500
STARTS = 3
READY_TIMEOUT_S = 120.0
PLANT_GOAL_S = 5.0
MAP_GOAL = 300_000.0  # case-samples per second: 1000 × 1500 in 5 s
# 64 cases: enough chunks (of eight) for every core to be kept busy past the pool's start.
_FACTORS = tuple(round(0.5 * 4.0 ** (i / 7), 4) for i in range(8))
MAP_GRID = Grid(gain=_FACTORS, tau=_FACTORS)
MAP_1000 = Grid(
    gain=tuple(round(0.5 * 4.0 ** (i / 39), 4) for i in range(40)),
    tau=tuple(round(0.5 * 4.0 ** (i / 24), 4) for i in range(25)),
)


def _plant_config(tmp: Path, units: int) -> Path:
    plant = yaml.safe_load((ROOT / "configs" / "live" / "plant_sim_a.yaml").read_text())
    unit = plant["units"][0]
    plant["units"] = [{**unit, "tag": f"FIC{i:04d}"} for i in range(units)]
    path = tmp / f"plant_{units}.yaml"
    path.write_text(yaml.safe_dump(plant, sort_keys=False))
    return path


def _start_s(cfg: Path) -> float:
    """Spawn to plant_ready, seconds."""
    url = f"opc.tcp://127.0.0.1:{free_port()}/plant/"
    t0 = time.monotonic()
    child = spawn("plant", [sys.executable, "-m", "runtime.cli", "plant", str(cfg), "--endpoint", url])
    try:
        child.wait_for("plant_ready", READY_TIMEOUT_S)
        return time.monotonic() - t0
    finally:
        child.stop(10.0)


def run() -> Section:
    sec = Section(f"scale: the plant's {UNITS}-unit start; the robustness map's throughput")
    with tempfile.TemporaryDirectory() as tmp:
        one = _plant_config(Path(tmp), 1)
        many = _plant_config(Path(tmp), UNITS)
        base = [_start_s(one) for _ in range(STARTS)]
        full = [_start_s(many) for _ in range(STARTS)]
    sec.add(f"plant, 1 unit (imports and server): spawn to ready, median {statistics.median(base):.2f} s")
    over = statistics.median(full) - statistics.median(base)
    sec.add(
        f"plant, {UNITS} units: spawn to ready, median {statistics.median(full):.2f} s"
        f" (min {min(full):.2f}, max {max(full):.2f}; {over:.2f} s over one unit)"
    )
    sec.goals.append(
        Goal(f"plant {UNITS} units spawn to ready, median", statistics.median(full), PLANT_GOAL_S, "s")
    )

    cfg = load_scenario(PAPER_DIR / "sim_a.yaml")
    samples = round(cfg.duration_s / cfg.scan_period_s)
    rates = {}
    for label, grid, workers, batched in (
        ("per case, serial", MAP_GRID, 1, False),
        ("per case, every core", MAP_GRID, None, False),
        ("batched, every core", MAP_GRID, None, True),
        ("batched, every core", MAP_1000, None, True),
    ):
        cases = len(grid.cases())
        t0 = time.perf_counter()
        run_map(cfg, PAPER_DIR, grid, workers=workers, batched=batched)
        dt = time.perf_counter() - t0
        rates[label, cases] = cases * samples / dt
        sec.add(
            f"map, {cases} cases × {samples} samples, {label}: {dt:.2f} s,"
            f" {rates[label, cases]:,.0f} case-samples/s"
        )
    per_case = rates["per case, every core", len(MAP_GRID.cases())]
    best = rates["batched, every core", len(MAP_1000.cases())]
    sec.add(
        f"batched / per case on every core: ×{best / per_case:.1f}; 1000 cases take"
        f" {1000 * samples / best:.1f} s (goal 5 s: ×{MAP_GOAL / best:.1f} to go)"
    )
    sec.goals.append(
        Goal("map throughput, case-samples/s (inverse: s per 1M)", 1e6 / best, 1e6 / MAP_GOAL, "s")
    )
    return sec
