"""The weight updater's state: ADAPT_STATE and its reasons, the pending checks, the state value.

:class:`blocks.weight_updater.WeightUpdater` reports ``adapt_state`` as one of ``STATES`` and
``reason`` as one of ``REASONS``; :mod:`blocks.update_guard` reads and rolls back the same state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from blocks.predictive_check import TransientRecord

Weights = tuple[float, float, int]
"""(a, b, n)."""


@dataclass(frozen=True, slots=True)
class PendingCheck:
    """An update waiting for the next comparable transient."""

    direction: int
    overshoot: float
    iae: float
    before: Weights


IDLE, WAITING, UPDATED, CONVERGED, FROZEN, ROLLED_BACK, DISABLED, DECLINED = range(8)
STATES: dict[int, str] = {
    IDLE: "idle",
    WAITING: "waiting-for-peak",
    UPDATED: "updated",
    CONVERGED: "converged",
    FROZEN: "frozen",
    ROLLED_BACK: "rolled-back",
    DISABLED: "disabled",
    DECLINED: "declined",
}
(
    R_NONE,
    R_NOT_AUTO,
    R_LIMITED,
    R_PV_BAD,
    R_OPERATOR,
    R_WORSE,
    R_DIVERGING,
    R_SUPERIMPOSED,
    R_OVERSHOOT_OK,
    R_RESET,
    R_DEAD_TIME_SHORT,
    R_CONTRADICTORY,
    R_FORECAST_WORSE,
    R_UNPREDICTABLE,
    R_UNCONFIRMED,
    R_INCONSISTENT,
) = range(16)
REASONS: dict[int, str] = {
    R_NONE: "",
    R_NOT_AUTO: "loop not in AUTO",
    R_LIMITED: "output at a limit",
    R_PV_BAD: "PV bad",
    R_OPERATOR: "frozen by operator",
    R_WORSE: "transient after update worse: rolled back",
    R_DIVERGING: "error envelope growing: rolled back",
    R_SUPERIMPOSED: "y′ and ŷ′ superimpose",
    R_OVERSHOOT_OK: "overshoot within the accepted limit",
    R_RESET: "weights reset",
    R_DEAD_TIME_SHORT: "model dead time too short: lengthen it by dead_time_hint samples",
    R_CONTRADICTORY: "update would raise the loop gain while the loop overshoots: declined",
    R_FORECAST_WORSE: "update forecast no better on the model identified from the transient: declined",
    R_UNPREDICTABLE: "no model identified from the transient reproduces it: update declined",
    R_UNCONFIRMED: "update found: waits for the next transient to confirm it",
    R_INCONSISTENT: "two transients disagree on the update: declined",
}


@dataclass(slots=True)
class WeightUpdaterState:
    """Weights, the state machine and the guard's pending checks (updated in place by ``step``)."""

    a: float = 1.0
    b: float = 1.0
    n: int = 0
    adapt_state: int = IDLE
    reason: int = R_NONE
    update_count: int = 0
    a_ratio: float = math.nan
    b_ratio: float = math.nan
    dead_time_hint: int = 0
    # The running transient.
    proposal: Weights | None = None
    staged: Weights | None = None
    online: bool = False
    learning: bool = False
    updated_here: bool = False
    before_here: Weights = (1.0, 1.0, 0)
    a_in_effect: bool = False
    ratios_ok: bool = True
    peak_seen: bool = False
    measured: bool = False
    ever_updated: bool = False
    pending: tuple[PendingCheck, ...] = field(default_factory=tuple)
    last_good: Weights = (1.0, 1.0, 0)
    # The predictive check: the record, the proposal judged online, and what it last found.
    record: TransientRecord | None = None
    unconfirmed: Weights | None = None
    """A staged update found by one transient, waiting for the next to agree."""
    judged: Weights | None = None
    declined_count: int = 0
    forecast_ratio: float = math.nan
    """Forecast IAE with the candidate over forecast IAE without it, at the last judgement."""
    model_k: float = math.nan
    model_tau_s: float = math.nan
    model_theta_s: float = math.nan
    model_nrmse: float = math.nan


def replace(st: WeightUpdaterState, **changes: object) -> WeightUpdaterState:
    """Set fields of ``st`` in place and return it (the hot path must not copy the state)."""
    for name, value in changes.items():
        setattr(st, name, value)
    return st
