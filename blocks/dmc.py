"""Dynamic Matrix Control on a step-response model, SISO, with optimal output and rate limits.

At scan k, with free response F_k (see :mod:`blocks.step_model`), measured PV y(k) and setpoint r:

    d   = y(k) − F_k[0]                           output bias, held over the horizon
    e   = r·1 − F_k[1…p] − d·1                    predicted error without further moves
    min_Δu  (e − GΔu)ᵀ Q (e − GΔu) + λ ΔuᵀΔu      Δu = (Δu(k), …, Δu(k+m−1))
    s.t.    −rate_dn·Ts ≤ Δuⱼ ≤ rate_up·Ts
            out_lo ≤ u(k−1) + Σ_{i≤j} Δuᵢ ≤ out_hi   for j = 1…m

G (p×m) is the dynamic matrix Gᵢⱼ = s_{i−j+1} (0 above the diagonal), Q = q·I. The unconstrained
optimum is Δu = K·e with K = (GᵀQG + λI)⁻¹GᵀQ, computed once; it is used whenever all m of its moves
satisfy the limits (the fast path), otherwise the QP is solved by the injected solver. Only the first
move is applied, and F always advances with the move *actually* applied — in every mode — so
MAN→AUTO is bumpless and limits cause no windup.

Position limits act at once: if OUT is outside new limits it is moved onto them in one scan even if
that move exceeds the rate limit; every other move respects the rate limit. A rate of 0 means no
rate limit (the Foundation Fieldbus convention).

Modes (FF precedence): OOS target → OOS (hold); output path Bad → IMAN (hold); PV Bad or NaN → MAN
(hold, the operator may move OUT); else the target mode. In MAN, OUT moves toward the last operator
value at the rate limit; in AUTO the DMC computes it. An operator value is a pulse input (NaN when no
new value this scan), so AUTO→MAN holds the output instead of jumping to a stale value.

Ports
-----
========= ====== ===================================================================
input     kind   meaning
========= ====== ===================================================================
sp        real   working setpoint r
pv        real   measured output y
pv_status status quality of pv
mode_target int  MODE_BLK.TARGET (blocks.modes bits)
out_man   real   operator OUT for MAN, pulse (NaN = no new value)
out_hi_lim real  upper limit of OUT
out_lo_lim real  lower limit of OUT
out_rate_up real max rise of OUT per second (0 = none)
out_rate_dn real max fall of OUT per second (0 = none)
out_path_status status  quality of the output path (readback); Bad → IMAN
========= ====== ===================================================================

========= ====== ===================================================================
output    kind   meaning
========= ====== ===================================================================
out       real   controller output u(k)
out_status status Good, GoodClamped (a limit was active), BadOutOfService (OOS),
                 UncertainLastUsableValue (AUTO without a finite setpoint: OUT held)
mode_actual int  MODE_BLK.ACTUAL
in_auto   bool   actual mode is AUTO
limited   bool   the limits changed the move this scan (rate or position)
saturated bool   OUT sits on OUT_HI_LIM or OUT_LO_LIM
yhat      real   model output F_k[0] = ŷ(k)
bias      real   d = y(k) − ŷ(k)
qp_used   bool   the QP was solved this scan (the fast path was infeasible)
========= ====== ===================================================================
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from blocks import modes, status
from blocks.base import Inputs, Outputs, Port
from blocks.batch import ALL, Rows, Stacked, StackedBatch, mask, take
from blocks.limits import limit_move
from blocks.modes import AUTO, IMAN, MAN, OOS
from blocks.step_model import FloatArray, FreeResponseViews, extended_step

QpSolver = Callable[
    [FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray],
    "FloatArray | None",
]
"""``solve(H, g, A, a_lo, a_hi, x_lo, x_hi) -> x | None``: min ½xᵀHx + gᵀx s.t. x_lo ≤ x ≤ x_hi and
a_lo ≤ A·x ≤ a_hi; ``None`` when infeasible or failed. :func:`runtime.qp.daqp_solver` is one."""

_INF = math.inf
_EPS = 1e-9
_BAD_BIT = 0x80000000  # OPC UA severity Bad (blocks.status.is_bad, inlined on the hot path)


@dataclass(slots=True)
class DmcState:
    """Free response, last applied output and mode memory (updated in place by ``step``)."""

    free: FloatArray
    out: float
    initialized: bool
    man_target: float


class Dmc(StackedBatch):
    """DMC with bias feedback, QP-enforced output/rate limits and MAN/AUTO modes.

    Parameters
    ----------
    step_response : s₁…s_N, the unit step response of the model at the scan period.
    ts_s : scan (sample) period in seconds.
    p, m : prediction and control horizon, 1 ≤ m ≤ p ≤ N.
    move_suppression : λ > 0 (λ = 0 makes GᵀQG + λI ill-conditioned for dead-time models).
    output_weight : q > 0, Q = q·I.
    out_init : OUT before the first scan (the actuator's position).
    qp_solver : solver for the constrained move; without one the first move is clamped
        (sub-optimal, kept for tests and for a controller built without a solver).
    """

    INPUTS: ClassVar[tuple[Port, ...]] = (
        Port("sp", "real", doc="working setpoint"),
        Port("pv", "real", doc="process value"),
        Port("pv_status", "status", default=status.GOOD, doc="quality of pv"),
        Port("mode_target", "int", default=modes.AUTO, doc="MODE_BLK.TARGET"),
        Port("out_man", "real", default=math.nan, doc="operator OUT in MAN (pulse)", pulse=True),
        Port("out_hi_lim", "real", default=_INF, doc="OUT upper limit"),
        Port("out_lo_lim", "real", default=-_INF, doc="OUT lower limit"),
        Port("out_rate_up", "real", "1/s", 0.0, "max OUT rise per second, 0 = none"),
        Port("out_rate_dn", "real", "1/s", 0.0, "max OUT fall per second, 0 = none"),
        Port("out_path_status", "status", default=status.GOOD, doc="output path quality"),
    )
    OUTPUTS: ClassVar[tuple[Port, ...]] = (
        Port("out", "real", doc="controller output u"),
        Port("out_status", "status", doc="quality of out", diagnostic=True),
        Port("mode_actual", "int", doc="MODE_BLK.ACTUAL", diagnostic=True),
        Port("in_auto", "bool", doc="actual mode is AUTO", diagnostic=True),
        Port("limited", "bool", doc="a limit changed the move", diagnostic=True),
        Port("saturated", "bool", doc="OUT is at a position limit", diagnostic=True),
        Port("yhat", "real", doc="model output ŷ(k)", diagnostic=True),
        Port("bias", "real", doc="y − ŷ", diagnostic=True),
        Port("qp_used", "bool", doc="QP solved this scan", diagnostic=True),
    )
    _ALL_IN: ClassVar[tuple[str, ...]] = tuple(p.name for p in INPUTS)
    FEEDTHROUGH: ClassVar[dict[str, tuple[str, ...]]] = {
        "out": _ALL_IN,
        "out_status": _ALL_IN,
        "mode_actual": ("mode_target", "pv", "pv_status", "out_path_status"),
        "in_auto": ("mode_target", "pv", "pv_status", "out_path_status"),
        "limited": _ALL_IN,
        "saturated": _ALL_IN,
        "bias": ("pv", "pv_status"),
        "qp_used": _ALL_IN,
    }

    def __init__(
        self,
        step_response: Sequence[float] | FloatArray,
        ts_s: float,
        p: int,
        m: int,
        move_suppression: float = 1.0,
        output_weight: float = 1.0,
        out_init: float = 0.0,
        qp_solver: QpSolver | None = None,
    ) -> None:
        s = np.asarray(step_response, dtype=float)
        n = s.size
        if s.ndim != 1 or n < 1 or not np.all(np.isfinite(s)):
            raise ValueError("step_response must be a non-empty 1-D vector of finite numbers")
        if not 1 <= m <= p <= n:
            raise ValueError(f"horizons must satisfy 1 ≤ m ≤ p ≤ N, got m={m}, p={p}, N={n}")
        if not move_suppression > 0.0:
            raise ValueError(f"move_suppression must be > 0, got {move_suppression}")
        if not output_weight > 0.0:
            raise ValueError(f"output_weight must be > 0, got {output_weight}")
        if not ts_s > 0.0:
            raise ValueError(f"ts_s must be > 0, got {ts_s}")
        self.ts_s = float(ts_s)
        self.p = p
        self.m = m
        self.out_init = float(out_init)
        self.step_response = s
        self._s_ext = extended_step(s)
        self._solver = qp_solver
        g = np.zeros((p, m))
        for j in range(m):
            g[j:, j] = s[: p - j]
        self.dynamic_matrix = g
        gtq = output_weight * g.T
        hess = gtq @ g + move_suppression * np.eye(m)
        self._hess = hess
        self._gtq = gtq
        self.gain = np.linalg.solve(hess, gtq)
        self._k1 = np.ascontiguousarray(self.gain[0])
        # Δu = K₁·((r − d)·1 − F[1…p]) = ΣK₁·(r − d) − K₁·F[1…p]: one dot product on the fast path.
        self._k1_sum = float(self._k1.sum())
        self._tril = np.tril(np.ones((m, m)))
        self._views: FreeResponseViews | None = None

    def initial_state(self) -> DmcState:
        """Uninitialised: the first usable PV sets the free response (steady state assumed)."""
        free = np.zeros(self._s_ext.size)
        return DmcState(free=free, out=self.out_init, initialized=False, man_target=self.out_init)

    def free_response(self, state: DmcState) -> FloatArray:
        """F_k[1…p], the predicted output over the horizon without further moves (for tests)."""
        return state.free[1 : self.p + 1]

    def step(self, state: DmcState, inputs: Inputs) -> tuple[Outputs, DmcState]:
        # The common scan, AUTO with no limit active, calls no helper; MAN, a hold and the QP are rarer.
        pv = float(inputs["pv"])
        pv_ok = not (int(inputs["pv_status"]) & _BAD_BIT) and math.isfinite(pv)
        free = state.free
        views = self._views
        if views is None or views.free is not free:
            views = self._views = FreeResponseViews(free, self.p)
        if not state.initialized and pv_ok:
            # The first usable PV: the plant is taken to be at rest there.
            free[:] = pv
            state.initialized = True
        initialized = state.initialized

        # FF precedence: OOS > IMAN (output path Bad) > MAN (PV unusable) > the target.
        target = int(inputs["mode_target"])
        if target == OOS:
            mode = OOS
        elif int(inputs["out_path_status"]) & _BAD_BIT:
            mode = IMAN
        elif not pv_ok or not initialized:
            mode = MAN
        else:
            mode = AUTO if target == AUTO else MAN

        u_prev = state.out
        hi = float(inputs["out_hi_lim"])
        lo = float(inputs["out_lo_lim"])
        rate_up = float(inputs["out_rate_up"])
        rate_dn = float(inputs["out_rate_dn"])
        up = rate_up * self.ts_s if rate_up > 0.0 else _INF
        dn = rate_dn * self.ts_s if rate_dn > 0.0 else _INF
        yhat = float(free[0])
        bias = pv - yhat if pv_ok else math.nan
        sp = float(inputs["sp"])
        qp_used = False
        if mode == AUTO and math.isfinite(sp):
            if hi == _INF and lo == -_INF and up == _INF and dn == _INF:
                # Nothing to limit: the unconstrained move, one dot product (see __init__).
                u = u_prev + self._k1_sum * (sp - bias) - float(self._k1.dot(views.horizon))
                limited = False
            else:
                u, limited, qp_used = self._auto_move(free, bias, sp, u_prev, hi, lo, up, dn)
            state.man_target = u
            out_status = status.GOOD_CLAMPED if limited else status.GOOD
        elif mode == MAN:
            u, limited = self._manual_move(state, float(inputs["out_man"]), u_prev, hi, lo, up, dn)
            out_status = status.GOOD_CLAMPED if limited else status.GOOD
        else:
            u, limited = u_prev, False
            out_status = self._hold(state, mode)

        if initialized:
            views.advance(self._s_ext, u - u_prev)
        state.out = u
        outputs: Outputs = {
            "out": u,
            "out_status": out_status,
            "mode_actual": mode,
            "in_auto": mode == AUTO,
            "limited": limited,
            "saturated": (u >= hi - _EPS) or (u <= lo + _EPS),
            "yhat": yhat,
            "bias": bias,
            "qp_used": qp_used,
        }
        return outputs, state

    # --- a batch of cases (blocks.batch) ---------------------------------------------------------

    def batch_state(self, states: Sequence[DmcState]) -> Stacked:
        st = Stacked(states)
        st.make_sliding("free", 256)
        st.add_scratch(st.free.shape)
        return st

    def step_batch(self, state: Stacked, inputs: Inputs) -> tuple[Outputs, Stacked]:
        """:meth:`step` for every case: AUTO with no limit in force as arrays, the rest case by case."""
        pv = inputs["pv"]
        common = mask(
            state.initialized
            & ((np.asarray(inputs["pv_status"]) & _BAD_BIT) == 0)
            & np.isfinite(pv)
            & (np.asarray(inputs["mode_target"]) == AUTO)
            & ((np.asarray(inputs["out_path_status"]) & _BAD_BIT) == 0)
            & np.isfinite(inputs["sp"])
            & (np.asarray(inputs["out_hi_lim"]) == _INF)
            & (np.asarray(inputs["out_lo_lim"]) == -_INF)
            & ~(np.asarray(inputs["out_rate_up"]) > 0.0)
            & ~(np.asarray(inputs["out_rate_dn"]) > 0.0),
            state.size,
        )

        def vector(rows: Rows) -> Outputs:
            # The fast path of step, row-wise: the same operations in the same order.
            ins = take(inputs, rows)
            free = state.free[rows]
            u_prev = state.out[rows]
            yhat = free[:, 0].copy()
            bias = ins["pv"] - yhat
            # einsum, not a matrix product: BLAS rounds a row's dot product differently with its
            # neighbours, and a case must not depend on the batch it ran in; einsum's loop sums
            # each row on its own (and three times faster than a product and a row sum).
            k1_f = np.einsum("ij,j->i", free[:, 1 : self.p + 1], self._k1, optimize=False)
            u = u_prev + self._k1_sum * (ins["sp"] - bias) - k1_f
            if rows is ALL:
                # Every case shifts: the window slides instead (the others shift in their step).
                free = state.slide("free")
                free += np.multiply(self._s_ext, (u - u_prev)[:, None], out=state.scratch)
            else:
                free[:, :-1] = free[:, 1:]
                free += self._s_ext * (u - u_prev)[:, None]
                state.free[rows] = free
            state.out[rows] = u
            state.man_target[rows] = u
            return {
                "out": u,
                "out_status": status.GOOD,
                "mode_actual": AUTO,
                "in_auto": True,
                "limited": False,
                "saturated": (u >= ins["out_hi_lim"] - _EPS) | (u <= ins["out_lo_lim"] + _EPS),
                "yhat": yhat,
                "bias": bias,
                "qp_used": False,
            }

        return self.step_rows(state, inputs, common, vector)

    @staticmethod
    def _manual_move(
        state: DmcState, cmd: float, u_prev: float, hi: float, lo: float, up: float, dn: float
    ) -> tuple[float, bool]:
        """MAN: toward the last operator value at the rate limit; ``cmd`` is a pulse (NaN: none new)."""
        if math.isfinite(cmd):
            state.man_target = cmd
        return limit_move(state.man_target, u_prev, hi, lo, up, dn)

    @staticmethod
    def _hold(state: DmcState, mode: int) -> int:
        """OOS, IMAN, or AUTO without a usable setpoint: OUT held, and it is MAN's target; its status.

        An AUTO without a setpoint (none written yet, or a bad one) must not feed NaN into F.
        """
        state.man_target = state.out
        if mode == OOS:
            return status.BAD_OUT_OF_SERVICE
        return status.UNCERTAIN_LAST_USABLE_VALUE if mode == AUTO else status.GOOD

    def unconstrained_moves(self, state: DmcState, sp: float, pv: float) -> FloatArray:
        """All m unconstrained moves K·e for the given state (for tests and diagnostics)."""
        e = sp - state.free[1 : self.p + 1] - (pv - state.free[0])
        result: FloatArray = self.gain @ e
        return result

    def _auto_move(
        self,
        free: FloatArray,
        bias: float,
        sp: float,
        u_prev: float,
        hi: float,
        lo: float,
        up: float,
        dn: float,
    ) -> tuple[float, bool, bool]:
        e = (sp - bias) - free[1 : self.p + 1]
        moves = self.gain @ e
        pos = u_prev + np.cumsum(moves)
        if (
            float(moves.max()) <= up + _EPS
            and float(moves.min()) >= -dn - _EPS
            and float(pos.max()) <= hi + _EPS
            and float(pos.min()) >= lo - _EPS
        ):
            return u_prev + float(moves[0]), False, False
        if self._solver is None:
            u, _ = limit_move(u_prev + float(moves[0]), u_prev, hi, lo, up, dn)
            return u, True, False
        x_lo = np.full(self.m, -dn)
        x_hi = np.full(self.m, up)
        # A jump onto moved position limits is allowed on the first move only (see module docstring).
        x_lo[0] = min(-dn, lo - u_prev)
        x_hi[0] = max(up, hi - u_prev)
        a_lo = np.full(self.m, lo - u_prev)
        a_hi = np.full(self.m, hi - u_prev)
        g = -(self._gtq @ e)
        x = self._solver(self._hess, g, self._tril, a_lo, a_hi, x_lo, x_hi)
        if x is None or not math.isfinite(float(x[0])):
            u, _ = limit_move(u_prev + float(moves[0]), u_prev, hi, lo, up, dn)
            return u, True, True
        u, _ = limit_move(u_prev + float(x[0]), u_prev, hi, lo, up, dn)
        return u, True, True
