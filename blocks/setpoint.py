"""Setpoint limits and ramp: the operator's setpoint becomes the working setpoint the DMC tracks.

    sp(k) = clamp(sp(k−1) + clamp(target − sp(k−1), −rate_dn·Ts, rate_up·Ts), sp_lo_lim, sp_hi_lim)

with a rate of 0 meaning no ramp (FF convention). A non-finite target is ignored (the last working
setpoint is held) and reported through ``sp_status``.

Ports
-----
=========== ====== ============================================
input       kind   meaning
=========== ====== ============================================
sp_target   real   operator setpoint (SP as written)
sp_hi_lim   real   SP_HI_LIM
sp_lo_lim   real   SP_LO_LIM
sp_rate_up  real   SP_RATE_UP per second (0 = none)
sp_rate_dn  real   SP_RATE_DN per second (0 = none)
=========== ====== ============================================

=========== ====== ============================================
output      kind   meaning
=========== ====== ============================================
sp          real   working setpoint
sp_status   status Good, GoodClamped (limited or ramping), Bad (no usable target yet)
sp_goal     real   the target clamped to the limits (where the ramp is heading)
=========== ====== ============================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from blocks import status
from blocks.base import Inputs, Outputs, Port
from blocks.batch import Rows, Stacked, StackedBatch, mask, take

_INF = math.inf


@dataclass(slots=True)
class SetpointLimiterState:
    """Last working setpoint (NaN before the first usable target)."""

    sp: float


class SetpointLimiter(StackedBatch):
    """Clamp and ramp the operator setpoint.

    Parameters
    ----------
    ts_s : scan period in seconds.
    sp_init : working setpoint before the first scan; NaN starts at the first target without ramp.
    """

    INPUTS: ClassVar[tuple[Port, ...]] = (
        Port("sp_target", "real", doc="operator setpoint"),
        Port("sp_hi_lim", "real", default=_INF, doc="SP upper limit"),
        Port("sp_lo_lim", "real", default=-_INF, doc="SP lower limit"),
        Port("sp_rate_up", "real", "1/s", 0.0, "max SP rise per second, 0 = none"),
        Port("sp_rate_dn", "real", "1/s", 0.0, "max SP fall per second, 0 = none"),
    )
    OUTPUTS: ClassVar[tuple[Port, ...]] = (
        Port("sp", "real", doc="working setpoint"),
        Port("sp_status", "status", doc="quality of sp", diagnostic=True),
        Port("sp_goal", "real", doc="target clamped to the limits", diagnostic=True),
    )
    _ALL: ClassVar[tuple[str, ...]] = tuple(p.name for p in INPUTS)
    FEEDTHROUGH: ClassVar[dict[str, tuple[str, ...]]] = {"sp": _ALL, "sp_status": _ALL, "sp_goal": _ALL}

    def __init__(self, ts_s: float, sp_init: float = math.nan) -> None:
        if not ts_s > 0.0:
            raise ValueError(f"ts_s must be > 0, got {ts_s}")
        self.ts_s = float(ts_s)
        self.sp_init = float(sp_init)

    def initial_state(self) -> SetpointLimiterState:
        return SetpointLimiterState(self.sp_init)

    def step(self, state: SetpointLimiterState, inputs: Inputs) -> tuple[Outputs, SetpointLimiterState]:
        target = float(inputs["sp_target"])
        hi = float(inputs["sp_hi_lim"])
        lo = float(inputs["sp_lo_lim"])
        last = state.sp
        if not math.isfinite(target):
            st = status.BAD if not math.isfinite(last) else status.UNCERTAIN_LAST_USABLE_VALUE
            goal = min(max(last, lo), hi) if math.isfinite(last) else last
            return {"sp": last, "sp_status": st, "sp_goal": goal}, state
        want = min(max(target, lo), hi)
        sp = want
        if math.isfinite(last):
            r_up = float(inputs["sp_rate_up"])
            r_dn = float(inputs["sp_rate_dn"])
            if r_up > 0.0 and sp > last + r_up * self.ts_s:
                sp = last + r_up * self.ts_s
            elif r_dn > 0.0 and sp < last - r_dn * self.ts_s:
                sp = last - r_dn * self.ts_s
            sp = min(max(sp, lo), hi)
        st = status.GOOD if sp == target else status.GOOD_CLAMPED
        state.sp = sp
        return {"sp": sp, "sp_status": st, "sp_goal": want}, state

    # --- a batch of cases (blocks.batch) ---------------------------------------------------------

    def step_batch(self, state: Stacked, inputs: Inputs) -> tuple[Outputs, Stacked]:
        """:meth:`step` for every case: a finite target without rate limits as arrays, the rest one
        by one."""
        common = mask(
            np.isfinite(inputs["sp_target"])
            & np.isfinite(state.sp)
            & ~(np.asarray(inputs["sp_rate_up"]) > 0.0)
            & ~(np.asarray(inputs["sp_rate_dn"]) > 0.0),
            state.size,
        )

        def vector(rows: Rows) -> Outputs:
            ins = take(inputs, rows)
            target, hi, lo = ins["sp_target"], ins["sp_hi_lim"], ins["sp_lo_lim"]
            want = np.minimum(np.maximum(target, lo), hi)
            sp = np.minimum(np.maximum(want, lo), hi)
            state.sp[rows] = sp
            return {
                "sp": sp,
                "sp_status": np.where(sp == target, status.GOOD, status.GOOD_CLAMPED),
                "sp_goal": want,
            }

        return self.step_rows(state, inputs, common, vector)
