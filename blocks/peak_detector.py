"""Derivatives of y and ŷ after a setpoint change, their onsets and peaks, and transient metrics.

ALGORITHM.md §2–3. After each setpoint change r → r + Δr, within a detection window of the model's
settling time:

- derivatives  y′(k) = (ȳ(k) − ȳ(k−1))/Ts·sgn(Δr), ȳ the causal moving average of the last
  ``smooth_n`` samples, i.e. y′(k) = (y(k) − y(k−n))/(n·Ts)·sgn(Δr); the same for ŷ′. Smoothing
  both the same way delays both equally, so ratios and onset differences are unbiased.
- onset: the first sample whose derivative exceeds the onset threshold; n = onset(ŷ′) − onset(y′).
  With measurement noise (a non-zero noise estimate) the onset of y′ is uncertain by a sample, so
  a difference of ±1 is reported as 0.
- peaks (:mod:`blocks.peak_search`): the first peak is the first local maximum above the peak
  threshold, confirmed once the derivative has fallen below it by the prominence; the second, after
  a trough, the next local maximum of the same sign, counted when it exceeds ``second_peak_min`` of
  the first and comes within the first ``second_peak_window`` (fraction) of the window — a
  disturbance late in the interval is not a second peak. Each signal's peak is taken at its own time.
- thresholds are relative to |Δr| and never below ``noise_factor`` times the derivative noise,
  estimated (robust EWMA) from y′ while no transient is active — so measurement noise does not
  make peaks.
- metrics over the window: overshoot = max(sgn(Δr)(ȳ − r))/|Δr| ≥ 0 and IAE/|Δr| = Σ|r − ȳ|·Ts/|Δr|.
  ``done`` pulses at the end of the window (``complete``) or when the next change cuts it short.
- divergence (:mod:`blocks.divergence`): the error e = r − ȳ is split into half-cycles (zero
  crossings with hysteresis); when two full cycles in a row fail to shrink the extreme below
  ``diverge_ratio`` times the one a cycle earlier (same sign), above ``diverge_min``·|Δr| — a
  growing or undamped oscillation — or when |e| > ``runaway``·|Δr|, ``diverging`` pulses (once
  per setpoint interval). Watched over the whole interval.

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
events      int    the pulses of this scan as bits (EV_SP_CHANGE, EV_ONSETS, …)
=========== ====== ==========================================================
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar

from blocks import status
from blocks.base import Inputs, Outputs, Port
from blocks.divergence import DivergenceWatch
from blocks.peak_batch import PeakBatch
from blocks.peak_batch import step_batch as _step_batch
from blocks.peak_events import EV_DIVERGING, EV_DONE, EV_FIRST_PEAK, EV_ONSETS, EV_SECOND_PEAK, EV_SP_CHANGE
from blocks.peak_search import NONE as _NONE
from blocks.peak_search import PeakSearch, PeakTrack

_BAD_BIT = 0x80000000  # OPC UA severity Bad (blocks.status.is_bad, inlined on the hot path)


@dataclass(slots=True)
class PeakDetectorState:
    """History for the derivatives, the noise estimate and the running transient (updated in place)."""

    y_hist: deque[float]
    yhat_hist: deque[float]
    sp_last: float = math.nan
    noise_var: float = 0.0
    noise: float = 0.0  # sqrt(noise_var), updated with it: read every scan, changed rarely
    active: bool = False
    k: int = 0
    direction: int = 1
    dr: float = 0.0
    r: float = math.nan
    valid: bool = False
    thr_onset: float = math.inf
    thr_peak: float = math.inf
    prom: float = 0.0
    ty: PeakTrack = field(default_factory=PeakTrack)
    tyhat: PeakTrack = field(default_factory=PeakTrack)
    onsets_sent: bool = False
    first_sent: bool = False
    second_sent: bool = False
    overshoot: float = 0.0
    iae: float = 0.0
    e_sign: int = 1
    e_amp: float = 0.0
    amp_prev: float = math.nan
    amp_prev2: float = math.nan
    grow_count: int = 0
    halves: int = 0
    diverge_sent: bool = False
    n_detected: int = 0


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
    second_peak_window : part of the window (fraction) in which a second peak may occur.
    noise_factor : thresholds are at least this many noise standard deviations.
    noise_alpha : EWMA weight of the noise estimate.
    diverge_ratio, diverge_min, runaway : divergence rule (see the module docstring); a full-cycle
        amplitude ratio at or above ``diverge_ratio`` counts as undamped.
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
        Port("events", "int", doc="this scan's pulses as bits (see EV_*)", diagnostic=True),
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
        second_peak_window: float = 0.5,
        noise_factor: float = 4.0,
        noise_alpha: float = 0.05,
        diverge_ratio: float = 0.9,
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
        self._second_n = max(1, round(second_peak_window * self.window_n))
        self.noise_factor = float(noise_factor)
        self.noise_alpha = float(noise_alpha)
        self.diverge_ratio = float(diverge_ratio)
        self.diverge_min = float(diverge_min)
        self.runaway = float(runaway)
        self._deriv_scale = 1.0 / (self.smooth_n * self.ts_s)
        self._half_band = 0.5 * self.diverge_min
        self._search = PeakSearch(self.prominence, self.second_peak_min)
        self._divergence = DivergenceWatch(self.diverge_ratio, self.diverge_min, self.runaway)

    def initial_state(self) -> PeakDetectorState:
        n1 = self.smooth_n + 1
        return PeakDetectorState(y_hist=deque(maxlen=n1), yhat_hist=deque(maxlen=n1))

    def step(self, state: PeakDetectorState, inputs: Inputs) -> tuple[Outputs, PeakDetectorState]:
        # The hot path of the AWO layer: every scan of every loop. A scan calls _differentiate and,
        # inside a window, _follow; everything rarer (a change, a half-cycle, a peak) sits behind a test.
        st = state
        y = float(inputs["y"])
        yhat = float(inputs["yhat"])
        sp = float(inputs["sp"])
        y_ok = not (int(inputs["y_status"]) & _BAD_BIT) and math.isfinite(y) and math.isfinite(yhat)
        have, yp_raw, yhatp_raw, y_bar = self._differentiate(st, y, yhat, y_ok)
        noise = st.noise

        events = 0
        sp_change = done = False
        cut_short = None
        if math.isfinite(sp):
            sp_last = st.sp_last
            sp_change = math.isfinite(sp_last) and abs(sp - sp_last) > self.sp_change_min
            if sp_change:
                events = EV_SP_CHANGE
                if st.active:
                    events |= EV_DONE
                    done = True
                    cut_short = (st.direction, st.overshoot, st.iae)
                self._start(st, sp, y_ok, noise)
            st.sp_last = sp

        sgn = st.direction
        yp = sgn * yp_raw
        yhatp = sgn * yhatp_raw
        onsets = first_peak = second_peak = complete = False
        if st.active:
            found = self._follow(st, yp, yhatp, y_bar, y_ok, have)
            if found:
                events |= found
                onsets = (found & EV_ONSETS) != 0
                first_peak = (found & EV_FIRST_PEAK) != 0
                second_peak = (found & EV_SECOND_PEAK) != 0
                complete = (found & EV_DONE) != 0
                done = done or complete

        diverging = False
        dr = st.dr
        if y_ok and dr > 0.0:
            e = sgn * (st.r - y_bar)
            abs_e = abs(e)
            # The half-cycle test: e has crossed the hysteresis band to the other side of zero.
            crossed = st.e_sign * e < -(self._half_band * dr)
            if crossed or abs_e > self.runaway * dr:
                diverging = self._divergence.watch(st, e, crossed)
                if diverging:
                    events |= EV_DIVERGING
            elif abs_e > st.e_amp:
                st.e_amp = abs_e

        # A transient cut short by this scan's change reports its own metrics, unless the new one
        # also ended (a one-sample window).
        direction, overshoot, iae = cut_short if cut_short and not complete else (sgn, st.overshoot, st.iae)
        ty, tyhat = st.ty, st.tyhat
        out: Outputs = {
            "yp": yp,
            "yhatp": yhatp,
            "sp_change": sp_change,
            "active": st.active,
            "valid": st.valid,
            "onsets": onsets,
            "n_detected": st.n_detected,
            "first_peak": first_peak,
            "y1": ty.peak1,
            "yhat1": tyhat.peak1,
            "second_peak": second_peak,
            "y2": ty.peak2,
            "yhat2": tyhat.peak2,
            "done": done,
            "complete": complete,
            "direction": direction,
            "overshoot": overshoot,
            "iae": iae,
            "diverging": diverging,
            "noise": noise,
            "y_onset_k": ty.onset,
            "yhat_onset_k": tyhat.onset,
            "y1_k": ty.peak1_k,
            "yhat1_k": tyhat.peak1_k,
            "y2_k": ty.peak2_k,
            "yhat2_k": tyhat.peak2_k,
            "events": events,
        }
        return out, st

    # --- a batch of cases (blocks.batch, blocks.peak_batch) -----------------------------------

    def batch_state(self, states: Sequence[PeakDetectorState]) -> PeakBatch:
        return PeakBatch(states, self.smooth_n + 1)

    def case_states(self, state: PeakBatch) -> list[PeakDetectorState]:
        return [state.row(i) for i in range(state.size)]

    def step_batch(self, state: PeakBatch, inputs: Inputs) -> tuple[Outputs, PeakBatch]:
        """:meth:`step` for every case: the scans between events as arrays, the others one by one."""
        return _step_batch(self, state, inputs), state

    def _differentiate(
        self, st: PeakDetectorState, y: float, yhat: float, y_ok: bool
    ) -> tuple[bool, float, float, float]:
        """Whether the derivatives exist; y′ and ŷ′ before the sign correction; ȳ(k), the mean of the
        last n samples of y.

        y′(k) = (y(k) − y(k−n))/(n·Ts), the same for ŷ′. Until n + 1 good samples are held both are
        NaN and ȳ is y itself. Between transients y′ also updates the noise estimate, a robust EWMA
        seeded by the first sample: σ² ← σ² + α(y′² − σ²), skipped when y′² ≥ 16σ².
        """
        yh, yhh = st.y_hist, st.yhat_hist
        if not y_ok:
            yh.clear()
            yhh.clear()
            return False, math.nan, math.nan, y
        yh.append(y)
        yhh.append(yhat)
        n_avg = self.smooth_n
        if len(yh) <= n_avg:
            return False, math.nan, math.nan, y
        scale = self._deriv_scale
        yp_raw = (yh[-1] - yh[0]) * scale
        if not st.active:
            # Robust: an outlier (a disturbance step, a late tail) does not inflate the estimate.
            sq = yp_raw * yp_raw
            nv = st.noise_var
            if nv == 0.0:
                st.noise_var = sq
                st.noise = math.sqrt(sq)
            elif sq < 16.0 * nv:
                nv += self.noise_alpha * (sq - nv)
                st.noise_var = nv
                st.noise = math.sqrt(nv)
        return True, yp_raw, (yhh[-1] - yhh[0]) * scale, (sum(yh) - yh[0]) / n_avg

    def _start(self, st: PeakDetectorState, sp: float, y_ok: bool, noise: float) -> None:
        """A new transient: thresholds fixed from |Δr| and the noise seen before it."""
        dr = sp - st.sp_last
        scale = abs(dr)
        st.valid = not st.active and y_ok
        st.active = True
        st.k = -1  # the change scan itself is sample 0
        st.direction = 1 if dr > 0 else -1
        st.dr = scale
        st.r = sp
        st.thr_onset = max(self.onset_threshold * scale, self.noise_factor * noise)
        st.thr_peak = max(self.peak_threshold * scale, self.noise_factor * noise)
        st.prom = self.noise_factor * noise
        st.ty = PeakTrack()
        st.tyhat = PeakTrack()
        st.onsets_sent = st.first_sent = st.second_sent = False
        st.n_detected = 0
        st.overshoot = 0.0
        st.iae = 0.0
        self._divergence.reset(st)

    def _follow(
        self, st: PeakDetectorState, yp: float, yhatp: float, y_bar: float, y_ok: bool, have: bool
    ) -> int:
        """One scan inside the window: peak search, overshoot and IAE, window end; the new events.

        overshoot = max sgn(Δr)(ȳ − r)/|Δr|,  IAE/|Δr| = Σ|r − ȳ|·Ts/|Δr|.
        """
        st.k = k = st.k + 1
        valid = st.valid = st.valid and y_ok
        moved = False
        if valid and have:
            # Only a search that can still change is advanced; a second peak is sought only early.
            ty, tyhat = st.ty, st.tyhat
            search = self._search
            sn = self._second_n
            if ty.phase < 2:
                moved = search.first(ty, yp, k, st)
            elif ty.phase == 2 and k <= sn:
                moved = search.second(ty, yp, k, st)
            if tyhat.phase < 2:
                moved = search.first(tyhat, yhatp, k, st) or moved
            elif tyhat.phase == 2 and k <= sn:
                moved = search.second(tyhat, yhatp, k, st) or moved
        found = self._both_found(st) if moved else 0
        if y_ok:
            dr = st.dr
            err = st.r - y_bar
            e_rel = st.direction * -err / dr
            st.overshoot = max(st.overshoot, e_rel)
            st.iae += abs(err) * self.ts_s / dr
        if k + 1 >= self.window_n:
            st.active = False
            found |= EV_DONE
        return found

    def _both_found(self, st: PeakDetectorState) -> int:
        """The events for what both searches now know and was not announced yet."""
        ty, tyhat = st.ty, st.tyhat
        found = 0
        if not st.onsets_sent and ty.onset != _NONE and tyhat.onset != _NONE:
            st.onsets_sent = True
            st.n_detected = self._onset_difference(st, st.noise)
            found = EV_ONSETS
        if not st.first_sent and ty.phase >= 2 and tyhat.phase >= 2:
            st.first_sent = True
            found |= EV_FIRST_PEAK
        if not st.second_sent and ty.phase >= 3 and tyhat.phase >= 3:
            st.second_sent = True
            found |= EV_SECOND_PEAK
        return found

    @staticmethod
    def _onset_difference(st: PeakDetectorState, noise: float) -> int:
        if st.ty.onset == _NONE or st.tyhat.onset == _NONE:
            return 0
        n = st.tyhat.onset - st.ty.onset
        return 0 if noise > 0.0 and abs(n) <= 1 else n
