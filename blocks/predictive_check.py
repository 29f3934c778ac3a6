"""Do no harm before acting: candidate weights are tried on a model of the transient just recorded.

The reactive guard (:mod:`blocks.update_guard`) judges an update by the transient *after* it, so a
harmful update does its harm once before it is undone. This check runs *before* an update is
applied, at the update point only (never on the common scan):

1. **Record.** Every scan, the weight updater pushes the DMC output u, the PV y, the working
   setpoint r and the plant output sent one scan earlier into :class:`TransientRecord` (ring
   buffers of C doubles: four stores a scan).
2. **Identify.** A FOPDT is fitted to the plant output and the PV since the setpoint change
   (:class:`blocks.transient_fit.FopdtFitter`, made once per loop).
3. **Replay.** The closed loop — this DMC (its step response and gain row), the AWO weighting,
   the dead-time shift, the OUT rate and position limits, and the identified plant — is simulated
   from the setpoint change with the weights that were in effect. If the replay does not
   reproduce the recorded PV (RMS error beyond ``replay_tol`` of |Δr|), the model cannot be
   trusted to judge the candidate, and the check says *unpredictable*.
4. **Forecast.** The same simulation with the candidate weights: from the current scan on (an
   online update: can it still help this transient?) or from the start (a staged update: will the
   next transient be better?). :meth:`PredictiveCheck.judge` compares the two forecasts' overshoot
   and IAE, normalised by |Δr|.

The simulation assumes the loop was at rest at the setpoint change (the DMC's free response flat);
where it was not, the replay shows it. The QP's look-ahead on limits is approximated by clipping
the first move to the mapped limits, which is what the QP's first move does when one limit binds.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass

import numpy as np

from blocks.step_model import FloatArray, extended_step
from blocks.transient_fit import FopdtFitter, TransientFit

Weights = tuple[float, float, int]

# Verdicts; FOUND is what identify() answers when it has a model.
APPLY, STAGE, DECLINE, UNPREDICTABLE, FOUND = range(5)


@dataclass(frozen=True, slots=True)
class Forecast:
    """A simulated transient, normalised by |Δr|: overshoot (fraction) and IAE (samples)."""

    overshoot: float
    iae: float


@dataclass(frozen=True, slots=True)
class Verdict:
    """What the check says of a candidate, and the numbers behind it (NaN where not computed)."""

    kind: int
    fit: TransientFit | None = None
    nrmse: float = math.nan
    """The fit's RMS error over the PV's spread in the transient."""
    replay_error: float = math.nan
    current: Forecast | None = None
    candidate: Forecast | None = None


class TransientRecord:
    """The last ``size`` scans of u, y, r and the plant output, as ring buffers of C doubles (stdlib
    arrays: a store a value, and read back as numpy copies, not one Python float at a time)."""

    __slots__ = ("count", "mv", "r", "size", "start", "u", "y")

    def __init__(self, size: int) -> None:
        self.size = size
        self.u = array("d", bytes(8 * size))
        self.y = array("d", bytes(8 * size))
        self.r = array("d", bytes(8 * size))
        self.mv = array("d", bytes(8 * size))
        self.count = 0
        self.start = 0

    def push(self, u: float, y: float, r: float, mv_prev: float) -> None:
        """This scan's u, y, r, and the plant output of the previous scan."""
        i = self.count % self.size
        self.u[i] = u
        self.y[i] = y
        self.r[i] = r
        self.mv[i - 1] = mv_prev
        self.count += 1

    def mark_start(self) -> None:
        """This scan (pushed already) is the setpoint change."""
        self.start = self.count - 1

    def since_start(
        self, pre: int, drop_last: bool = False
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, int] | None:
        """(u, y, r, mv, pre): from the change to now (to the scan before, with ``drop_last``: this
        scan is the next change); mv with ``pre`` scans before and up to the previous scan. ``pre``
        shrinks to what the buffer holds; None if the record was overrun."""
        count = self.count - (1 if drop_last else 0)
        n = count - self.start
        pre = min(pre, self.size - n)
        if n < 2 or pre < 1 or self.start < 1:
            return None
        size = self.size

        def take(buf: array[float], first: int, last: int) -> FloatArray:
            # Scans first…last−1 of the ring, copied out: one slice, or two where it wraps.
            ring = np.frombuffer(buf)
            i = first % size
            j = i + last - first
            return ring[i:j].copy() if j <= size else np.concatenate((ring[i:], ring[: j - size]))

        s, e = self.start, count
        known = min(pre, s)
        mv = take(self.mv, s - known, e - 1)
        if known < pre:
            # A change soon after start: before the first scan the plant was at rest at the first
            # output, as the DMC itself assumes.
            mv = np.concatenate((np.full(pre - known, mv[0]), mv))
        return take(self.u, s, e), take(self.y, s, e), take(self.r, s, e), mv, pre


class PredictiveCheck:
    """The check (see the module docstring), built once per loop from the DMC it protects.

    Parameters
    ----------
    step_response, gain_row, p : the DMC's model, the first row of its gain, its prediction horizon.
    ts_s : scan period.
    window : scans a transient is judged over (the peak detector's window).
    d_max : largest plant dead time tried, scans.
    replay_tol : largest RMS replay error, fraction of |Δr|, for the model to be trusted.
    overshoot_limit : accepted overshoot, fraction of |Δr|: a forecast within it is not worse.
    overshoot_tol : forecast overshoot growth (fraction of |Δr|) beyond the limit that counts as worse.
    gain : least relative IAE improvement that makes a candidate worth applying.
    """

    def __init__(
        self,
        step_response: FloatArray,
        gain_row: FloatArray,
        p: int,
        ts_s: float,
        window: int,
        d_max: int,
        overshoot_limit: float = 0.05,
        replay_tol: float = 0.08,
        overshoot_tol: float = 0.02,
        gain: float = 0.03,
    ) -> None:
        self.s_ext = extended_step(np.asarray(step_response, dtype=float))
        self.k1 = np.ascontiguousarray(np.asarray(gain_row, dtype=float))
        self.k1_sum = float(self.k1.sum())
        self.p = int(p)
        self.ts_s = float(ts_s)
        self.window = int(window)
        self.d_max = int(d_max)
        self.overshoot_limit = float(overshoot_limit)
        self.replay_tol = float(replay_tol)
        self.overshoot_tol = float(overshoot_tol)
        self.gain = float(gain)
        self.record_size = self.window + self.d_max + 2
        # A forecast is never longer than the record (judge: max(window, scans recorded)).
        self._rev_kernel = _kernel(self.s_ext, self.k1, self.p, self.record_size)
        # τ from one scan to four windows (beyond that, a ramp: see _identify); a record's mv is
        # never longer than the record.
        self.tau_hi = 4.0 * self.window
        self._fitter = FopdtFitter(self.d_max, 1.0, self.tau_hi, self.record_size)

    def new_record(self) -> TransientRecord:
        return TransientRecord(self.record_size)

    def identify(self, rec: TransientRecord, cut_short: bool = False) -> Verdict:
        """The FOPDT of the transient recorded so far: kind FOUND with the fit, or UNPREDICTABLE.
        ``cut_short``: this scan is already the next setpoint change, and is left out."""
        return self._identify(rec.since_start(self.d_max + 1, cut_short))

    def _identify(self, got: tuple[FloatArray, FloatArray, FloatArray, FloatArray, int] | None) -> Verdict:
        if got is None:
            return Verdict(UNPREDICTABLE)
        _, y, r, mv, pre = got
        if not (np.isfinite(y).all() and np.isfinite(mv).all() and np.isfinite(r).all()):
            return Verdict(UNPREDICTABLE)
        tau_hi = self.tau_hi
        fit = self._fitter.fit(mv, y, pre)
        if fit is None or not math.isfinite(fit.k) or fit.k * float(self.s_ext[-1]) <= 0.0:
            return Verdict(UNPREDICTABLE)
        if fit.tau_s(1.0) > 0.9 * tau_hi:
            # A ramp so far: the gain and the time constant cannot be told apart yet.
            return Verdict(UNPREDICTABLE)
        spread = float(y.max() - y.min())
        return Verdict(FOUND, fit, fit.rms / spread if spread > 0.0 else math.inf)

    def judge(
        self,
        rec: TransientRecord,
        current: Weights,
        candidate: Weights,
        online: bool,
        limits: tuple[float, float, float, float],
        cut_short: bool = False,
    ) -> Verdict:
        """APPLY, STAGE (online only: it cannot help this transient, try at its end), DECLINE, or
        UNPREDICTABLE. ``limits`` = (out_hi, out_lo, rate_up, rate_dn): plant units, rates per
        second (0: none); ``cut_short`` as for :meth:`identify`."""
        got = rec.since_start(self.d_max + 1, cut_short)
        found = self._identify(got)
        fit = found.fit
        if fit is None or got is None:
            return found
        _, y, r, mv, pre = got
        y0 = float(y[0])
        # |Δr|: the loop is taken to have been at rest at the old setpoint (the replay checks it).
        span = abs(float(r[-1]) - y0)
        if not span > 0.0:
            return Verdict(UNPREDICTABLE, fit, found.nrmse)
        n_rec = y.size
        horizon = max(self.window, n_rec)
        r_dev = np.full(horizon, float(r[-1]) - y0)
        r_dev[:n_rec] = r - y0
        ref = float(mv[pre - 1])
        mv_pre = mv[:pre] - ref
        hi, lo, rate_up, rate_dn = limits
        dev_limits = (hi - ref, lo - ref, rate_up * self.ts_s, rate_dn * self.ts_s)
        # The forecast without the candidate starts with the replay of what was recorded.
        base_y = self._simulate(fit, r_dev, mv_pre, current, current, horizon, horizon, dev_limits)
        err = math.sqrt(float(((base_y[:n_rec] - (y - y0)) ** 2).mean())) / span
        if err > self.replay_tol:
            return Verdict(UNPREDICTABLE, fit, found.nrmse, err)
        switch = n_rec if online else 0
        cand_y = self._simulate(fit, r_dev, mv_pre, current, candidate, horizon, switch, dev_limits)
        base = self._metrics(base_y, r_dev, span)
        cand = self._metrics(cand_y, r_dev, span)
        kind = APPLY if self._better(base, cand) else (STAGE if online else DECLINE)
        return Verdict(kind, fit, found.nrmse, err, base, cand)

    def _better(self, base: Forecast, cand: Forecast) -> bool:
        """Worth applying: no more overshoot beyond the accepted limit (and the tolerance), and
        clearly less IAE or clearly less overshoot."""
        if cand.overshoot > max(base.overshoot + self.overshoot_tol, self.overshoot_limit):
            return False
        if cand.iae <= base.iae * (1.0 - self.gain):
            return True
        # Overshoot beyond the accepted limit cut by at least 5 points: the trade the operator's
        # limit asks for, unless it costs more than twice the IAE (as the reactive guard judges).
        return (
            base.overshoot > self.overshoot_limit
            and cand.overshoot <= base.overshoot - 0.05
            and (cand.iae <= 2.0 * base.iae)
        )

    def _simulate(
        self,
        fit: TransientFit,
        r_dev: FloatArray,
        mv_pre: FloatArray,
        before: Weights,
        after: Weights,
        steps: int,
        switch: int,
        limits: tuple[float, float, float, float],
    ) -> FloatArray:
        """The closed loop in deviation from the setpoint change, ``after`` from scan ``switch``:
        DMC (flat free response at 0), weighting, shift (gap fill as in the shifter), OUT limits,
        and the identified plant."""
        # From rest, the DMC's free response is a convolution of its past moves (see _kernel):
        # K₁·(r − y + ŷ) − K₁·F_k[1…p] = ΣK₁·(r − y) + Σ Δu_j·q[k−1−j], one product a scan. The
        # loop keeps to Python floats and local names: it is most of a forecast's time.
        kernel = self._rev_kernel
        size = kernel.size
        dot = np.dot
        # The moves, stored through the array (a C double each) and read through numpy's view.
        moves = array("d", bytes(8 * steps))
        hist = np.frombuffer(moves)
        k1_sum = self.k1_sum
        hi, lo, rate_up, rate_dn = limits
        rated = rate_up > 0.0 or rate_dn > 0.0
        phi, d = fit.phi, fit.d
        drive = (1.0 - phi) * fit.k
        pre = mv_pre.size
        sent = [*mv_pre.tolist(), *([0.0] * steps)]
        last = sent[pre - 1]
        lag = pre - d
        refs = r_dev.tolist()
        a, b, n = before
        linear = b == 1.0
        queue = [0.0] * n
        y = 0.0
        u = 0.0
        out = [0.0] * steps
        u_lo, u_hi = _inverse(lo, a, b), _inverse(hi, a, b)
        for k in range(steps):
            if k == switch:
                a, b, n = after
                linear = b == 1.0
                u_lo, u_hi = _inverse(lo, a, b), _inverse(hi, a, b)
            out[k] = y
            du = k1_sum * (refs[k] - y) + float(dot(hist[:k], kernel[size - k :]))
            # The DMC sees the OUT limits mapped into u-space (as the weighting maps them).
            if rated:
                du = _rate_limited(du, u, a, b, rate_up, rate_dn)
            # min(max(·, lo), hi) as conditional expressions: two calls a clip less.
            u_new = u + du
            u_new = u_lo if u_lo > u_new else u_new
            u_new = u_hi if u_hi < u_new else u_new
            moves[k] = u_new - u
            u = u_new
            queue.append(a * u if linear else math.copysign(abs(a * u) ** b, u))
            x = last
            while len(queue) > n:
                x = queue.pop(0)
            # The output limiter: position, then rate (a shift that shrinks jumps ahead).
            if rate_up > 0.0:
                x = min(x, last + rate_up)
            if rate_dn > 0.0:
                x = max(x, last - rate_dn)
            x = lo if lo > x else x
            last = sent[pre + k] = hi if hi < x else x
            y = phi * y + drive * sent[lag + k]
        return np.array(out)

    @staticmethod
    def _metrics(y: FloatArray, r_dev: FloatArray, span: float) -> Forecast:
        final = float(r_dev[-1])
        direction = 1.0 if final >= 0.0 else -1.0
        overshoot = max(0.0, float((direction * (y - final)).max())) / span
        iae = float(np.abs(r_dev - y).sum()) / span
        return Forecast(overshoot, iae)


def _kernel(s_ext: FloatArray, k1: FloatArray, p: int, steps: int) -> FloatArray:
    """q[m] = ΣK₁·s[min(m, N)] − Σᵢ K₁[i−1]·s[min(i + m, N)] (i = 1…p), m = 0…steps−1, reversed.

    From rest, the free response is F_k[i] = Σ_{j<k} Δu_j·s[min(i + k − 1 − j, N)] (induction on
    F_{k+1}[i] = F_k[i+1] + s_i·Δu_k); the DMC's move K₁·(r − y + F_k[0] − F_k[1…p]) is then
    ΣK₁·(r − y) plus the past moves convolved with q."""
    last = s_ext.size - 1
    m = np.arange(steps)
    s_c = s_ext[np.minimum(m, last)]
    g = s_ext[np.minimum(np.arange(1, p + 1)[None, :] + m[:, None], last)] @ k1
    q: FloatArray = (float(k1.sum()) * s_c - g)[::-1].copy()
    return q


def _rate_limited(du: float, u: float, a: float, b: float, rate_up: float, rate_dn: float) -> float:
    """The move du from u within the OUT rate limits (0: none), mapped into u-space."""
    w_now = a * u if b == 1.0 else math.copysign(abs(a * u) ** b, u)
    if rate_up > 0.0:
        du = min(du, _inverse(w_now + rate_up, a, b) - u)
    if rate_dn > 0.0:
        du = max(du, _inverse(w_now - rate_dn, a, b) - u)
    return du


def _inverse(w: float, a: float, b: float) -> float:
    """u for a weighted deviation w: sgn(w)·|w|^{1/b}/a (±inf stays ±inf)."""
    if math.isinf(w):
        return w
    return w / a if b == 1.0 else math.copysign(abs(w) ** (1.0 / b), w) / a
