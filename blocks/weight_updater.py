"""AWO weights a, b and dead-time shift n from the detected peaks, with stop rules and a guard.

ALGORITHM.md §2–4. The block is a state machine (``STATES``, with a ``REASONS`` code) over three
helpers: :mod:`blocks.weight_estimator` turns a transient's onsets and peaks into a proposal
(eqs. 14–15, the onset difference), :mod:`blocks.update_gate` decides *before* an update whether
the evidence supports it (the consistency test and the predictive check of
:mod:`blocks.predictive_check`), and :mod:`blocks.update_guard` judges every applied update by the
next comparable transient. This module decides when a proposal is put to the gate and when
adaptation stops.

- **when an update applies**: online, inside the transient, when the transient is going badly
  (overshoot beyond ``overshoot_limit``, or the error envelope growing) *and* the gate finds it
  can still help — this is the paper's online update that saves an unstable first transient; one
  that comes too late to cut the overshoot is not applied then. Otherwise the update is put to
  the gate at the transient's end, *staged* there (once the next transient confirms it) and
  applied at the next setpoint change, where
  the weighting captures new references (a weight changed in a settled loop would bump the
  output by (a_new − a_old)·Δ). This departs from ALGORITHM.md §2 ("applied as
  soon as both first peaks are seen") for a measured reason: on the paper's sim_b an online update
  inside a transient that was within the limit weakened the DMC's braking (overshoot 2.6 % → 8 %)
  and left the guard only that contaminated transient as its baseline, so the loop ended with 65 %
  more IAE than plain DMC unnoticed. Applied at the end, the transient is a clean baseline.
- **nothing to gain**: a transient that ended within ``overshoot_limit`` whose proposal would only
  lower the loop gain (a_ratio < 1, no dead-time change) stops adaptation: the overshoot is already
  acceptable (the paper's sim_b rule). A sluggish loop (a_ratio > 1) is still sped up.
- **n**: a model dead time that is too *short* cannot be fixed by delaying the plant input; n
  stays and ``dead_time_hint`` reports the samples the model's dead time should grow by.
- **stop rules**: a transient whose ratios are within ``converge_tol`` of 1, or one that ended with
  overshoot within ``overshoot_limit`` after an update, stops adaptation (CONVERGED) until re-armed.
- **freeze**: while the loop is not in AUTO, the output is limited or the PV is bad, the running
  transient is abandoned (state FROZEN, reason given) and learning resumes at the next setpoint
  change. The operator's freeze latches until re-armed; reset restores a = b = 1, n = 0.
- **declined**: an update the gate refuses is not made: ADAPT_STATE ``declined`` with the reason
  (contradictory evidence, forecast no better, no model reproduces the transient, two transients
  disagree); the next setpoint change learns again.
- **do no harm** after the fact: until an update has been judged, no further update is made (one
  unvalidated change at a time). A worse transient (:meth:`WeightUpdater.worse`) rolls the weights back to
  those before the update — at the next setpoint change, or at once if the transient is itself
  beyond the overshoot limit or its running overshoot already shows the harm — and latches
  ROLLED_BACK, reason ``worse``. A growing or undamped error envelope (``diverging``) rolls back at
  once to the last validated weights (plain DMC if none).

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
u, pv, sp    real   DMC output, PV, working setpoint (the predictive check's record)
mv_prev      real   the plant output of the previous scan (a next-scan output of the limiter)
out_*        real   OUT_HI_LIM, OUT_LO_LIM, OUT_RATE_UP, OUT_RATE_DN (the forecast's limits)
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
declined_count  int    updates the gate declined
forecast_ratio  real   forecast IAE with / without the last candidate judged
model_*         real   model_k, model_tau_s, model_theta_s, model_nrmse: the FOPDT identified from
                       the last transient judged or completed (NaN before the first)
=============== ====== =========================================================
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import ClassVar

from blocks import status
from blocks.adapt_batch import AdaptBatch, WeightUpdaterBatch
from blocks.adapt_state import (
    CONVERGED,
    DECLINED,
    DISABLED,
    FROZEN,
    IDLE,
    R_CONTRADICTORY,
    R_DEAD_TIME_SHORT,
    R_DIVERGING,
    R_FORECAST_WORSE,
    R_LIMITED,
    R_NONE,
    R_NOT_AUTO,
    R_OPERATOR,
    R_OVERSHOOT_OK,
    R_PV_BAD,
    R_RESET,
    R_SUPERIMPOSED,
    R_UNPREDICTABLE,
    R_WORSE,
    REASONS,
    ROLLED_BACK,
    STATES,
    UPDATED,
    WAITING,
    PendingCheck,
    Weights,
    WeightUpdaterState,
    replace,
)
from blocks.base import Inputs, Outputs, Port
from blocks.predictive_check import PredictiveCheck
from blocks.update_gate import UpdateGate
from blocks.update_guard import UpdateGuard
from blocks.weight_estimator import WeightEstimator

__all__ = [
    "CONVERGED",
    "DECLINED",
    "DISABLED",
    "FROZEN",
    "IDLE",
    "REASONS",
    "ROLLED_BACK",
    "R_CONTRADICTORY",
    "R_DEAD_TIME_SHORT",
    "R_DIVERGING",
    "R_FORECAST_WORSE",
    "R_LIMITED",
    "R_NONE",
    "R_NOT_AUTO",
    "R_OPERATOR",
    "R_OVERSHOOT_OK",
    "R_PV_BAD",
    "R_RESET",
    "R_SUPERIMPOSED",
    "R_UNPREDICTABLE",
    "R_WORSE",
    "STATES",
    "UPDATED",
    "WAITING",
    "PendingCheck",
    "WeightUpdater",
    "WeightUpdaterState",
    "Weights",
    "replace",
]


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
    check : the predictive check (:mod:`blocks.predictive_check`); None: consistency test only.
    ts_s : scan period (the identified dead time is reported in seconds).
    confirm : a staged update waits for the next complete transient to agree (the loop template
        turns this on: ``AwoConfig.confirm``).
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
        Port("u", "real", default=0.0, doc="DMC output (the predictive check's record)"),
        Port("pv", "real", default=0.0, doc="PV (the predictive check's record)"),
        Port("sp", "real", default=0.0, doc="working setpoint (the predictive check's record)"),
        Port("mv_prev", "real", default=0.0, doc="plant output of the previous scan"),
        Port("out_hi_lim", "real", default=math.inf, doc="OUT_HI_LIM, plant units"),
        Port("out_lo_lim", "real", default=-math.inf, doc="OUT_LO_LIM, plant units"),
        Port("out_rate_up", "real", "1/s", 0.0, "OUT_RATE_UP, 0 = none"),
        Port("out_rate_dn", "real", "1/s", 0.0, "OUT_RATE_DN, 0 = none"),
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
        Port("declined_count", "int", doc="updates declined", diagnostic=True),
        Port("forecast_ratio", "real", doc="forecast IAE with / without the last candidate", diagnostic=True),
        Port("model_k", "real", doc="identified plant gain, last transient", diagnostic=True),
        Port("model_tau_s", "real", "s", doc="identified time constant", diagnostic=True),
        Port("model_theta_s", "real", "s", doc="identified dead time", diagnostic=True),
        Port("model_nrmse", "real", doc="identified model's RMS error / PV spread", diagnostic=True),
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
        check: PredictiveCheck | None = None,
        ts_s: float = 1.0,
        confirm: bool = False,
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
        self._estimator = WeightEstimator(
            self.a_lo,
            self.a_hi,
            self.b_lo,
            self.b_hi,
            self.max_step,
            self.b_enable,
            self.n_enable,
            self.n_max,
            self.converge_tol,
        )
        self._guard = UpdateGuard(self.overshoot_limit, self.guard_overshoot, self.guard_iae)
        self._gate = UpdateGate(check, self.overshoot_limit, float(ts_s), bool(confirm))
        self.init: Weights = (float(a_init), float(b_init), int(n_init))
        self._batch = AdaptBatch(
            self.step, self._outputs, check.record_size if check else 0, self.overshoot_limit, self.OUTPUTS
        )

    def initial_state(self) -> WeightUpdaterState:
        a, b, n = self.init
        return WeightUpdaterState(a=a, b=b, n=n, last_good=self.init, before_here=self.init)

    def step(self, state: WeightUpdaterState, inputs: Inputs) -> tuple[Outputs, WeightUpdaterState]:
        # Every scan of every loop: the operator's pulses, the guard and a setpoint change sit behind
        # a test, so a scan with nothing new calls only _learn (inside a transient) and _outputs.
        st = state
        if inputs["reset"] or inputs["rearm"] or inputs["freeze"]:
            st = self._command(st, inputs)
        if not inputs["adapt_enable"]:
            return self._disable(st)
        self._gate.record(st, inputs)
        if st.adapt_state == DISABLED:
            st = replace(st, adapt_state=IDLE)
        latched = st.adapt_state == ROLLED_BACK or (st.adapt_state == FROZEN and st.reason == R_OPERATOR)

        # The guard runs even when learning is stopped: a converged update may still prove harmful.
        # Its early warning needs an overshoot beyond the accepted limit, so that is tested here.
        guard_due = (
            inputs["diverging"]
            or inputs["done"]
            or (st.pending and st.measured and float(inputs["overshoot"]) > self.overshoot_limit)
        )
        if guard_due and self._guard_scan(st, inputs):
            return self._outputs(st), st
        latched = latched or st.adapt_state == ROLLED_BACK

        inhibit = R_NONE
        if not inputs["in_auto"]:
            inhibit = R_NOT_AUTO
        elif status.is_bad(int(inputs["pv_status"])):
            inhibit = R_PV_BAD
        elif inputs["limited"]:
            inhibit = R_LIMITED

        if inputs["sp_change"]:
            st = self._setpoint_change(st, bool(inputs["valid"]), inhibit, latched)
        if inhibit != R_NONE and (st.learning or st.measured or inputs["sp_change"]) and not latched:
            st = replace(st, learning=False, measured=False, adapt_state=FROZEN, reason=inhibit)
        elif (
            inhibit == R_NONE and st.adapt_state == FROZEN and st.reason in (R_NOT_AUTO, R_LIMITED, R_PV_BAD)
        ):
            st = replace(st, adapt_state=IDLE, reason=R_NONE)

        if st.measured:
            st = self._learn(st, inputs)
        return self._outputs(st), st

    # --- a batch of cases (blocks.batch, blocks.adapt_batch) -----------------------------------

    def batch_state(self, states: Sequence[WeightUpdaterState]) -> WeightUpdaterBatch:
        return self._batch.batch_state(states)

    def case_states(self, state: WeightUpdaterBatch) -> list[WeightUpdaterState]:
        return self._batch.case_states(state)

    def step_batch(self, state: WeightUpdaterBatch, inputs: Inputs) -> tuple[Outputs, WeightUpdaterBatch]:
        """:meth:`step` for every case: the scans with nothing new as arrays, the others one by one."""
        return self._batch.step_batch(state, inputs)

    # --- the operator -------------------------------------------------------------------------

    def _command(self, st: WeightUpdaterState, inputs: Inputs) -> WeightUpdaterState:
        """The operator's pulses, in this order: reset (a = b = 1, n = 0), re-arm, freeze."""
        if inputs["reset"]:
            st = replace(self.initial_state(), adapt_state=IDLE, reason=R_RESET, update_count=st.update_count)
            st = replace(st, a=1.0, b=1.0, n=0, last_good=(1.0, 1.0, 0), before_here=(1.0, 1.0, 0))
        if inputs["rearm"] and st.adapt_state in (CONVERGED, FROZEN, ROLLED_BACK, DISABLED):
            st = replace(st, adapt_state=IDLE, reason=R_NONE, learning=False)
        if inputs["freeze"]:
            st = replace(st, adapt_state=FROZEN, reason=R_OPERATOR, learning=False)
        return st

    def _disable(self, st: WeightUpdaterState) -> tuple[Outputs, WeightUpdaterState]:
        """ADAPT_ENABLE off: weights held, nothing learned, nothing pending."""
        if st.adapt_state != DISABLED:
            st = replace(st, adapt_state=DISABLED, reason=R_NONE, learning=False, pending=())
        return self._outputs(st), st

    # --- the running transient -------------------------------------------------------------

    def _setpoint_change(
        self, st: WeightUpdaterState, valid: bool, inhibit: int, latched: bool
    ) -> WeightUpdaterState:
        """A staged update takes effect; unless latched, the new transient is measured and learned from.

        It is learned from only when valid, not inhibited, not converged and with no update pending
        (one unvalidated change at a time); it is measured for the guard whenever valid and not
        inhibited.
        """
        if st.staged is not None:
            a, b, n = st.staged
            st = replace(st, a=a, b=b, n=n, staged=None)
        self._gate.mark_start(st)
        if st.adapt_state == CONVERGED:
            st.unconfirmed = None
        if latched:
            return st
        learning = valid and st.adapt_state != CONVERGED and inhibit == R_NONE and not st.pending
        return replace(
            st,
            learning=learning,
            measured=valid and inhibit == R_NONE,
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

    def _learn(self, st: WeightUpdaterState, inputs: Inputs) -> WeightUpdaterState:
        """A scan of a measured transient: new evidence revises the proposal.

        A proposal applies online when the transient is going badly (overshoot beyond the limit,
        or the error envelope growing) and the gate lets it (:meth:`UpdateGate.online`: it can
        still help); otherwise it is decided when the transient ends.
        """
        if inputs["onsets"] or inputs["first_peak"] or inputs["second_peak"]:
            self._estimator.propose(st, inputs)
        if not st.learning or st.proposal is None or st.proposal == st.judged:
            return st
        # Most scans of a transient end here or at the "going badly" test.
        going_badly = float(inputs["overshoot"]) > self.overshoot_limit or bool(inputs["diverging"])
        if going_badly and self._gate.online(st, inputs):
            st.online = True
            return self._apply(st, now=True)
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
        """A transient ended: its proposal is staged, the guard judges it, then the stop rules."""
        if not st.measured:
            return replace(st, learning=False, proposal=None)
        complete = bool(inputs["complete"])
        overshoot = float(inputs["overshoot"])
        if st.learning and st.proposal is not None:
            a_new, _, n_new = st.proposal
            if complete and overshoot <= self.overshoot_limit and a_new <= st.a and n_new == st.n:
                # Nothing to gain: the overshoot is acceptable and the proposal only lowers the gain.
                st = replace(st, proposal=None, unconfirmed=None, learning=False, measured=False)
                return replace(st, adapt_state=CONVERGED, reason=R_OVERSHOOT_OK)
            # Staged for the next setpoint change: this transient stays the guard's clean baseline.
            if self._gate.staged(st, inputs) and self._gate.confirmed(st):
                st = self._apply(st, now=False)
        elif complete:
            # A complete transient that found nothing to change does not confirm an update.
            st.unconfirmed = None
            self._gate.identify(st)
        if complete and self._guard.judge(st, int(inputs["direction"]), overshoot, float(inputs["iae"])):
            return st
        last_good = st.pending[0].before if st.pending else self._weights(st)
        st = replace(st, last_good=last_good, learning=False, measured=False, proposal=None)
        return self._stop_rules(st, complete, overshoot)

    def _stop_rules(self, st: WeightUpdaterState, complete: bool, overshoot: float) -> WeightUpdaterState:
        """After a transient: CONVERGED when y′ and ŷ′ superimpose or an adapted loop's overshoot is
        acceptable; back to IDLE otherwise (with the dead-time hint as the reason, if any)."""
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

    # --- the guard ---------------------------------------------------------------------------

    def _guard_scan(self, st: WeightUpdaterState, inputs: Inputs) -> bool:
        """Do no harm, within the scan; True if it rolled back at once (nothing more this scan).

        A growing error envelope returns to the last validated weights; a transient that has ended
        goes to :meth:`_transient_done`; a running one after an unvalidated update is checked early.
        ``st`` is updated in place, as everywhere in this block.
        """
        if inputs["diverging"] and self._weights(st) != st.last_good:
            self._guard.roll_back(st, st.last_good, R_DIVERGING, now=True)
            return True
        if inputs["done"]:
            self._transient_done(st, inputs)
            return False
        return bool(st.pending and st.measured) and self._guard.early_warning(st, float(inputs["overshoot"]))

    def worse(
        self, os_before: float, iae_before: float, os_after: float, iae_after: float, iae_tol: float
    ) -> bool:
        """Is the transient after an update worse than the one before? See :meth:`UpdateGuard.worse`."""
        return self._guard.worse(os_before, iae_before, os_after, iae_after, iae_tol)

    # --- helpers ---------------------------------------------------------------------------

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
            "declined_count": st.declined_count,
            "forecast_ratio": st.forecast_ratio,
            "model_k": st.model_k,
            "model_tau_s": st.model_tau_s,
            "model_theta_s": st.model_theta_s,
            "model_nrmse": st.model_nrmse,
        }
