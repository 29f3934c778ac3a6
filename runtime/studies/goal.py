"""Issue 9's goal, per transient: AWO-DMC must not make any transient worse than plain DMC's.

Both runs see the same plant, noise and setpoint schedule, so their transients pair up one to one.
A transient of the AWO run *harms* when:

- its overshoot is more than ``OVERSHOOT_POINTS`` percentage points above plain DMC's, or
- its IAE is more than ``IAE_SHARE`` above plain DMC's, unless its overshoot is at least
  ``OVERSHOOT_POINTS`` points below (less overshoot bought with a slower approach is the trade
  the operator's overshoot limit asks for).

The goal applies only where plain DMC is stable: against an unstable baseline every transient
is trivially better.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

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
