"""Issue 9's goal, per transient: AWO-DMC must not make any transient worse than plain DMC's.

Both runs see the same plant, noise and setpoint schedule, so their transients pair up one to one.
A transient of the AWO run *harms* when:

- its overshoot is more than ``OVERSHOOT_POINTS`` percentage points above plain DMC's, or
- its IAE is more than ``IAE_SHARE`` above plain DMC's, unless its overshoot is at least
  ``OVERSHOOT_POINTS`` points below (less overshoot bought with a slower approach is the trade
  the operator's overshoot limit asks for).

The goal applies only where plain DMC is stable: against an unstable baseline every transient
is trivially better.

``python -m runtime.studies.goal`` prints the table over every shipped scenario (README, "Do no
harm"); ``tests/test_do_no_harm.py`` asserts it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from configs.load import load_scenario
from runtime.studies.study import run_study

OVERSHOOT_POINTS = 5.0
IAE_SHARE = 0.10


@dataclass(frozen=True)
class Harm:
    """One AWO transient that breaks the goal."""

    step: int
    t_s: float
    why: str


def harms(summary: dict[str, Any]) -> list[Harm]:
    """The AWO transients that break the goal (none when plain DMC is unstable or not compared)."""
    runs = summary["runs"]
    if "dmc" not in runs or not runs["dmc"]["stable"]:
        return []
    out = []
    for i, (s_awo, s_dmc) in enumerate(zip(runs["awo"]["steps"], runs["dmc"]["steps"], strict=True)):
        d_os = s_awo["overshoot_pct"] - s_dmc["overshoot_pct"]
        if d_os > OVERSHOOT_POINTS:
            out.append(
                Harm(
                    i + 1,
                    s_awo["t_s"],
                    f"overshoot {s_awo['overshoot_pct']:.1f} % vs {s_dmc['overshoot_pct']:.1f} %",
                )
            )
        elif s_awo["iae"] > (1.0 + IAE_SHARE) * s_dmc["iae"] and d_os > -OVERSHOOT_POINTS:
            out.append(Harm(i + 1, s_awo["t_s"], f"IAE {s_awo['iae']:.2f} vs {s_dmc['iae']:.2f}"))
    return out


def table(files: list[Path]) -> str:
    """One markdown row per scenario: both runs, the AWO run's final state, and the harms."""
    rows = [
        "| scenario | plain DMC stable | AWO stable | updates | AWO final state |"
        " worst Δ overshoot (points) | IAE AWO / plain | harms |",
        "| :-- | --: | --: | --: | :-- | --: | --: | --: |",
    ]
    for path in files:
        summary = run_study(load_scenario(path), path.parent, compare=True).summary
        awo, dmc = summary["runs"]["awo"], summary["runs"]["dmc"]
        worst = max(
            x["overshoot_pct"] - y["overshoot_pct"] for x, y in zip(awo["steps"], dmc["steps"], strict=True)
        )
        state = awo["final_state"] + (f" ({awo['final_reason']})" if awo["final_reason"] else "")
        found = harms(summary)
        rows.append(
            f"| {summary['scenario']} | {'yes' if dmc['stable'] else '**no**'} |"
            f" {'yes' if awo['stable'] else '**no**'} | {len(awo['updates'])} | {state} | {worst:+.1f} |"
            f" {awo['iae_total']:.1f} / {dmc['iae_total']:.1f} |"
            f" {len(found) if dmc['stable'] else 'n/a'} |"
        )
    return "\n".join(rows)


def main() -> None:
    """``python -m runtime.studies.goal``: the table over the paper's five and configs/scenarios."""
    root = Path(__file__).resolve().parents[2] / "configs"
    files = sorted((root / "paper").glob("*.yaml")) + sorted((root / "scenarios").glob("*.yaml"))
    print(table(files))


if __name__ == "__main__":
    main()
