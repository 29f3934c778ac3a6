"""``softdcs sim CONFIG`` and ``softdcs paper``: scenarios in simulated time (:mod:`runtime.studies`).

- ``softdcs sim CONFIG [--compare] [--out DIR] [--seed N]``: one scenario, its trend and summary.
- ``softdcs paper [--out DIR]``: the paper's five scenarios, with plain DMC beside, one table.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from configs import PAPER_DIR, PAPER_SCENARIOS
from configs.load import load_scenario
from configs.schema import FopdtModel, ScenarioConfig
from plant_sim.config import FopdtPlant
from runtime.studies import report
from runtime.studies.study import run_study, short_table, write_study


def add_sim_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="scenario YAML file")
    p.add_argument("--compare", action="store_true", help="also run plain DMC on the same plant and noise")
    p.add_argument("--out", help="output directory (default out/<scenario>)")
    p.add_argument("--seed", type=int, help="noise seed (default: the scenario's)")


def add_paper_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="out/paper", help="output directory (default out/paper)")


def _slope_note(cfg: ScenarioConfig) -> str:
    m, p = cfg.loop.model, cfg.plant.model
    if isinstance(m, FopdtModel) and isinstance(p, FopdtPlant):
        ts = cfg.scan_period_s
        r = m.k * (1 - math.exp(-ts / m.tau_s)) / (p.k * (1 - math.exp(-ts / p.tau_s)))
        return f"initial-slope ratio {r:.3f}"
    return ""


def cmd_sim(args: argparse.Namespace) -> int:
    path = Path(args.config)
    cfg = load_scenario(path)
    study = run_study(cfg, path.resolve().parent, compare=args.compare, seed=args.seed)
    out = Path(args.out) if args.out else Path("out") / cfg.scenario
    write_study(study, out, f"{cfg.scenario}: {cfg.description}")
    print(short_table(study))
    print(f"wrote {out / 'trend.png'}, {out / 'trend.csv'}, {out / 'summary.json'}")
    return 0


def paper_rows(out: Path) -> list[dict[str, Any]]:
    """Run the five paper scenarios with compare, write their files; the table rows."""
    rows = []
    for name in PAPER_SCENARIOS:
        path = PAPER_DIR / f"{name}.yaml"
        cfg = load_scenario(path)
        study = run_study(cfg, PAPER_DIR, compare=True)
        fig = cfg.paper.figure if cfg.paper else ""
        write_study(study, out / name, f"{name} ({fig}): {cfg.description}")
        awo, dmc = study.summary["runs"]["awo"], study.summary["runs"]["dmc"]
        state = f"AWO {awo['final_state']}" + (f": {awo['final_reason']}" if awo["final_reason"] else "")
        notes = [n for n in (_slope_note(cfg), state) if n]
        if awo["dead_time_hint_samples"]:
            notes.append(f"model dead time short by {awo['dead_time_hint_samples']} samples")
        paper = cfg.paper
        rows.append(
            {
                "scenario": name,
                "paper_a": paper.a if paper else None,
                "paper_b": paper.b if paper else None,
                "paper_n": paper.n if paper else None,
                "a": awo["a"],
                "b": awo["b"],
                "n": awo["n"],
                "dmc_stable": dmc["stable"],
                "awo_stable": awo["stable"],
                "dmc_overshoot_pct": [s["overshoot_pct"] for s in dmc["steps"]],
                "awo_overshoot_pct": [s["overshoot_pct"] for s in awo["steps"]],
                "dmc_iae": dmc["iae_total"],
                "awo_iae": awo["iae_total"],
                "note": "; ".join(notes),
            }
        )
    return rows


def cmd_paper(args: argparse.Namespace) -> int:
    out = Path(args.out)
    rows = paper_rows(out)
    report.write_paper_table(rows, out / "paper.md")
    print(report.format_table_text(rows))
    print(f"wrote {out / 'paper.md'} and {', '.join(str(out / n / 'trend.png') for n in PAPER_SCENARIOS)}")
    return 0
