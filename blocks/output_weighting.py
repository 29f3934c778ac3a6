"""The AWO deviation weighting u → u_p, and the map of the plant-side limits into u-space.

ALGORITHM.md §2, eq. 11 on deviations: at each setpoint change the block captures u_ref = u and
u_p,ref = u_p (the values of the previous scan, before the DMC reacts), then

    u_p = u_p,ref + sgn(Δ)·|a·Δ|^b,   Δ = u − u_ref            (b = 1: u_p = u_p,ref + a·Δ)

The literal (a·u)^b on absolute u is undefined for a·u < 0, depends on engineering units and bumps
the output when a changes at a non-zero operating point; the deviation form has none of these faults.
Outside AUTO the references follow u and u_p every scan, so a weight only ever scales moves.

OUT limits and OUT rate limits are the operator's limits on u_p. The block maps them through the
inverse weighting  u = u_ref + sgn(w)·|w|^{1/b}/a,  w = u_p − u_p,ref,  so the DMC's QP respects them
and its prediction stays true: position limits map exactly; a rate limit R maps to the u-space width
of [u_p − R·Ts, u_p + R·Ts] around the current point (exactly R/a for b = 1). The operator's MAN
value (in plant units) is mapped the same way. The mapped values are next-scan outputs: computed
from the new state and the weights of this scan, read by the DMC at the next scan. For b = 1 the
map does not depend on the references, so the only lag is one scan after a weight changes, which
the output limiter covers.

Ports
-----
=========== ====== =======================================================
input       kind   meaning
=========== ====== =======================================================
u           real   DMC output
a, b        real   weights (from the weight updater)
sp_change   bool   setpoint change this scan (capture the references)
in_auto     bool   loop actual mode is AUTO
out_hi_lim  real   OUT_HI_LIM (plant units)
out_lo_lim  real   OUT_LO_LIM
out_rate_up real   OUT_RATE_UP per second, 0 = none
out_rate_dn real   OUT_RATE_DN per second, 0 = none
out_man     real   operator OUT in MAN, plant units, pulse (NaN = none)
=========== ====== =======================================================

=========== ====== =======================================================
output      kind   meaning
=========== ====== =======================================================
up          real   weighted output u_p (before the dead-time shift)
u_hi_lim    real   OUT_HI_LIM in u-space
u_lo_lim    real   OUT_LO_LIM in u-space
u_rate_up   real   OUT_RATE_UP in u-space (0 = none)
u_rate_dn   real   OUT_RATE_DN in u-space (0 = none)
u_man       real   operator OUT in u-space, pulse (NaN = none)
=========== ====== =======================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from blocks.base import Inputs, Outputs, Port
from blocks.batch import Rows, Stacked, StackedBatch, mask, take

_INF = math.inf


@dataclass(slots=True)
class OutputWeightingState:
    """Last u and u_p, the references and whether they follow (updated in place by ``step``)."""

    u_last: float
    up_last: float
    u_ref: float
    up_ref: float
    tracking: bool


def _forward(u: float, u_ref: float, up_ref: float, a: float, b: float) -> float:
    d = a * (u - u_ref)
    if b == 1.0:
        return up_ref + d
    return up_ref + math.copysign(abs(d) ** b, d)


def _inverse(up: float, u_ref: float, up_ref: float, a: float, b: float) -> float:
    if math.isinf(up):
        return up
    w = up - up_ref
    if b == 1.0:
        return u_ref + w / a
    return u_ref + math.copysign(abs(w) ** (1.0 / b), w) / a


def _linear_map(u: Any, up: Any, inv_a: Any, hi: Any, lo: Any, r_up: Any, r_dn: Any, cmd: Any) -> Outputs:
    """The outputs for b = 1, where the map is linear: u-space limits are u + (limit − u_p)/a,
    rates R/a (floats in the scalar step, arrays over the cases in the batched one)."""
    return {
        "up": up,
        "u_hi_lim": u + (hi - up) * inv_a,
        "u_lo_lim": u + (lo - up) * inv_a,
        "u_rate_up": r_up * inv_a,
        "u_rate_dn": r_dn * inv_a,
        "u_man": u + (cmd - up) * inv_a,
    }


class OutputWeighting(StackedBatch):
    """Deviation weighting with limit mapping.

    Parameters
    ----------
    ts_s : scan period in seconds (rate limits are per second).
    out_init : u and u_p before the first scan (the actuator's position).
    """

    INPUTS: ClassVar[tuple[Port, ...]] = (
        Port("u", "real", doc="DMC output"),
        Port("a", "real", default=1.0, doc="gain weight"),
        Port("b", "real", default=1.0, doc="exponent weight"),
        Port("sp_change", "bool", default=False, doc="setpoint change"),
        Port("in_auto", "bool", default=True, doc="loop in AUTO"),
        Port("out_hi_lim", "real", default=_INF, doc="OUT upper limit"),
        Port("out_lo_lim", "real", default=-_INF, doc="OUT lower limit"),
        Port("out_rate_up", "real", "1/s", 0.0, "max OUT rise per second, 0 = none"),
        Port("out_rate_dn", "real", "1/s", 0.0, "max OUT fall per second, 0 = none"),
        Port("out_man", "real", default=math.nan, doc="operator OUT (pulse)", pulse=True),
    )
    OUTPUTS: ClassVar[tuple[Port, ...]] = (
        Port("up", "real", doc="weighted output"),
        Port("u_hi_lim", "real", doc="OUT_HI_LIM in u-space", next_scan=True),
        Port("u_lo_lim", "real", doc="OUT_LO_LIM in u-space", next_scan=True),
        Port("u_rate_up", "real", "1/s", doc="OUT_RATE_UP in u-space", next_scan=True),
        Port("u_rate_dn", "real", "1/s", doc="OUT_RATE_DN in u-space", next_scan=True),
        Port("u_man", "real", doc="operator OUT in u-space (pulse)", next_scan=True),
    )
    FEEDTHROUGH: ClassVar[dict[str, tuple[str, ...]]] = {"up": ("u", "a", "b", "sp_change")}

    def __init__(self, ts_s: float, out_init: float = 0.0) -> None:
        if not ts_s > 0.0:
            raise ValueError(f"ts_s must be > 0, got {ts_s}")
        self.ts_s = float(ts_s)
        self.out_init = float(out_init)

    def initial_state(self) -> OutputWeightingState:
        o = self.out_init
        return OutputWeightingState(o, o, o, o, True)

    @staticmethod
    def _keep(
        state: OutputWeightingState, u: float, up: float, u_ref: float, up_ref: float, tracking: bool
    ) -> OutputWeightingState:
        state.u_last, state.up_last, state.u_ref, state.up_ref, state.tracking = (
            u,
            up,
            u_ref,
            up_ref,
            tracking,
        )
        return state

    def step(self, state: OutputWeightingState, inputs: Inputs) -> tuple[Outputs, OutputWeightingState]:
        a = float(inputs["a"])
        b = float(inputs["b"])
        if not (a > 0.0 and math.isfinite(a)):
            a = 1.0
        if not (b > 0.0 and math.isfinite(b)):
            b = 1.0
        if state.tracking or inputs["sp_change"]:
            u_ref, up_ref = state.u_last, state.up_last
        else:
            u_ref, up_ref = state.u_ref, state.up_ref
        u = float(inputs["u"])
        up = up_ref + a * (u - u_ref) if b == 1.0 else _forward(u, u_ref, up_ref, a, b)
        tracking = not bool(inputs["in_auto"])
        # The references the next scan will use unless a setpoint change re-captures them.
        if tracking:
            u_ref, up_ref = u, up
        ts = self.ts_s
        r_up = float(inputs["out_rate_up"])
        r_dn = float(inputs["out_rate_dn"])
        cmd = float(inputs["out_man"])
        if b == 1.0:
            hi, lo = float(inputs["out_hi_lim"]), float(inputs["out_lo_lim"])
            outputs: Outputs = _linear_map(u, up, 1.0 / a, hi, lo, r_up, r_dn, cmd)
            return outputs, self._keep(state, u, up, u_ref, up_ref, tracking)
        u_hi = _inverse(float(inputs["out_hi_lim"]), u_ref, up_ref, a, b)
        u_lo = _inverse(float(inputs["out_lo_lim"]), u_ref, up_ref, a, b)
        u_here = _inverse(up, u_ref, up_ref, a, b)
        u_rate_up = (_inverse(up + r_up * ts, u_ref, up_ref, a, b) - u_here) / ts if r_up > 0.0 else 0.0
        u_rate_dn = (u_here - _inverse(up - r_dn * ts, u_ref, up_ref, a, b)) / ts if r_dn > 0.0 else 0.0
        u_man = u + (_inverse(cmd, u_ref, up_ref, a, b) - u_here) if math.isfinite(cmd) else math.nan
        outputs = {
            "up": up,
            "u_hi_lim": u_hi,
            "u_lo_lim": u_lo,
            "u_rate_up": u_rate_up,
            "u_rate_dn": u_rate_dn,
            "u_man": u_man,
        }
        return outputs, self._keep(state, u, up, u_ref, up_ref, tracking)

    # --- a batch of cases (blocks.batch) ---------------------------------------------------------

    def step_batch(self, state: Stacked, inputs: Inputs) -> tuple[Outputs, Stacked]:
        """:meth:`step` for every case: the linear map (b = 1, a valid) as arrays, the rest case by case."""
        a_in = np.asarray(inputs["a"])
        common = mask((a_in > 0.0) & np.isfinite(a_in) & (np.asarray(inputs["b"]) == 1.0), state.size)

        def vector(rows: Rows) -> Outputs:
            ins = take(inputs, rows)
            a = ins["a"]
            recapture = state.tracking[rows] | ins["sp_change"]
            u_ref = np.where(recapture, state.u_last[rows], state.u_ref[rows])
            up_ref = np.where(recapture, state.up_last[rows], state.up_ref[rows])
            u = ins["u"]
            up = up_ref + a * (u - u_ref)
            tracking = np.logical_not(ins["in_auto"])
            state.u_last[rows] = u
            state.up_last[rows] = up
            state.u_ref[rows] = np.where(tracking, u, u_ref)
            state.up_ref[rows] = np.where(tracking, up, up_ref)
            state.tracking[rows] = tracking
            limits = (ins["out_hi_lim"], ins["out_lo_lim"], ins["out_rate_up"], ins["out_rate_dn"])
            return _linear_map(u, up, 1.0 / a, *limits, ins["out_man"])

        return self.step_rows(state, inputs, common, vector)
