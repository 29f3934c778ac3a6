"""A FOPDT fitted to one transient as it is being recorded: numpy only, for the predictive check.

The weight updater's predictive check (:mod:`blocks.predictive_check`) needs, at an update point, a
model of the plant from the transient just recorded: what the plant was sent (``mv``) and what it
answered (``y``). This fits, by output-error least squares,

    y[k+1] = φ·y[k] + (1 − φ)·K·mv[k − d],   φ = exp(−Ts/τ),   y[0] = the measured y[0]

over the record from the setpoint change, with ``pre`` samples of ``mv`` from before the change so
that moves still inside the dead time count. There is no free offset: in one closed-loop transient
an offset term c·(1 − φᵏ) is a first-order rise of its own and can explain the response without
the input (a second-order plant was fitted as a negative gain plus an offset). A loop that was not
at rest at the setpoint change shows in the fit error, and the predictive check's replay. For fixed
φ and d the simulated output is linear in K, so K comes from a one-column least-squares solve.

The search is done in a few batched numpy calls rather than one φ at a time (an update point's
budget is a few milliseconds): every dead time against a log grid of τ at once, then, at the best
few dead times, τ is zoomed in twice on a finer grid between its grid neighbours and finished by
the vertex of the parabola through the three best points. :class:`FopdtFitter` makes the grid and
its powers once per loop; :func:`fit_fopdt` is the same fit for one record.

The simulated output is a first-order recurrence, run for many φ at once as a discounted
cumulative sum (:func:`_discounted_cumsum`: a running sum scaled by powers of φ, no loop over
samples). On the grid one such response per φ serves every dead time: the part that predates
sample 0 decays as φᵏ and is subtracted, and the products with the target are sliding
correlations, one matrix product for every dead time. At the dead times refined, the sums of the
least-squares solve have closed forms in φ over the window's correlations (:class:`_AtDeadTimes`),
so a zoom is one matrix product of powers of φ. :func:`runtime.studies.identify.identify` is the
offline counterpart over many transients (scipy, outlier windows dropped); this one is the
single-window, per-update-point fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import as_strided
from numpy.typing import NDArray

from blocks.step_model import FloatArray

TAU_GRID = 24
REFINED = 2
"""Dead times refined after the grid search."""
ZOOM = 17
"""Points of each zoom between the best τ's neighbours (twice), then the parabola's vertex."""
ZOOMS = 2
SPAN = 600.0
"""Largest exponent l/τ of a power φ^−l: the running sums stay far from overflow (e⁷⁰⁹)."""


@dataclass(frozen=True, slots=True)
class TransientFit:
    """K, φ = exp(−Ts/τ), d (samples), and the fit's RMS error (output units)."""

    k: float
    phi: float
    d: int
    rms: float

    def tau_s(self, ts_s: float) -> float:
        return -ts_s / math.log(self.phi)


def fit_fopdt(
    mv: FloatArray, y: FloatArray, pre: int, d_max: int, tau_lo: float, tau_hi: float
) -> TransientFit | None:
    """The best FOPDT for ``y`` (samples 0…J−1) driven by ``mv`` (``pre`` samples before 0, then 0…J−2).

    τ is searched in [tau_lo, tau_hi] samples, d in [0, min(d_max, pre − 1, J − 3)]. None when the
    record is too short or the input never moved.
    """
    return FopdtFitter(d_max, tau_lo, tau_hi, max(len(mv), 1)).fit(mv, y, pre)


class FopdtFitter:
    """:func:`fit_fopdt` for records of up to ``size`` samples of ``mv``, its τ grid made once.

    Parameters
    ----------
    d_max : largest dead time tried, samples.
    tau_lo, tau_hi : the range of τ searched, samples.
    size : the longest ``mv`` a record will have (``pre`` + J − 1).
    """

    __slots__ = ("d_max", "frac", "grid", "hi_x", "lo_x", "size", "step", "taus")

    def __init__(self, d_max: int, tau_lo: float, tau_hi: float, size: int) -> None:
        self.d_max = int(d_max)
        self.size = int(size)
        self.taus = np.geomspace(tau_lo, tau_hi, TAU_GRID)
        self.grid = _Powers(np.exp(-1.0 / self.taus), size)
        self.step = math.log(float(self.taus[1] / self.taus[0]))
        self.lo_x, self.hi_x = math.log(tau_lo), math.log(tau_hi)
        self.frac = np.linspace(0.0, 1.0, ZOOM)

    def fit(self, mv: FloatArray, y: FloatArray, pre: int) -> TransientFit | None:
        """The best FOPDT for this record (as :func:`fit_fopdt`); None if too short or flat."""
        y = np.asarray(y, dtype=float)
        u = np.asarray(mv, dtype=float)
        n = y.size
        d_hi = min(self.d_max, pre - 1, n - 3)
        if n < 4 or d_hi < 0 or u.size < pre + n - 1 or float(u.max() - u.min()) <= 0.0:
            return None
        prob = _Problem(u[: pre + n - 1] - u[pre - 1], y - y[0], pre)
        ds = np.arange(d_hi + 1)
        # For every dead time, its best τ on the grid; the grid is coarse, so the few best dead times
        # are each refined before one is chosen (a neighbour of the true d can win on the grid alone).
        powers = self.grid if prob.u.size <= self.size else _Powers(self.grid.phis, prob.u.size)
        grid = prob.grid(powers, ds)
        best_tau = np.argmin(grid, axis=0)
        order = np.argsort(grid[best_tau, ds])[:REFINED]
        chosen = ds[order]
        rows = np.arange(chosen.size)
        at_d = _AtDeadTimes(prob, chosen)
        centre = np.log(self.taus[best_tau[order]])
        width = self.step
        xs = sse = centre[:, None]
        for _ in range(ZOOMS):
            xs = self._zoom(centre, width)
            sse = at_d.sse(xs)
            centre = xs[rows, np.argmin(sse, axis=1)]
            width = 2.0 * width / (ZOOM - 1)
        # The centres, then the vertices: the first of equal fits is the centre's.
        final_x = np.stack((centre, _vertex(xs, sse)), axis=1)
        sse, k = at_d.fits(final_x)
        i = int(np.argmin(sse.T))
        row, col = i % chosen.size, i // chosen.size
        phi = math.exp(-1.0 / math.exp(float(final_x[row, col])))
        rms = math.sqrt(max(float(sse[row, col]), 0.0) / prob.target.size)
        return TransientFit(float(k[row, col]), phi, int(chosen[row]), rms)

    def _zoom(self, centre: FloatArray, width: float) -> FloatArray:
        """ZOOM points from centre − width to centre + width (log τ, within the range), a row each."""
        a = np.maximum(centre - width, self.lo_x)
        b = np.minimum(centre + width, self.hi_x)
        xs: FloatArray = a[:, None] + (b - a)[:, None] * self.frac[None, :]
        return xs


def _vertex(xs: FloatArray, sse: FloatArray) -> list[float]:
    """The vertex of the parabola through each row's best point and its neighbours (the best point
    itself at an edge or where the three are not convex). A row or two: Python floats."""
    out = []
    for x, f in zip(xs.tolist(), sse.tolist(), strict=True):
        j = f.index(min(f))
        v = x[j]
        if 0 < j < ZOOM - 1:
            curv = f[j - 1] - 2.0 * f[j] + f[j + 1]
            if curv > 0.0:
                h = x[j] - x[j - 1]
                top = x[j] + 0.5 * h * (f[j - 1] - f[j + 1]) / curv
                if math.isfinite(top) and x[j - 1] <= top <= x[j + 1]:
                    v = top
        out.append(v)
    return out


class _Powers:
    """What a discounted sum over ``size`` samples needs of each φ: φˡ, φ^−l and Σ φ^2l.

    ``decay[:, l]`` = φˡ for l = 0…size (it may underflow to 0: φˡ is then below every other term),
    ``grow`` = φ^−l within a chunk of ``chunk`` samples, short enough that it cannot overflow.
    """

    __slots__ = ("chunk", "decay", "grow", "phis", "squares")

    def __init__(self, phis: FloatArray, size: int) -> None:
        rate = -np.log(phis)
        self.phis = phis
        top = float(np.max(rate))
        self.chunk = size if top * (size - 1) <= SPAN else max(1, int(SPAN / top))
        self.decay = np.exp(-rate[:, None] * np.arange(size + 1.0)[None, :])
        self.grow = 1.0 / self.decay[:, : self.chunk]
        # squares[:, n] = Σ_{l=1…n} φ^2l.
        self.squares = np.zeros_like(self.decay)
        np.cumsum(self.decay[:, 1:] ** 2, axis=1, out=self.squares[:, 1:])


class _Problem:
    """One fit's data: the input u, the target y − y[0], and the target at every dead time's offset."""

    def __init__(self, u: FloatArray, target: FloatArray, pre: int) -> None:
        self.u = u
        self.target = target
        self.pre = pre
        self.t = target[1:]
        self.tt = float(self.t @ self.t)
        # Row d: the target from sample pre − d of u on, zero elsewhere (windows of one array).
        padded = np.concatenate((np.zeros(pre), self.t, np.zeros(pre)))
        step = padded.strides[0]
        self.t_at = as_strided(padded, (pre + 1, u.size), (step, step), writeable=False)

    def grid(self, pw: _Powers, ds: NDArray[np.int_]) -> FloatArray:
        """SSE for every φ of ``pw`` (rows) and every dead time d = 0…D−1 (columns, ``ds``).

        With full = u ∗ h from the record's first sample, z_d[k] = full[j0 + k] − φᵏ⁺¹·full[j0 − 1]
        (j0 = pre − d, k = 0…J−2), so z_d·t and z_d·z_d need, besides full[j0 − 1]:

        - Σₖ full[j0 + k]·t[k]: sliding correlations, one matrix product for every dead time;
        - Σₖ full[j0 + k]² and Σₖ φᵏ⁺¹·full[j0 + k]: sums over windows that differ, from one dead
          time to the next, by one sample in and one out, so each is its value at d = 0 and a
          (discounted) running sum over the D − 1 samples where the windows differ.
        """
        m = self.u.size
        last = self.t.size
        pre = self.pre
        top = ds.size - 1
        # The SSE does not depend on the regressor's scale: full here is u ∗ h/(1 − φ).
        full = _discounted_cumsum(self.u, pw.decay, pw.grow)
        b = full[:, pre - 1 - top : pre][:, ::-1]
        at = full @ self.t_at[: ds.size].T
        power = pw.decay[:, 1 : last + 1]
        window = full[:, pre:]
        # The samples entering the window (pre − d) and leaving it (pre − d + J − 1), d = 1…D−1.
        enter = full[:, pre - top : pre][:, ::-1]
        leave = full[:, m - top :][:, ::-1]
        aa0 = np.einsum("ij,ij->i", window, window)[:, None]
        aa = np.concatenate((aa0, np.cumsum(enter * enter - leave * leave, axis=1) + aa0), axis=1)
        ap0 = np.einsum("ij,ij->i", window, power)[:, None]
        moved = pw.phis[:, None] * enter - pw.decay[:, last + 1 : last + 2] * leave
        ap_d = _discounted_cumsum(moved, pw.decay, pw.grow) + pw.decay[:, 1 : top + 1] * ap0
        ap = np.concatenate((ap0, ap_d), axis=1)
        tp = (power @ self.t)[:, None]
        szt = at - b * tp
        szz = aa - 2.0 * b * ap + b * b * pw.squares[:, last : last + 1]
        return _sse(self.tt, szt, szz)


class _AtDeadTimes:
    """SSE and K at a few dead times for any φ, from sums over the record made once per dead time.

    For one dead time z is the response from rest to the window w = u[pre − d …] of J − 1 samples:
    z[k] = (1 − φ)·Z[k], Z[k] = Σ_{a ≤ k} φ^(k−a)·w[a]. Summed over k,

        z·t = (1 − φ)·Σ_L φᴸ·c[L],   c[L] = Σₐ w[a]·t[a + L]
        z·z = (1 − φ)/(1 + φ)·(2·Σ_L φᴸ·r[L] − r[0] − φ²·Z[J−2]²),   r[L] = Σₐ w[a]·w[a + L]

    (the second from Σ_{k ≥ max(a, b)} φ^(2k−a−b) = φ^|a−b|·(1 − φ^(2(J−1−max(a,b))))/(1 − φ²)), so a
    batch of φ costs one product of its powers with c, r and w reversed: no recurrence per φ.
    """

    def __init__(self, prob: _Problem, ds: NDArray[np.int_]) -> None:
        count = prob.t.size
        rows = ds.size
        # The windows and the target, transformed together; long enough for the correlations at
        # lags 0…J−2 not to wrap.
        sig = np.empty((rows + 1, count))
        for i, d in enumerate(ds.tolist()):
            sig[i] = prob.u[prob.pre - d : prob.pre - d + count]
        sig[rows] = prob.t
        size = 1 << (2 * count - 1).bit_length()
        spec = np.fft.rfft(sig, size, axis=1)
        spec_w = np.conj(spec[:rows])
        cr = np.fft.irfft(np.concatenate((spec_w * spec[rows], spec_w * spec[:rows])), size, axis=1)
        # Per dead time, columns c, r and w reversed.
        self.sums = np.empty((rows, count, 3))
        self.sums[:, :, 0] = cr[:rows, :count]
        self.sums[:, :, 1] = cr[rows:, :count]
        self.sums[:, :, 2] = sig[:rows, ::-1]
        self.r0 = cr[rows:, :1]
        self.neg_lags = -np.arange(count, dtype=float)
        self.tt = prob.tt

    def sse(self, xs: FloatArray) -> FloatArray:
        """SSE at φ = exp(−1/exp(x)) for each x of ``xs``, row i at the i-th dead time."""
        _, szt, szz = self._sums(xs)
        return _sse(self.tt, szt, szz)

    def fits(self, xs: FloatArray) -> tuple[FloatArray, FloatArray]:
        """SSE and K, as :meth:`sse`."""
        rates, szt, szz = self._sums(xs)
        return _sse(self.tt, szt, szz), szt / (-np.expm1(-rates) * szz)

    def _sums(self, xs: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """1/τ, Z·t and Z·Z in the units of Z (z = (1 − φ)·Z): Z·t = Σ φᴸ·c[L] and
        Z·Z = (2Σ φᴸ·r[L] − r[0] − φ²Z[J−2]²)/(1 − φ²); the SSE does not depend on the scale."""
        rates = np.exp(-xs)
        powers = np.exp(rates[:, :, None] * self.neg_lags)
        got = powers @ self.sums
        phi = powers[:, :, 1]
        szz = (2.0 * got[:, :, 1] - self.r0 - (phi * got[:, :, 2]) ** 2) / -np.expm1(-2.0 * rates)
        return rates, got[:, :, 0], szz


def _sse(tt: float, szt: FloatArray, szz: FloatArray) -> FloatArray:
    """SSE of the one-column least squares, t·t − (z·t)²/z·z (inf where z is nil)."""
    sse: FloatArray = np.where(szz > 1e-300, tt - szt * szt / np.where(szz > 1e-300, szz, 1.0), np.inf)
    return sse


def _discounted_cumsum(x: FloatArray, decay: FloatArray, grow: FloatArray) -> FloatArray:
    """s[p, j] = Σ_{i ≤ j} φₚ^(j−i)·x[.., i], x of shape (m,) or (P, m), powers as in :class:`_Powers`.

    The recurrence s[j] = φ·s[j−1] + x[j] for every φ at once, without a loop over samples: within
    a chunk starting at c, s[c + l] = φˡ·Σ_{l' ≤ l} φ^−l'·x[c + l'] + φˡ⁺¹·s[c − 1]. The running sum
    adds the older (smaller) terms first, so nothing cancels; only the chunks' carries are a loop.
    """
    m = x.shape[-1]
    chunk = grow.shape[1]
    if m <= chunk:
        one: FloatArray = np.cumsum(grow[:, :m] * x, axis=-1) * decay[:, :m]
        return one
    rows = decay.shape[0]
    count = -(-m // chunk)
    padded = np.zeros((*x.shape[:-1], count * chunk))
    padded[..., :m] = x
    chunks = padded.reshape(*x.shape[:-1], count, chunk)
    s = np.cumsum(grow[:, None, :] * chunks, axis=-1) * decay[:, None, :chunk]
    # Each chunk's start: the sum at the end of the one before, carried on.
    carry = np.zeros((rows, count))
    step = decay[:, chunk]
    for c in range(1, count):
        carry[:, c] = s[:, c - 1, -1] + step * carry[:, c - 1]
    s += carry[:, :, None] * decay[:, None, 1 : chunk + 1]
    out: FloatArray = s.reshape(rows, count * chunk)[:, :m]
    return out
