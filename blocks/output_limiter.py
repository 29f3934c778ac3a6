"""Final position and rate limits on what leaves the controller for the plant (plant units).

Upstream blocks already respect the limits (the DMC's QP works on limits mapped into its own units);
this block is the last guarantee at the I/O boundary, active only in transitions: a weight changed
mid-transient, a shift n that changed, limits moved by the operator. Position limits act at once.

Ports
-----
======= ====== ==========================================
input   kind   meaning
======= ====== ==========================================
x       real   requested output
hi, lo  real   OUT_HI_LIM, OUT_LO_LIM
rate_up real   OUT_RATE_UP per second (0 = none)
rate_dn real   OUT_RATE_DN per second (0 = none)
======= ====== ==========================================

========== ====== ==========================================
output     kind   meaning
========== ====== ==========================================
out        real   output to the plant
out_status status Good, GoodClamped when a limit acted
limited    bool   a limit acted this scan
========== ====== ==========================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from blocks import status
from blocks.base import Inputs, Outputs, Port
from blocks.batch import Rows, Stacked, StackedBatch, mask, take
from blocks.limits import EPS, limit_move

_INF = math.inf


@dataclass(slots=True)
class OutputLimiterState:
    """Last output (NaN before the first finite request)."""

    last: float


class OutputLimiter(StackedBatch):
    """Clamp and rate-limit the plant output.

    Parameters
    ----------
    ts_s : scan period in seconds.
    out_init : last output before the first scan (the actuator's position); NaN = none.
    """

    INPUTS: ClassVar[tuple[Port, ...]] = (
        Port("x", "real", doc="requested output"),
        Port("hi", "real", default=_INF, doc="upper limit"),
        Port("lo", "real", default=-_INF, doc="lower limit"),
        Port("rate_up", "real", "1/s", 0.0, "max rise per second, 0 = none"),
        Port("rate_dn", "real", "1/s", 0.0, "max fall per second, 0 = none"),
    )
    OUTPUTS: ClassVar[tuple[Port, ...]] = (
        Port("out", "real", doc="output to the plant"),
        Port("out_status", "status", doc="quality of out", diagnostic=True),
        Port("limited", "bool", doc="a limit acted", diagnostic=True),
        Port("sent", "real", doc="out of the previous scan (what the plant was sent)", next_scan=True),
    )
    _ALL: ClassVar[tuple[str, ...]] = tuple(p.name for p in INPUTS)
    FEEDTHROUGH: ClassVar[dict[str, tuple[str, ...]]] = {"out": _ALL, "out_status": _ALL, "limited": _ALL}

    def __init__(self, ts_s: float, out_init: float = math.nan) -> None:
        if not ts_s > 0.0:
            raise ValueError(f"ts_s must be > 0, got {ts_s}")
        self.ts_s = float(ts_s)
        self.out_init = float(out_init)

    def initial_state(self) -> OutputLimiterState:
        return OutputLimiterState(self.out_init)

    def step(self, state: OutputLimiterState, inputs: Inputs) -> tuple[Outputs, OutputLimiterState]:
        x = float(inputs["x"])
        last = state.last
        if not math.isfinite(x):
            # A non-finite request is a bug upstream; hold the last good output rather than pass it on.
            held = last if math.isfinite(last) else 0.0
            return {"out": held, "out_status": status.BAD, "limited": True, "sent": held}, state
        if not math.isfinite(last):
            last = x
        r_up = float(inputs["rate_up"])
        r_dn = float(inputs["rate_dn"])
        up = r_up * self.ts_s if r_up > 0.0 else _INF
        dn = r_dn * self.ts_s if r_dn > 0.0 else _INF
        out, limited = limit_move(x, last, float(inputs["hi"]), float(inputs["lo"]), up, dn)
        st = status.GOOD_CLAMPED if limited else status.GOOD
        state.last = out
        return {"out": out, "out_status": st, "limited": limited, "sent": out}, state

    # --- a batch of cases (blocks.batch) ---------------------------------------------------------

    def step_batch(self, state: Stacked, inputs: Inputs) -> tuple[Outputs, Stacked]:
        """:meth:`step` for every case: finite values without rate limits as arrays (``limit_move``
        with no rate is a clamp), the rest case by case."""
        common = mask(
            np.isfinite(inputs["x"])
            & np.isfinite(state.last)
            & ~(np.asarray(inputs["rate_up"]) > 0.0)
            & ~(np.asarray(inputs["rate_dn"]) > 0.0),
            state.size,
        )

        def vector(rows: Rows) -> Outputs:
            ins = take(inputs, rows)
            x = ins["x"]
            out = np.maximum(np.minimum(x, ins["hi"]), ins["lo"])
            limited = np.abs(out - x) > EPS
            state.last[rows] = out
            st = np.where(limited, status.GOOD_CLAMPED, status.GOOD)
            return {"out": out, "out_status": st, "limited": limited, "sent": out}

        return self.step_rows(state, inputs, common, vector)
