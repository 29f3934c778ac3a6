"""AWO weights a, b and dead-time shift n from the detected peaks, with stop rules and a guard.

ALGORITHM.md §2–4:

- **a** (eq. 14): a_ratio = ŷ′(first peak)/y′(first peak). **b** (eq. 15, off by default):
  b_ratio = y′(second peak)/ŷ′(second peak), only in a transient where a was already in effect.
  Updates are multiplicative, each ratio clamped to [1 − max_step, 1 + max_step], and the weights
  to their bounds.
- **when an update applies**: online, inside the transient, as soon as it is known *and* the
  transient is going badly (overshoot beyond ``overshoot_limit``, or the error envelope growing) —
  this is the paper's online update that saves an unstable first transient. A transient that is
  going well gets its update *staged* at its end and applied at the next setpoint change, where
  the weighting captures new references (a weight changed in a settled loop would bump the
  output by (a_new − a_old)·Δ). This departs from ALGORITHM.md §2 ("applied as
  soon as both first peaks are seen") for a measured reason: on the paper's sim_b an online update
  inside a transient that was within the limit weakened the DMC's braking (overshoot 2.6 % → 8 %)
  and left the guard only that contaminated transient as its baseline, so the loop ended with 65 %
  more IAE than plain DMC unnoticed. Applied at the end, the transient is a clean baseline.
- **nothing to gain**: a transient that ended within ``overshoot_limit`` whose proposal would only
  lower the loop gain (a_ratio < 1, no dead-time change) stops adaptation: the overshoot is already
  acceptable (the paper's sim_b rule). A sluggish loop (a_ratio > 1) is still sped up.
- **n**: the onset difference onset(ŷ′) − onset(y′) is added to n (the plant input is delayed when
  the plant leads). A negative difference with n = 0 means the model's dead time is too *short*;
  delaying the plant input cannot fix that, so n stays and ``dead_time_hint`` reports the samples
  the model's dead time should grow by.
- **stop rules**: a transient whose ratios are within ``converge_tol`` of 1, or one that ended with
  overshoot within ``overshoot_limit`` after an update, stops adaptation (CONVERGED) until re-armed.
- **freeze**: while the loop is not in AUTO, the output is limited or the PV is bad, the running
  transient is abandoned (state FROZEN, reason given) and learning resumes at the next setpoint
  change. The operator's freeze latches until re-armed; reset restores a = b = 1, n = 0.
- **do no harm**: every update is checked against the next complete transient in the same
  direction (:meth:`WeightUpdater.worse`: overshoot acceptance first, then IAE). If it is worse,
  the weights roll back to those before the update (at the next setpoint change, or at once if the
  transient is itself beyond the overshoot limit) and adaptation freezes (ROLLED_BACK, reason
  ``worse``). Until that check, no further update is made (one unvalidated
  change at a time), and any transient — either direction — whose running overshoot exceeds the
  baseline's by ``guard_overshoot`` and the accepted limit rolls back at once; a complete
  transient of the other direction also fails the check if its IAE grew by twice ``guard_iae``.
  A growing or undamped error envelope (``diverging``) rolls back at once to the last validated
  weights (plain DMC if none).

Inputs that come from the DMC (``in_auto``, ``limited``) are read as of the same scan; they only
gate learning, never the weights of this scan.

Ports
-----
============ ====== =============================================================
input        kind   meaning
============ ====== =============================================================
(detector)          sp_change, valid, onsets, n_detected, first_peak, y1, yhat1, second_peak,
                    y2, yhat2, done, complete, direction, overshoot, iae, diverging
pv_status    status quality of the PV
in_auto      bool   loop actual mode is AUTO
limited      bool   the output is at a position limit (saturated)
adapt_enable bool   ADAPT_ENABLE (False: weights held, nothing learned)
freeze       bool   FreezeAdaptation (pulse)
reset        bool   ResetWeights (pulse)
rearm        bool   re-arm after CONVERGED / FROZEN / ROLLED_BACK (pulse)
============ ====== =============================================================

=============== ====== =========================================================
output          kind   meaning
=============== ====== =========================================================
a, b            real   weights
n               int    dead-time shift in samples
adapt_state     int    ADAPT_STATE, see ``STATES``
reason          int    why it is in that state, see ``REASONS``
update_count    int    updates applied
a_ratio         real   last measured a ratio
b_ratio         real   last measured b ratio
dead_time_hint  int    samples to add to the model's dead time (plant lags the model)
=============== ====== =========================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

from blocks import status
from blocks.base import Inputs, Outputs, Port

IDLE, WAITING, UPDATED, CONVERGED, FROZEN, ROLLED_BACK, DISABLED = range(7)
STATES: dict[int, str] = {
    IDLE: "idle",
    WAITING: "waiting-for-peak",
    UPDATED: "updated",
    CONVERGED: "converged",
    FROZEN: "frozen",
    ROLLED_BACK: "rolled-back",
    DISABLED: "disabled",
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
) = range(11)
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
}

Weights = tuple[float, float, int]


@dataclass(frozen=True, slots=True)
class PendingCheck:
    """An update waiting for the next comparable transient."""

    direction: int
    overshoot: float
    iae: float
    before: Weights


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


def replace(st: WeightUpdaterState, **changes: object) -> WeightUpdaterState:
    """Set fields of ``st`` in place and return it (the hot path must not copy the state)."""
    for name, value in changes.items():
        setattr(st, name, value)
    return st


class WeightUpdater:
    """Online adaptation of a, b, n (see the module docstring).

    Parameters
    ----------
    a_lo, a_hi, b_lo, b_hi : engineer bounds on the weights.
    max_step : largest relative change of a weight per update (a ratio is clamped to 1 ± max_step).
    b_enable : adapt b (eq. 15); off by default.
    n_enable : adapt the dead-time shift n.
    n_max : largest shift in samples (the dead-time shifter's buffer).
    converge_tol : ratios within this of 1 count as superimposed.
    overshoot_limit : accepted overshoot, fraction of |Δr|.
    guard_overshoot : allowed growth of overshoot (fraction of |Δr|) before a rollback.
    guard_iae : allowed relative growth of IAE before a rollback.
    a_init, b_init, n_init : weights at start (e.g. restored from retain).
    """

    INPUTS: ClassVar[tuple[Port, ...]] = (
        Port("sp_change", "bool", default=False),
        Port("valid", "bool", default=False),
        Port("onsets", "bool", default=False),
        Port("n_detected", "int", default=0),
        Port("first_peak", "bool", default=False),
        Port("y1", "real", "1/s", math.nan),
        Port("yhat1", "real", "1/s", math.nan),
        Port("second_peak", "bool", default=False),
        Port("y2", "real", "1/s", math.nan),
        Port("yhat2", "real", "1/s", math.nan),
        Port("done", "bool", default=False),
        Port("complete", "bool", default=False),
        Port("direction", "int", default=1),
        Port("overshoot", "real", default=0.0),
        Port("iae", "real", "s", 0.0),
        Port("diverging", "bool", default=False),
        Port("pv_status", "status", default=status.GOOD, doc="quality of the PV"),
        Port("in_auto", "bool", default=True, doc="loop in AUTO"),
        Port("limited", "bool", default=False, doc="output at a limit"),
        Port("adapt_enable", "bool", default=True, doc="ADAPT_ENABLE"),
        Port("freeze", "bool", default=False, doc="FreezeAdaptation (pulse)", pulse=True),
        Port("reset", "bool", default=False, doc="ResetWeights (pulse)", pulse=True),
        Port("rearm", "bool", default=False, doc="re-arm adaptation (pulse)", pulse=True),
    )
    OUTPUTS: ClassVar[tuple[Port, ...]] = (
        Port("a", "real", doc="gain weight"),
        Port("b", "real", doc="exponent weight"),
        Port("n", "int", doc="dead-time shift, samples"),
        Port("adapt_state", "int", doc="ADAPT_STATE", diagnostic=True),
        Port("reason", "int", doc="reason for the state", diagnostic=True),
        Port("update_count", "int", doc="updates applied", diagnostic=True),
        Port("a_ratio", "real", doc="last a ratio", diagnostic=True),
        Port("b_ratio", "real", doc="last b ratio", diagnostic=True),
        Port("dead_time_hint", "int", doc="samples to add to the model dead time", diagnostic=True),
    )
    _ALL: ClassVar[tuple[str, ...]] = tuple(p.name for p in INPUTS)
    FEEDTHROUGH: ClassVar[dict[str, tuple[str, ...]]] = dict.fromkeys((p.name for p in OUTPUTS), _ALL)

    def __init__(
        self,
        a_lo: float = 0.05,
        a_hi: float = 5.0,
        b_lo: float = 0.1,
        b_hi: float = 3.0,
        max_step: float = 0.6,
        b_enable: bool = False,
        n_enable: bool = True,
        n_max: int = 0,
        converge_tol: float = 0.05,
        overshoot_limit: float = 0.05,
        guard_overshoot: float = 0.03,
        guard_iae: float = 0.15,
        a_init: float = 1.0,
        b_init: float = 1.0,
        n_init: int = 0,
    ) -> None:
        if not 0.0 < a_lo <= a_init <= a_hi:
            raise ValueError(f"need 0 < a_lo ≤ a_init ≤ a_hi, got {a_lo}, {a_init}, {a_hi}")
        if not 0.0 < b_lo <= b_init <= b_hi:
            raise ValueError(f"need 0 < b_lo ≤ b_init ≤ b_hi, got {b_lo}, {b_init}, {b_hi}")
        if not 0.0 < max_step < 1.0:
            raise ValueError(f"max_step must be in (0, 1), got {max_step}")
        if not 0 <= n_init <= n_max:
            raise ValueError(f"need 0 ≤ n_init ≤ n_max, got {n_init}, {n_max}")
        self.a_lo, self.a_hi, self.b_lo, self.b_hi = float(a_lo), float(a_hi), float(b_lo), float(b_hi)
        self.max_step = float(max_step)
        self.b_enable = bool(b_enable)
        self.n_enable = bool(n_enable)
        self.n_max = int(n_max)
        self.converge_tol = float(converge_tol)
        self.overshoot_limit = float(overshoot_limit)
        self.guard_overshoot = float(guard_overshoot)
        self.guard_iae = float(guard_iae)
        self.init: Weights = (float(a_init), float(b_init), int(n_init))

    def initial_state(self) -> WeightUpdaterState:
        a, b, n = self.init
        return WeightUpdaterState(a=a, b=b, n=n, last_good=self.init, before_here=self.init)

    def step(self, state: WeightUpdaterState, inputs: Inputs) -> tuple[Outputs, WeightUpdaterState]:
        st = state
        if inputs["reset"]:
            st = replace(self.initial_state(), adapt_state=IDLE, reason=R_RESET, update_count=st.update_count)
            st = replace(st, a=1.0, b=1.0, n=0, last_good=(1.0, 1.0, 0), before_here=(1.0, 1.0, 0))
        if inputs["rearm"] and st.adapt_state in (CONVERGED, FROZEN, ROLLED_BACK, DISABLED):
            st = replace(st, adapt_state=IDLE, reason=R_NONE, learning=False)
        if inputs["freeze"]:
            st = replace(st, adapt_state=FROZEN, reason=R_OPERATOR, learning=False)
        if not inputs["adapt_enable"]:
            if st.adapt_state != DISABLED:
                st = replace(st, adapt_state=DISABLED, reason=R_NONE, learning=False, pending=())
            return self._outputs(st), st
        if st.adapt_state == DISABLED:
            st = replace(st, adapt_state=IDLE)
        latched = st.adapt_state in (ROLLED_BACK,) or (st.adapt_state == FROZEN and st.reason == R_OPERATOR)

        # The guard runs even when learning is stopped: a converged update may still prove harmful.
        if inputs["diverging"] and self._weights(st) != st.last_good:
            st = self._roll_back(st, st.last_good, R_DIVERGING, now=True)
            return self._outputs(st), st
        if inputs["done"]:
            st = self._transient_done(st, inputs)
            latched = latched or st.adapt_state == ROLLED_BACK
        elif st.pending and st.measured:
            # Early warning: the transient after an unvalidated update is already worse.
            chk = st.pending[0]
            running = float(inputs["overshoot"])
            if running > self.overshoot_limit and running > chk.overshoot + self.guard_overshoot:
                st = self._roll_back(st, chk.before, R_WORSE, now=True)
                return self._outputs(st), st

        inhibit = R_NONE
        if not inputs["in_auto"]:
            inhibit = R_NOT_AUTO
        elif status.is_bad(int(inputs["pv_status"])):
            inhibit = R_PV_BAD
        elif inputs["limited"]:
            inhibit = R_LIMITED

        if inputs["sp_change"] and st.staged is not None:
            a, b, n = st.staged
            st = replace(st, a=a, b=b, n=n, staged=None)
        if inputs["sp_change"] and not latched:
            learning = (
                bool(inputs["valid"]) and st.adapt_state != CONVERGED and inhibit == R_NONE and not st.pending
            )
            measuring = bool(inputs["valid"]) and inhibit == R_NONE
            st = replace(
                st,
                learning=learning,
                measured=measuring,
                updated_here=False,
                proposal=None,
                online=False,
                before_here=self._weights(st),
                a_in_effect=st.ever_updated,
                ratios_ok=True,
                peak_seen=False,
                adapt_state=WAITING if learning else st.adapt_state,
                reason=R_NONE if learning else st.reason,
            )
        if inhibit != R_NONE and (st.learning or st.measured or inputs["sp_change"]) and not latched:
            st = replace(st, learning=False, measured=False, adapt_state=FROZEN, reason=inhibit)
        elif (
            inhibit == R_NONE and st.adapt_state == FROZEN and st.reason in (R_NOT_AUTO, R_LIMITED, R_PV_BAD)
        ):
            st = replace(st, adapt_state=IDLE, reason=R_NONE)

        if st.measured:
            st = self._learn(st, inputs)
        return self._outputs(st), st

    # --- the running transient -------------------------------------------------------------

    def _learn(self, st: WeightUpdaterState, inputs: Inputs) -> WeightUpdaterState:
        if not (inputs["onsets"] or inputs["first_peak"] or inputs["second_peak"]):
            # Most scans of a transient: nothing new measured, only the "going badly" test.
            going_badly = float(inputs["overshoot"]) > self.overshoot_limit or inputs["diverging"]
            if st.learning and st.proposal is not None and not st.online and going_badly:
                st.online = True
                return self._apply(st, now=True)
            return st
        a, b, n = st.proposal if st.proposal is not None else self._weights(st)
        hint = st.dead_time_hint
        ratios_ok = st.ratios_ok
        a_ratio, b_ratio = st.a_ratio, st.b_ratio
        if inputs["onsets"] and self.n_enable:
            dn = int(inputs["n_detected"])
            if dn != 0:
                ratios_ok = False
                if dn < 0 and n + dn < 0:
                    hint = -(n + dn)
                n = min(max(n + dn, 0), self.n_max)
        if inputs["first_peak"]:
            st = replace(st, peak_seen=True)
            y1 = float(inputs["y1"])
            yhat1 = float(inputs["yhat1"])
            if y1 > 0.0 and yhat1 > 0.0:
                a_ratio = yhat1 / y1
                if abs(a_ratio - 1.0) > self.converge_tol:
                    ratios_ok = False
                    a = self._clamp(a * self._limit_ratio(a_ratio), self.a_lo, self.a_hi)
        if inputs["second_peak"] and self.b_enable:
            y2 = float(inputs["y2"])
            yhat2 = float(inputs["yhat2"])
            if y2 > 0.0 and yhat2 > 0.0 and (st.a_in_effect or st.updated_here):
                b_ratio = y2 / yhat2
                if abs(b_ratio - 1.0) > self.converge_tol:
                    ratios_ok = False
                    b = self._clamp(b * self._limit_ratio(b_ratio), self.b_lo, self.b_hi)
        proposal = (a, b, n) if (a, b, n) != self._weights(st) else None
        st = replace(
            st,
            dead_time_hint=hint,
            ratios_ok=ratios_ok,
            a_ratio=a_ratio,
            b_ratio=b_ratio,
            proposal=proposal if st.learning else None,
        )
        if not st.learning or st.proposal is None:
            return st
        going_badly = float(inputs["overshoot"]) > self.overshoot_limit or bool(inputs["diverging"])
        if st.online or going_badly:
            st = self._apply(replace(st, online=True), now=True)
        return st

    def _apply(self, st: WeightUpdaterState, now: bool) -> WeightUpdaterState:
        if st.proposal is None:
            return st
        a, b, n = st.proposal if now else (st.a, st.b, st.n)
        return replace(
            st,
            a=a,
            b=b,
            n=n,
            staged=None if now else st.proposal,
            proposal=None,
            updated_here=True,
            ever_updated=True,
            update_count=st.update_count + 1,
            adapt_state=UPDATED,
            reason=R_NONE,
        )

    def _transient_done(self, st: WeightUpdaterState, inputs: Inputs) -> WeightUpdaterState:
        complete = bool(inputs["complete"])
        direction = int(inputs["direction"])
        overshoot = float(inputs["overshoot"])
        iae = float(inputs["iae"])
        if not st.measured:
            return replace(st, learning=False, proposal=None)
        if st.learning and st.proposal is not None:
            a_new, _, n_new = st.proposal
            lowers_only = a_new <= st.a and n_new == st.n
            if complete and overshoot <= self.overshoot_limit and lowers_only:
                st = replace(st, proposal=None, learning=False, measured=False)
                return replace(st, adapt_state=CONVERGED, reason=R_OVERSHOOT_OK)
            # Staged for the next setpoint change: this transient stays the guard's clean baseline.
            st = self._apply(st, now=False)
        pending = st.pending
        if complete and pending:
            same = [i for i, chk in enumerate(pending) if chk.direction == direction]
            # A rollback waits for the next setpoint change unless this transient is itself bad.
            now = overshoot > self.overshoot_limit
            if same:
                # The oldest pending update of this direction, checked against this transient.
                chk = pending[same[0]]
                if self.worse(chk.overshoot, chk.iae, overshoot, iae, self.guard_iae):
                    return self._roll_back(st, chk.before, R_WORSE, now=now)
                pending = pending[: same[0]] + pending[same[0] + 1 :]
            elif self.worse(pending[0].overshoot, pending[0].iae, overshoot, iae, 2.0 * self.guard_iae):
                # The other direction is not a like-for-like comparison: only gross harm counts.
                return self._roll_back(st, pending[0].before, R_WORSE, now=now)
        if complete and st.updated_here:
            pending = (*pending, PendingCheck(direction, overshoot, iae, st.before_here))
        last_good = pending[0].before if pending else self._weights(st)
        st = replace(st, pending=pending, last_good=last_good, learning=False, measured=False, proposal=None)
        if st.adapt_state == CONVERGED:
            return st
        if complete and st.ratios_ok and not st.updated_here and st.peak_seen:
            return replace(st, adapt_state=CONVERGED, reason=R_SUPERIMPOSED)
        if complete and (st.a_in_effect or st.online) and overshoot <= self.overshoot_limit:
            return replace(st, adapt_state=CONVERGED, reason=R_OVERSHOOT_OK)
        if st.adapt_state in (WAITING, UPDATED):
            reason = R_DEAD_TIME_SHORT if st.dead_time_hint > 0 else R_NONE
            return replace(st, adapt_state=IDLE, reason=reason)
        return st

    # --- helpers ---------------------------------------------------------------------------

    def _roll_back(self, st: WeightUpdaterState, to: Weights, reason: int, now: bool) -> WeightUpdaterState:
        a, b, n = to if now else (st.a, st.b, st.n)
        return replace(
            st,
            a=a,
            b=b,
            n=n,
            staged=None if now else to,
            proposal=None,
            adapt_state=ROLLED_BACK,
            reason=reason,
            learning=False,
            measured=False,
            pending=(),
            last_good=to,
        )

    def worse(
        self, os_before: float, iae_before: float, os_after: float, iae_after: float, iae_tol: float
    ) -> bool:
        """Is the transient after an update worse than the one before? Overshoot acceptance first.

        Worse when the overshoot grew by ``guard_overshoot`` to beyond ``overshoot_limit``; or, when
        the transient before was within the limit, when the IAE grew by more than ``iae_tol``. A
        transient brought from outside the accepted overshoot to inside it is better — the
        operator's limit asks for that trade — unless its IAE more than doubled.
        """
        limit = self.overshoot_limit
        if os_after > limit and os_after > os_before + self.guard_overshoot:
            return True
        if os_before > limit and os_after <= limit:
            return iae_after > 2.0 * iae_before
        return iae_after > iae_before * (1.0 + iae_tol)

    def _limit_ratio(self, ratio: float) -> float:
        return self._clamp(ratio, 1.0 - self.max_step, 1.0 + self.max_step)

    @staticmethod
    def _clamp(x: float, lo: float, hi: float) -> float:
        return lo if x < lo else hi if x > hi else x

    @staticmethod
    def _weights(st: WeightUpdaterState) -> Weights:
        return (st.a, st.b, st.n)

    @staticmethod
    def _outputs(st: WeightUpdaterState) -> Outputs:
        return {
            "a": st.a,
            "b": st.b,
            "n": st.n,
            "adapt_state": st.adapt_state,
            "reason": st.reason,
            "update_count": st.update_count,
            "a_ratio": st.a_ratio,
            "b_ratio": st.b_ratio,
            "dead_time_hint": st.dead_time_hint,
        }
