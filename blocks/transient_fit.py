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
φ and d the simulated output is linear in K, so K comes from a one-column least-squares solve; d is
searched over the whole grid at once, φ over a log grid of τ and then refined by golden-section
search at the best d.

The simulated output is a geometric convolution, so for each φ one convolution serves every dead
time: the part of the convolution that predates sample 0 decays as φᵏ and is subtracted.
:func:`runtime.studies.identify.identify` is the offline counterpart over many transients (scipy,
outlier windows dropped); this one is the single-window, per-update-point fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from blocks.step_model import FloatArray

TAU_GRID = 24
GOLDEN_ITERATIONS = 16
REFINED = 2
FEW_DEAD_TIMES = 4
"""Up to this many dead times at once, the regressors are built; beyond, correlations serve."""
"""Dead times refined after the grid search."""
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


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
    u = u[: pre + n - 1] - u[pre - 1]
    target0 = y - y[0]
    ds = np.arange(d_hi + 1)

    taus = np.geomspace(tau_lo, tau_hi, TAU_GRID)
    # For every dead time, its best τ on the grid; the grid is coarse, so the few best dead times
    # are each refined before one is chosen (a neighbour of the true d can win on the grid alone).
    grid = np.array([_solve(u, target0, pre, ds, math.exp(-1.0 / float(t)))[0] for t in taus])
    best_tau = np.argmin(grid, axis=0)
    order = np.argsort(grid[best_tau, np.arange(ds.size)])[:REFINED]
    ratio = float(taus[1] / taus[0])
    best: TransientFit | None = None
    for i in order:
        fit = _refine(u, target0, pre, int(ds[i]), float(taus[best_tau[i]]), ratio, tau_lo, tau_hi)
        if best is None or fit.rms < best.rms:
            best = fit
    return best


def _refine(
    u: FloatArray,
    target: FloatArray,
    pre: int,
    d: int,
    tau0: float,
    ratio: float,
    tau_lo: float,
    tau_hi: float,
) -> TransientFit:
    """Golden-section search on log τ between the grid neighbours of ``tau0``, at dead time ``d``."""
    one = np.array([d])

    def sse_tau(tau: float) -> float:
        return float(_solve(u, target, pre, one, math.exp(-1.0 / tau))[0][0])

    lo, hi = math.log(max(tau_lo, tau0 / ratio)), math.log(min(tau_hi, tau0 * ratio))
    x1, x2 = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
    f1, f2 = sse_tau(math.exp(x1)), sse_tau(math.exp(x2))
    for _ in range(GOLDEN_ITERATIONS):
        if f1 < f2:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - _GOLDEN * (hi - lo)
            f1 = sse_tau(math.exp(x1))
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + _GOLDEN * (hi - lo)
            f2 = sse_tau(math.exp(x2))
    tau = math.exp((lo + hi) / 2.0)
    phi = math.exp(-1.0 / tau)
    sse, k = _solve(u, target, pre, one, phi)
    return TransientFit(float(k[0]), phi, d, math.sqrt(max(float(sse[0]), 0.0) / target.size))


def _solve(
    u: FloatArray, target: FloatArray, pre: int, ds: NDArray[np.int_], phi: float
) -> tuple[FloatArray, FloatArray]:
    """SSE and K for every dead time in ``ds`` at one φ (see the module docstring).

    With A_d[k] = full[j0 + k − 1] and B_d = full[j0 − 1] (j0 = pre − d), the regressor is
    z_d = A_d − φᵏ·B_d, so its products with the target and with itself are sliding correlations
    of ``full`` — computed for every dead time at once, without building z.
    """
    n = target.size
    m = u.size
    h = (1.0 - phi) * phi ** np.arange(m)
    # The first m samples of u ∗ h, by FFT (O(m log m) against the direct form's O(m²)).
    size = 1 << (2 * m - 1).bit_length()
    full = np.fft.irfft(np.fft.rfft(u, size) * np.fft.rfft(h, size), size)[:m]
    pw = phi ** np.arange(1, n)
    t = target[1:]
    j0 = pre - ds
    b = full[j0 - 1]
    if ds.size <= FEW_DEAD_TIMES:
        # The refinement's single dead time: z itself is cheaper than the correlations.
        z = full[j0[:, None] + np.arange(n - 1)[None, :]] - pw[None, :] * b[:, None]
        szt = z @ t
        szz = np.einsum("ij,ij->i", z, z)
    else:
        # Σₖ t_k·A_d[k], Σₖ φᵏ·A_d[k] and Σₖ A_d[k]² for every start j0 (k = 1…n−1).
        at = np.correlate(full, t, "valid")[j0]
        ap = np.correlate(full, pw, "valid")[j0]
        sq = np.concatenate(([0.0], np.cumsum(full * full)))
        aa = sq[j0 + n - 1] - sq[j0]
        szt = at - b * float(t @ pw)
        szz = aa - 2.0 * b * ap + b * b * float(pw @ pw)
    safe = np.where(szz > 1e-300, szz, np.inf)
    k = szt / safe
    sse = float(t @ t) - k * szt
    sse = np.where(np.isfinite(safe), sse, np.inf)
    return sse, k
