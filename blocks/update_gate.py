"""Do no harm before acting: whether a proposed update may be applied, online or staged.

The weight updater asks this gate at its two update points (ALGORITHM.md §2–3, "do no harm"):

- **online**, inside a transient that is going badly. The update applies now only if it can
  still help this transient: the predictive check's forecast with the candidate from this scan
  on must beat the forecast without it. An update that comes too late to cut the overshoot would
  only slow the return and cost IAE: it is kept for the staged decision instead. Where the
  transient so far identifies no model (a ramp: gain and time constant not yet separable; or a
  loop not at rest at the change), only the gain part of an update that lowers the loop gain is
  applied, as the paper's online update is — an unstable first transient cannot wait — and the
  reactive guard stands behind it; a dead-time shift is left to a later transient, and any
  other update waits for the transient's end.
- **staged**, at the end of a transient: the next transient must be forecast better with the
  candidate than without it, and (``confirm``) the next complete transient, run with the same
  weights, must find an update that agrees — same side of the current a, within
  ``AGREE_RATIO``, n within a sample. One transient is one sample of a plant that may not be
  linear: a valve's dead zone slows the transients one way and not the other, and an update
  learned from one direction then only slows the other.

Before either, the **consistency test**: an update that raises the loop gain (a up) while the
transient overshoots beyond the accepted limit contradicts its own evidence — the slopes say "too
slow" while the loop says "too fast", so the mismatch is not one a and n can express (a higher-
order plant behind a first-order model) — and is declined.

A declined update leaves the weights as they are and says so: ADAPT_STATE ``declined`` with the
reason (``R_CONTRADICTORY``, ``R_FORECAST_WORSE`` or ``R_UNPREDICTABLE``), the count of declines,
and the forecast IAE ratio. Learning resumes with the next setpoint change; the reactive guard
(:mod:`blocks.update_guard`) stays the last line for what is applied. Without a predictive check
(``None``), only the consistency test applies.
"""

from __future__ import annotations

import math

from blocks.adapt_state import (
    DECLINED,
    IDLE,
    R_CONTRADICTORY,
    R_FORECAST_WORSE,
    R_INCONSISTENT,
    R_UNCONFIRMED,
    R_UNPREDICTABLE,
    Weights,
    WeightUpdaterState,
    replace,
)
from blocks.base import Inputs
from blocks.predictive_check import APPLY, DECLINE, PredictiveCheck, Verdict


class UpdateGate:
    """The consistency test and the predictive check, on the weight updater's state (in place).

    Parameters
    ----------
    check : the predictive check, or None (consistency test only).
    overshoot_limit : accepted overshoot, fraction of |Δr|.
    ts_s : scan period (the live model's dead time is reported in seconds).
    confirm : a staged update needs the next complete transient to agree.
    """

    __slots__ = ("check", "confirm", "overshoot_limit", "ts_s")

    AGREE_RATIO = 1.3
    """Two proposals agree when their a lie on the same side of the current a, within this ratio of
    each other, and their n within one sample."""

    def __init__(
        self, check: PredictiveCheck | None, overshoot_limit: float, ts_s: float, confirm: bool = False
    ) -> None:
        self.check = check
        self.overshoot_limit = overshoot_limit
        self.ts_s = ts_s
        self.confirm = confirm

    def record(self, st: WeightUpdaterState, inputs: Inputs) -> None:
        """This scan into the transient record (every scan; four stores)."""
        if self.check is None:
            return
        rec = st.record
        if rec is None:
            rec = st.record = self.check.new_record()
        rec.push(float(inputs["u"]), float(inputs["pv"]), float(inputs["sp"]), float(inputs["mv_prev"]))

    def mark_start(self, st: WeightUpdaterState) -> None:
        if st.record is not None:
            st.record.mark_start()
        st.judged = None

    def online(self, st: WeightUpdaterState, inputs: Inputs) -> bool:
        """May the proposal be applied now, inside the transient? (False: decided at its end.)"""
        proposal = st.proposal
        if proposal is None or proposal == st.judged:
            return False
        overshoot = float(inputs["overshoot"])
        if self._contradictory(st, overshoot):
            self._decline(st, R_CONTRADICTORY)
            return False
        if self.check is None:
            return True
        st.judged = proposal
        verdict = self._judge(st, inputs, online=True)
        if verdict is None:
            # Too little of the transient to identify a model (a ramp so far), or a loop that was
            # not at rest: a transient going badly is all the evidence there is. A lower loop gain
            # is the safe side of that evidence (and an unstable first transient cannot wait); a
            # dead-time shift is not — the onsets of a higher-order plant mislead it — so only the
            # gain part applies now; a later transient proposes the shift again, and it is judged
            # then, with a model.
            if proposal[0] >= st.a:
                return False
            st.proposal = (proposal[0], proposal[1], st.n)
            return True
        return verdict.kind == APPLY

    def staged(self, st: WeightUpdaterState, inputs: Inputs) -> bool:
        """May the proposal be staged for the next setpoint change? Declines it (and says why) if not."""
        if self._contradictory(st, float(inputs["overshoot"])):
            self._decline(st, R_CONTRADICTORY)
            return False
        if self.check is None:
            return True
        verdict = self._judge(st, inputs, online=False)
        if verdict is None:
            self._decline(st, R_UNPREDICTABLE)
            return False
        if verdict.kind == DECLINE:
            self._decline(st, R_FORECAST_WORSE)
            return False
        return True

    def confirmed(self, st: WeightUpdaterState) -> bool:
        """Is the staged proposal confirmed? The first one waits (R_UNCONFIRMED) for the next
        complete transient; one that disagrees with it is declined (R_INCONSISTENT)."""
        if not self.confirm:
            return True
        first, new = st.unconfirmed, st.proposal
        assert new is not None
        if first is None:
            replace(st, unconfirmed=new, proposal=None, adapt_state=IDLE, reason=R_UNCONFIRMED)
            return False
        st.unconfirmed = None
        if self._agree(st, first, new):
            return True
        self._decline(st, R_INCONSISTENT)
        return False

    def _agree(self, st: WeightUpdaterState, first: Weights, new: Weights) -> bool:
        a0 = st.a
        side = (first[0] > a0) == (new[0] > a0) and (first[0] < a0) == (new[0] < a0)
        ratio = max(first[0], new[0]) / min(first[0], new[0])
        return side and ratio <= self.AGREE_RATIO and abs(first[2] - new[2]) <= 1

    def identify(self, st: WeightUpdaterState) -> None:
        """The live model suggestion from a complete transient that was not judged."""
        if self.check is None or st.record is None:
            return
        self._keep_fit(st, self.check.identify(st.record))

    def _contradictory(self, st: WeightUpdaterState, overshoot: float) -> bool:
        proposal = st.proposal
        return proposal is not None and proposal[0] > st.a and overshoot > self.overshoot_limit

    def _judge(self, st: WeightUpdaterState, inputs: Inputs, online: bool) -> Verdict | None:
        """The check's verdict (None: unpredictable), with its evidence kept for the tags."""
        assert self.check is not None and st.proposal is not None
        if st.record is None:
            return None
        limits = (
            float(inputs["out_hi_lim"]),
            float(inputs["out_lo_lim"]),
            float(inputs["out_rate_up"]),
            float(inputs["out_rate_dn"]),
        )
        # A transient cut short ends on the scan of the next change: that scan is not its own.
        cut_short = not online and not bool(inputs["complete"])
        verdict = self.check.judge(st.record, (st.a, st.b, st.n), st.proposal, online, limits, cut_short)
        self._keep_fit(st, verdict)
        if verdict.current is not None and verdict.candidate is not None and verdict.current.iae > 0.0:
            st.forecast_ratio = verdict.candidate.iae / verdict.current.iae
        return verdict if verdict.current is not None else None

    def _keep_fit(self, st: WeightUpdaterState, verdict: Verdict) -> None:
        fit = verdict.fit
        if fit is None or not math.isfinite(verdict.nrmse):
            return
        st.model_k = fit.k
        st.model_tau_s = fit.tau_s(self.ts_s)
        st.model_theta_s = fit.d * self.ts_s
        st.model_nrmse = verdict.nrmse

    @staticmethod
    def _decline(st: WeightUpdaterState, reason: int) -> None:
        replace(
            st,
            proposal=None,
            unconfirmed=None,
            learning=False,
            adapt_state=DECLINED,
            reason=reason,
            declined_count=st.declined_count + 1,
        )
