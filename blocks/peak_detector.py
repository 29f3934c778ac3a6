"""Derivatives of y and ŷ after a setpoint change, their onsets and peaks, and transient metrics.

ALGORITHM.md §2–3. After each setpoint change r → r + Δr, within a detection window of the model's
settling time:

- derivatives  y′(k) = (ȳ(k) − ȳ(k−1))/Ts·sgn(Δr), ȳ the causal moving average of the last
  ``smooth_n`` samples, i.e. y′(k) = (y(k) − y(k−n))/(n·Ts)·sgn(Δr); the same for ŷ′. Smoothing
  both the same way delays both equally, so ratios and onset differences are unbiased.
- onset: the first sample whose derivative exceeds the onset threshold; n = onset(ŷ′) − onset(y′).
  With measurement noise (a non-zero noise estimate) the onset of y′ is uncertain by a sample, so
  a difference of ±1 is reported as 0.
- first peak: the first local maximum above the peak threshold, confirmed once the derivative has
  fallen below the running maximum by the prominence. Each signal's peak is taken at its own time.
- second peak: after a trough, the next local maximum of the same sign, counted when it exceeds
  ``second_peak_min`` of the first.
- thresholds are relative to |Δr| and never below ``noise_factor`` times the derivative noise,
  estimated (robust EWMA) from y′ while no transient is active — so measurement noise does not
  make peaks.
- metrics over the window: overshoot = max(sgn(Δr)(ȳ − r))/|Δr| ≥ 0 and IAE/|Δr| = Σ|r − ȳ|·Ts/|Δr|.
  ``done`` pulses at the end of the window (``complete``) or when the next change cuts it short.
- divergence: half-cycles of the error e = r − ȳ (zero crossings with hysteresis) whose extremes
  grow by ``diverge_ratio`` twice in a row, above ``diverge_min``·|Δr|, or |e| > ``runaway``·|Δr|,
  pulse ``diverging`` (once per setpoint interval). Watched over the whole interval.

A transient that starts before the previous one completed, or during which y was unusable, is
flagged not ``valid``: learning from it would read the tail of the previous transient as a peak.

Ports
-----
=========== ====== ==========================================================
input       kind   meaning
=========== ====== ==========================================================
y           real   measured output (PV)
y_status    status quality of y
yhat        real   nominal model output ŷ
sp          real   operator setpoint target (changes start transients)
=========== ====== ==========================================================

=========== ====== ==========================================================
output      kind   meaning
=========== ====== ==========================================================
yp, yhatp   real   sign-corrected derivatives y′, ŷ′ (per second)
sp_change   bool   a setpoint change was seen this scan (pulse)
active      bool   inside a detection window
valid       bool   the current transient may be learned from
onsets      bool   both onsets known this scan (pulse); see n_detected
n_detected  int    onset(ŷ′) − onset(y′) in samples
first_peak  bool   both first peaks known this scan (pulse); see y1, yhat1
y1, yhat1   real   first-peak values of y′ and ŷ′
second_peak bool   both second peaks known this scan (pulse); see y2, yhat2
y2, yhat2   real   second-peak values of y′ and ŷ′
done        bool   a transient ended this scan (pulse); see the metrics below
complete    bool   it ran the full window
direction   int    sgn(Δr) of the transient that ended (or is running)
overshoot   real   its overshoot, fraction of |Δr|
iae         real   its IAE divided by |Δr| (seconds)
diverging   bool   the error envelope is growing (pulse)
noise       real   estimated standard deviation of y′ (per second)
…_k         int    when onsets and peaks occurred, samples after the change (−1: not yet)
=========== ====== ==========================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import ClassVar

from blocks import status
from blocks.base import Inputs, Outputs, Port

_NONE = -1


@dataclass(frozen=True, slots=True)
class PeakTrack:
    """Onset and peak search of one derivative signal within a transient.

    phase: 0 before onset, 1 rising to the first peak, 2 after the first peak looking for the
    trough and the second peak, 3 done.
    """

    phase: int = 0
    onset: int = _NONE
    cand: float = -math.inf
    cand_k: int = _NONE
    peak1: float = math.nan
    peak1_k: int = _NONE
    trough: float = math.inf
    rising: bool = False
    peak2: float = math.nan
    peak2_k: int = _NONE


@dataclass(frozen=True, slots=True)
class PeakDetectorState:
    """History for the derivatives, the noise estimate and the running transient."""

    y_hist: tuple[float, ...]
    yhat_hist: tuple[float, ...]
    sp_last: float
    noise_var: float
    active: bool
    k: int
    direction: int
    dr: float
    r: float
    valid: bool
    thr_onset: float
    thr_peak: float
    prom: float
    ty: PeakTrack
    tyhat: PeakTrack
    onsets_sent: bool
    first_sent: bool
    second_sent: bool
    overshoot: float
    iae: float
    e_sign: int
    e_amp: float
    amp_prev: float
    grow_count: int
    halves: int
    diverge_sent: bool


class PeakDetector:
    """Onsets, first/second peaks and metrics of y′ and ŷ′ after each setpoint change.

    Parameters
    ----------
    ts_s : scan period in seconds.
    window_s : detection window after a setpoint change (the model's settling time).
    smooth_n : moving-average length for the derivatives (≥ 1).
    sp_change_min : smallest |Δr| that starts a transient.
    onset_threshold : onset threshold, fraction of |Δr| per second.
    peak_threshold : peak threshold, fraction of |Δr| per second.
    prominence : fall below the running maximum, as a fraction of it, that confirms a peak.
    second_peak_min : smallest second peak, as a fraction of the first.
    noise_factor : thresholds are at least this many noise standard deviations.
    noise_alpha : EWMA weight of the noise estimate.
    diverge_ratio, diverge_min, runaway : divergence rule (see the module docstring).
    """

    INPUTS: ClassVar[tuple[Port, ...]] = (
        Port("y", "real", doc="measured output"),
        Port("y_status", "status", default=status.GOOD, doc="quality of y"),
        Port("yhat", "real", doc="model output"),
        Port("sp", "real", doc="operator setpoint target"),
    )
    OUTPUTS: ClassVar[tuple[Port, ...]] = (
        Port("yp", "real", "1/s", doc="y′", diagnostic=True),
        Port("yhatp", "real", "1/s", doc="ŷ′", diagnostic=True),
        Port("sp_change", "bool", doc="setpoint change (pulse)"),
        Port("active", "bool", doc="inside a detection window", diagnostic=True),
        Port("valid", "bool", doc="transient may be learned from"),
        Port("onsets", "bool", doc="both onsets known (pulse)"),
        Port("n_detected", "int", doc="onset(ŷ′) − onset(y′)"),
        Port("first_peak", "bool", doc="both first peaks known (pulse)"),
        Port("y1", "real", "1/s", doc="first peak of y′"),
        Port("yhat1", "real", "1/s", doc="first peak of ŷ′"),
        Port("second_peak", "bool", doc="both second peaks known (pulse)"),
        Port("y2", "real", "1/s", doc="second peak of y′"),
        Port("yhat2", "real", "1/s", doc="second peak of ŷ′"),
        Port("done", "bool", doc="a transient ended (pulse)"),
        Port("complete", "bool", doc="the transient ran its full window"),
        Port("direction", "int", doc="sgn(Δr)"),
        Port("overshoot", "real", doc="overshoot / |Δr|"),
        Port("iae", "real", "s", doc="IAE / |Δr|"),
        Port("diverging", "bool", doc="error envelope growing (pulse)"),
        Port("noise", "real", "1/s", doc="estimated std of y′", diagnostic=True),
        Port("y_onset_k", "int", doc="onset of y′, samples after the change (−1: none)", diagnostic=True),
        Port("yhat_onset_k", "int", doc="onset of ŷ′, samples after the change", diagnostic=True),
        Port("y1_k", "int", doc="first peak of y′, samples after the change", diagnostic=True),
        Port("yhat1_k", "int", doc="first peak of ŷ′, samples after the change", diagnostic=True),
        Port("y2_k", "int", doc="second peak of y′, samples after the change", diagnostic=True),
        Port("yhat2_k", "int", doc="second peak of ŷ′, samples after the change", diagnostic=True),
    )
    _ALL: ClassVar[tuple[str, ...]] = tuple(p.name for p in INPUTS)
    FEEDTHROUGH: ClassVar[dict[str, tuple[str, ...]]] = dict.fromkeys((p.name for p in OUTPUTS), _ALL)

    def __init__(
        self,
        ts_s: float,
        window_s: float,
        smooth_n: int = 3,
        sp_change_min: float = 1e-6,
        onset_threshold: float = 0.001,
        peak_threshold: float = 0.002,
        prominence: float = 0.1,
        second_peak_min: float = 0.15,
        noise_factor: float = 4.0,
        noise_alpha: float = 0.05,
        diverge_ratio: float = 1.1,
        diverge_min: float = 0.05,
        runaway: float = 3.0,
    ) -> None:
        if not ts_s > 0.0:
            raise ValueError(f"ts_s must be > 0, got {ts_s}")
        if not window_s >= ts_s:
            raise ValueError(f"window_s must be ≥ ts_s, got {window_s}")
        if smooth_n < 1:
            raise ValueError(f"smooth_n must be ≥ 1, got {smooth_n}")
        self.ts_s = float(ts_s)
        self.window_n = round(window_s / ts_s)
        self.smooth_n = int(smooth_n)
        self.sp_change_min = float(sp_change_min)
        self.onset_threshold = float(onset_threshold)
        self.peak_threshold = float(peak_threshold)
        self.prominence = float(prominence)
        self.second_peak_min = float(second_peak_min)
        self.noise_factor = float(noise_factor)
        self.noise_alpha = float(noise_alpha)
        self.diverge_ratio = float(diverge_ratio)
        self.diverge_min = float(diverge_min)
        self.runaway = float(runaway)
        self._deriv_scale = 1.0 / (self.smooth_n * self.ts_s)

    def initial_state(self) -> PeakDetectorState:
        return PeakDetectorState(
            y_hist=(),
            yhat_hist=(),
            sp_last=math.nan,
            noise_var=0.0,
            active=False,
            k=0,
            direction=1,
            dr=0.0,
            r=math.nan,
            valid=False,
            thr_onset=math.inf,
            thr_peak=math.inf,
            prom=0.0,
            ty=PeakTrack(),
            tyhat=PeakTrack(),
            onsets_sent=False,
            first_sent=False,
            second_sent=False,
            overshoot=0.0,
            iae=0.0,
            e_sign=0,
            e_amp=0.0,
            amp_prev=math.nan,
            grow_count=0,
            halves=0,
            diverge_sent=False,
        )

    def step(self, state: PeakDetectorState, inputs: Inputs) -> tuple[Outputs, PeakDetectorState]:
        y = float(inputs["y"])
        yhat = float(inputs["yhat"])
        sp = float(inputs["sp"])
        y_ok = status.usable(y, int(inputs["y_status"])) and math.isfinite(yhat)
        n1 = self.smooth_n + 1
        st = state
        if y_ok:
            y_hist = (*st.y_hist, y)[-n1:]
            yhat_hist = (*st.yhat_hist, yhat)[-n1:]
        else:
            y_hist, yhat_hist = (), ()
        have = len(y_hist) == n1
        yp_raw = (y_hist[-1] - y_hist[0]) * self._deriv_scale if have else math.nan
        yhatp_raw = (yhat_hist[-1] - yhat_hist[0]) * self._deriv_scale if have else math.nan
        y_bar = sum(y_hist[1:]) / self.smooth_n if have else y

        out: Outputs = {
            "sp_change": False,
            "onsets": False,
            "first_peak": False,
            "second_peak": False,
            "done": False,
            "diverging": False,
        }
        noise_var = st.noise_var
        if not st.active and have:
            # Robust EWMA: outliers (a disturbance step, a late tail) do not inflate the estimate.
            sq = yp_raw * yp_raw
            if noise_var == 0.0 or sq < 16.0 * noise_var:
                noise_var += self.noise_alpha * (sq - noise_var) if noise_var else sq
        noise = math.sqrt(noise_var)

        sp_changed = math.isfinite(sp) and math.isfinite(st.sp_last) and abs(sp - st.sp_last) > self.sp_change_min
        if sp_changed:
            if st.active:
                out.update(self._metrics(st, complete=False))
                out["done"] = True
            dr = sp - st.sp_last
            thr_scale = abs(dr)
            st = replace(
                st,
                active=True,
                k=0,
                direction=1 if dr > 0 else -1,
                dr=abs(dr),
                r=sp,
                valid=not st.active and y_ok,
                thr_onset=max(self.onset_threshold * thr_scale, self.noise_factor * noise),
                thr_peak=max(self.peak_threshold * thr_scale, self.noise_factor * noise),
                prom=self.noise_factor * noise,
                ty=PeakTrack(),
                tyhat=PeakTrack(),
                onsets_sent=False,
                first_sent=False,
                second_sent=False,
                overshoot=0.0,
                iae=0.0,
                e_sign=1,
                e_amp=0.0,
                amp_prev=math.nan,
                grow_count=0,
                halves=0,
                diverge_sent=False,
            )
            out["sp_change"] = True
        sp_last = sp if math.isfinite(sp) else st.sp_last

        sgn = st.direction
        yp = sgn * yp_raw
        yhatp = sgn * yhatp_raw
        if st.active:
            k = st.k + 1
            valid = st.valid and y_ok
            ty, tyhat = st.ty, st.tyhat
            if have and valid:
                ty = self._track(ty, yp, k, st)
                tyhat = self._track(tyhat, yhatp, k, st)
            e_rel = sgn * (y_bar - st.r)
            overshoot = max(st.overshoot, e_rel / st.dr) if y_ok else st.overshoot
            iae = st.iae + abs(st.r - y_bar) * self.ts_s / st.dr if y_ok else st.iae
            st = replace(st, k=k, valid=valid, ty=ty, tyhat=tyhat, overshoot=overshoot, iae=iae)
            if valid and not st.onsets_sent and ty.onset != _NONE and tyhat.onset != _NONE:
                out["onsets"] = True
                st = replace(st, onsets_sent=True)
            if valid and not st.first_sent and ty.phase >= 2 and tyhat.phase >= 2:
                out["first_peak"] = True
                st = replace(st, first_sent=True)
            if valid and not st.second_sent and ty.phase >= 3 and tyhat.phase >= 3:
                out["second_peak"] = True
                st = replace(st, second_sent=True)
            if k >= self.window_n:
                out.update(self._metrics(st, complete=True))
                out["done"] = True
                st = replace(st, active=False)
        if math.isfinite(st.r) and y_ok and st.dr > 0.0:
            st, diverging = self._watch_divergence(st, sgn * (st.r - y_bar))
            out["diverging"] = diverging

        out.update(
            {
                "yp": yp,
                "yhatp": yhatp,
                "active": st.active,
                "valid": st.valid,
                "n_detected": self._onset_difference(st, noise),
                "y1": st.ty.peak1,
                "yhat1": st.tyhat.peak1,
                "y2": st.ty.peak2,
                "yhat2": st.tyhat.peak2,
                "noise": noise,
                "y_onset_k": st.ty.onset,
                "yhat_onset_k": st.tyhat.onset,
                "y1_k": st.ty.peak1_k,
                "yhat1_k": st.tyhat.peak1_k,
                "y2_k": st.ty.peak2_k,
                "yhat2_k": st.tyhat.peak2_k,
            }
        )
        out.setdefault("complete", False)
        out.setdefault("direction", st.direction)
        out.setdefault("overshoot", st.overshoot)
        out.setdefault("iae", st.iae)
        new = replace(st, y_hist=y_hist, yhat_hist=yhat_hist, sp_last=sp_last, noise_var=noise_var)
        return out, new

    @staticmethod
    def _onset_difference(st: PeakDetectorState, noise: float) -> int:
        if st.ty.onset == _NONE or st.tyhat.onset == _NONE:
            return 0
        n = st.tyhat.onset - st.ty.onset
        return 0 if noise > 0.0 and abs(n) <= 1 else n

    def _metrics(self, st: PeakDetectorState, complete: bool) -> Outputs:
        return {"complete": complete, "direction": st.direction, "overshoot": st.overshoot, "iae": st.iae}

    def _track(self, t: PeakTrack, v: float, k: int, st: PeakDetectorState) -> PeakTrack:
        if t.phase == 0:
            if v > st.thr_onset:
                t = replace(t, phase=1, onset=k)
            else:
                return t
        if t.phase == 1:
            if v > t.cand:
                return replace(t, cand=v, cand_k=k)
            if t.cand > st.thr_peak and v < t.cand - max(self.prominence * t.cand, st.prom):
                return replace(t, phase=2, peak1=t.cand, peak1_k=t.cand_k, cand=-math.inf, trough=v, rising=False)
            return t
        if t.phase == 2:
            prom = max(self.prominence * t.peak1, st.prom)
            if not t.rising:
                if v < t.trough:
                    return replace(t, trough=v)
                if v > t.trough + prom:
                    return replace(t, rising=True, cand=v, cand_k=k)
                return t
            if v > t.cand:
                return replace(t, cand=v, cand_k=k)
            if v < t.cand - prom:
                if t.cand > self.second_peak_min * t.peak1:
                    return replace(t, phase=3, peak2=t.cand, peak2_k=t.cand_k)
                return replace(t, rising=False, trough=v, cand=-math.inf)
        return t

    def _watch_divergence(self, st: PeakDetectorState, e: float) -> tuple[PeakDetectorState, bool]:
        """Track half-cycles of e = sgn(Δr)·(r − ȳ); e starts at +|Δr|."""
        dr = st.dr
        if abs(e) > self.runaway * dr and not st.diverge_sent:
            return replace(st, diverge_sent=True), True
        band = 0.5 * self.diverge_min * dr
        if (st.e_sign > 0 and e < -band) or (st.e_sign < 0 and e > band):
            prev = st.amp_prev
            grow = st.grow_count
            if st.halves >= 1:
                # The first half-cycle is the initial error itself, not an oscillation.
                if math.isfinite(prev) and st.e_amp > self.diverge_min * dr:
                    grow = grow + 1 if st.e_amp > self.diverge_ratio * prev else 0
                prev = st.e_amp
            st = replace(st, e_sign=-st.e_sign, e_amp=abs(e), amp_prev=prev, grow_count=grow, halves=st.halves + 1)
            if grow >= 2 and not st.diverge_sent:
                return replace(st, diverge_sent=True), True
            return st, False
        if abs(e) > st.e_amp:
            st = replace(st, e_amp=abs(e))
        return st, False
