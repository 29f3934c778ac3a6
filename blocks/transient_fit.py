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
the vertex of the parabola through the three best points.

The simulated output is a geometric convolution, so for each φ one convolution serves every dead
time: the part of the convolution that predates sample 0 decays as φᵏ and is subtracted.
Convolutions and the sliding correlations are products of spectra: the input's is taken once per
fit. :func:`runtime.studies.identify.identify` is the offline counterpart over many transients
(scipy, outlier windows dropped); this one is the single-window, per-update-point fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from blocks.step_model import FloatArray

TAU_GRID = 24
REFINED = 2
"""Dead times refined after the grid search."""
ZOOM = 17
"""Points of each zoom between the best τ's neighbours (twice), then the parabola's vertex."""
ZOOMS = 2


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
    y = np.asarray(y, dtype=float)
    u = np.asarray(mv, dtype=float)
    n = y.size
    d_hi = min(d_max, pre - 1, n - 3)
    if n < 4 or d_hi < 0 or u.size < pre + n - 1 or float(np.ptp(u)) <= 0.0:
        return None
    prob = _Problem(u[: pre + n - 1] - u[pre - 1], y - y[0], pre)
    ds = np.arange(d_hi + 1)
    taus = np.geomspace(tau_lo, tau_hi, TAU_GRID)
    # For every dead time, its best τ on the grid; the grid is coarse, so the few best dead times
    # are each refined before one is chosen (a neighbour of the true d can win on the grid alone).
    grid = prob.grid(np.exp(-1.0 / taus), ds)
    best_tau = np.argmin(grid, axis=0)
    order = np.argsort(grid[best_tau, np.arange(ds.size)])[:REFINED]
    step = math.log(float(taus[1] / taus[0]))
    lo_x, hi_x = math.log(tau_lo), math.log(tau_hi)
    chosen = ds[order]
    centre = np.log(taus[best_tau[order]])
    width = np.full(chosen.size, step)
    for _ in range(ZOOMS):
        xs = _zoom(centre, width, lo_x, hi_x)
        sse, _ = prob.pairs(np.exp(-1.0 / np.exp(xs)), np.repeat(chosen, ZOOM))
        sse = sse.reshape(chosen.size, ZOOM)
        j = np.argmin(sse, axis=1)
        rows = np.arange(chosen.size)
        centre = xs.reshape(chosen.size, ZOOM)[rows, j]
        width = np.full(chosen.size, 2.0 * width[0] / (ZOOM - 1))
        vertex = _vertex(xs.reshape(chosen.size, ZOOM), sse, j)
    final_x = np.concatenate((centre, vertex))
    sse, k = prob.pairs(np.exp(-1.0 / np.exp(final_x)), np.tile(chosen, 2))
    i = int(np.argmin(sse))
    phi = math.exp(-1.0 / math.exp(float(final_x[i])))
    rms = math.sqrt(max(float(sse[i]), 0.0) / prob.target.size)
    return TransientFit(float(k[i]), phi, int(np.tile(chosen, 2)[i]), rms)


def _zoom(centre: FloatArray, width: FloatArray, lo: float, hi: float) -> FloatArray:
    """ZOOM points from centre − width to centre + width (log τ, within [lo, hi]), row by row."""
    a = np.maximum(centre - width, lo)
    b = np.minimum(centre + width, hi)
    frac = np.linspace(0.0, 1.0, ZOOM)
    xs: FloatArray = (a[:, None] + (b - a)[:, None] * frac[None, :]).ravel()
    return xs


def _vertex(xs: FloatArray, sse: FloatArray, j: NDArray[np.int_]) -> FloatArray:
    """The vertex of the parabola through each row's best point and its neighbours (the best point
    itself at an edge or where the three are not convex)."""
    rows = np.arange(xs.shape[0])
    jm = np.clip(j, 1, ZOOM - 2)
    x0, x1, x2 = xs[rows, jm - 1], xs[rows, jm], xs[rows, jm + 1]
    f0, f1, f2 = sse[rows, jm - 1], sse[rows, jm], sse[rows, jm + 1]
    curv = (f0 - 2.0 * f1 + f2)
    h = x1 - x0
    with np.errstate(divide="ignore", invalid="ignore"):
        v = x1 + 0.5 * h * (f0 - f2) / curv
    ok = np.isfinite(v) & (curv > 0.0) & (v >= x0) & (v <= x2) & (j == jm)
    out: FloatArray = np.where(ok, v, xs[rows, j])
    return out


class _Problem:
    """One fit's data and what every φ shares: the spectrum of the input and of the target."""

    def __init__(self, u: FloatArray, target: FloatArray, pre: int) -> None:
        self.u = u
        self.target = target
        self.pre = pre
        m = u.size
        n = target.size
        # Size for a linear convolution of length-m signals: the first m samples are then exact,
        # and a correlation over them with anything of length < m does not wrap.
        self.size = 1 << (2 * m - 1).bit_length()
        self.spec_u = np.fft.rfft(u, self.size)
        self.t = target[1:]
        self.tt = float(self.t @ self.t)
        self.spec_t = np.conj(np.fft.rfft(self.t, self.size))
        self.powers = np.arange(m, dtype=float)
        self.k_idx = np.arange(n - 1)

    def _conv(self, phis: FloatArray) -> tuple[NDArray[np.complex128], FloatArray]:
        """Per φ: the spectrum of u ∗ h, h[k] = (1 − φ)·φᵏ, and its first m samples."""
        h = (1.0 - phis)[:, None] * phis[:, None] ** self.powers[None, :]
        spec = self.spec_u[None, :] * np.fft.rfft(h, self.size, axis=1)
        full = np.fft.irfft(spec, self.size, axis=1)[:, : self.u.size]
        return spec, full

    def grid(self, phis: FloatArray, ds: NDArray[np.int_]) -> FloatArray:
        """SSE for every φ (rows) and every dead time in ``ds`` (columns).

        With A_d[k] = full[j0 + k − 1] and B_d = full[j0 − 1] (j0 = pre − d), the regressor is
        z_d = A_d − φᵏ·B_d, so its products with the target and with itself are sliding
        correlations of ``full``: computed for every dead time at once, without building z.
        """
        n = self.target.size
        spec, full = self._conv(phis)
        pw = phis[:, None] ** (self.k_idx + 1.0)[None, :]
        j0 = self.pre - ds
        b = full[:, j0 - 1]
        at = np.fft.irfft(spec * self.spec_t[None, :], self.size, axis=1)[:, j0]
        spec_pw = np.conj(np.fft.rfft(pw, self.size, axis=1))
        ap = np.fft.irfft(spec * spec_pw, self.size, axis=1)[:, j0]
        sq = np.concatenate((np.zeros((phis.size, 1)), np.cumsum(full * full, axis=1)), axis=1)
        aa = sq[:, j0 + n - 1] - sq[:, j0]
        tp = (pw @ self.t)[:, None]
        pp = np.einsum("ij,ij->i", pw, pw)[:, None]
        szt = at - b * tp
        szz = aa - 2.0 * b * ap + b * b * pp
        return self._sse(szt, szz)[0]

    def pairs(self, phis: FloatArray, ds: NDArray[np.int_]) -> tuple[FloatArray, FloatArray]:
        """SSE and K for each (φᵢ, dᵢ): z built directly, which a single dead time makes cheaper."""
        _, full = self._conv(phis)
        pw = phis[:, None] ** (self.k_idx + 1.0)[None, :]
        j0 = self.pre - ds
        rows = np.arange(phis.size)[:, None]
        z = full[rows, j0[:, None] + self.k_idx[None, :]] - pw * full[np.arange(phis.size), j0 - 1][:, None]
        szt = z @ self.t
        szz = np.einsum("ij,ij->i", z, z)
        return self._sse(szt, szz)

    def _sse(self, szt: FloatArray, szz: FloatArray) -> tuple[FloatArray, FloatArray]:
        safe = np.where(szz > 1e-300, szz, np.inf)
        k = szt / safe
        sse = np.where(np.isfinite(safe), self.tt - k * szt, np.inf)
        return sse, k
