"""A plant model identified from the recorded transients, not inferred from the weight a.

a is a slope ratio: it mixes the gain and the time-constant mismatch. Handing k̂/a to an engineer
as "the plant gain" misleads whenever the time constant is wrong too (sim_a: 4.56 suggested, 2.8
true). So this fits a FOPDT to what the plant was actually sent (``mv``, after weighting, shift and
limits) and what it answered (``pv``):

    y[k+1] = φ·y[k] + (1 − φ)·(K·u[k − d] + c_w),   φ = exp(−Ts/τ)

per transient window w (from one setpoint change to the next), each with its own offset c_w (an
unmeasured constant disturbance) and started from the measured y at its start, so no window has
to begin at rest. Measurement noise is fine; a disturbance that steps inside a window is not (no
offset explains it): that window's error stands out, and it is dropped. The fit is output error
(the model simulated over the whole window), not one-step-ahead: that is what a DMC model is used
for, and it is not biased by measurement noise.

For fixed τ and d the simulated output is linear in K and the c_w, so those come from one linear
least-squares solve; d is searched over the whole grid of samples and τ over a log grid, then
refined (scipy's bounded scalar minimiser) at the best d.

A SOPDT K·e^{−θs}/((τ₁s + 1)(τ₂s + 1)), τ₁ ≥ τ₂, is fitted too when the FOPDT leaves more than
noise, in the same output error over the same windows, with the exact ZOH discretisation of the
two lags. A second-order plant may be moving at a window's start, which y alone does not say, so
each window gets, besides its offset, the two free modes of the homogeneous solution: p₁ʲ and
p₂ʲ, p_i = exp(−Ts/τ_i), or for close poles p₁ʲ and their divided difference (j·p^(j−1) when
equal), which stays independent of p₁ʲ. For fixed (τ₁, τ₂, d) everything is linear in K and the
per-window coefficients. Those are projected out window by window, so one filtering of the input
serves every dead time, and d is searched over the whole grid: the FOPDT's d is no guide (a
second lag passes for dead time, 11 samples on sim_b whose θ is 0; on structural_sopdt the FOPDT
fails outright, a negative gain and d = 0 for θ = 5 s). (τ₁, τ₂/τ₁) comes from a coarse log grid,
and the best few dead times are refined by Nelder–Mead.

The SOPDT is reported only when it explains clearly more, both

- its residual sum of squares below half the FOPDT's. If the FOPDT is the right structure, the
  SOPDT's extra freedom (τ₂ and two modes per window: 2W + 1 parameters) removes about
  (2W + 1)·L/N of the noise's sum of squares, N samples, noise correlated over L of them: 11/2000
  for five 400-sample windows of white noise. To halve it, noise would have to stay correlated
  over ~90 samples: a disturbance, not noise. And
- its NRMSE below the FOPDT's by more than 0.01 (1 % of the output's spread). The ratio is blind
  to scale: on a noise-free FOPDT both fits are at rounding level, and half of nothing is nothing.
  Noise alone lowers the NRMSE by about NRMSE·(2W + 1)·L/(2N): 0.0003 at an NRMSE of 0.1 for
  white noise, and even correlated over L = 10 samples under 0.007 at the 0.25 beyond which
  nothing is suggested.

Both are judged over the windows both fits kept (each drops its own outliers). The SOPDT is not
tried when the FOPDT's NRMSE is within that margin, or its RMS error within √2·σ, σ the
measurement noise estimated from the output's second differences: halving its sum of squares
would take a fit better than the noise. On a FOPDT plant it costs nothing then.

It refuses to suggest a model when the excitation is too poor (the plant input hardly moved), when
the fit explains too little of the output, or when the gain is badly determined (the condition
number of the regression).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal, TypeVar

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize, minimize_scalar
from scipy.signal import lfilter

FloatArray = NDArray[np.float64]

MIN_INPUT_SPAN = 1e-3
"""Largest minus smallest plant input, below which nothing can be identified."""
MAX_NRMSE = 0.25
"""A fit whose error is more than this share of the output's own spread is not suggested."""
MAX_CONDITION = 1e6
OUTLIER_FACTOR = 2.5
"""A window whose RMS error exceeds this many times the median of the others' is left out (one
at a time, the worst first, refitting after each)."""
MIN_WINDOWS = 2
WRONG_WAY = 0.05
"""A PV that first moves against the setpoint change by more than this share of it (beyond noise)."""
TAU_GRID = 40
MAX_DEAD_TIME = 90
SOPDT_SSE_RATIO = 0.5
"""The SOPDT's sum of squares must be below this share of the FOPDT's."""
SOPDT_NRMSE_MARGIN = 0.01
"""…and its NRMSE below the FOPDT's by more than this."""
SOPDT_TAU_GRID = 16
SOPDT_RATIO_GRID = 8
SOPDT_REFINED = 3
"""Dead times refined after the SOPDT's grid search."""
MIN_TAU2_RATIO = 0.02
"""The SOPDT grid's smallest τ₂/τ₁ (refinement may go on down to 1 % of a sample)."""
FOPDT_METHOD = "FOPDT, output-error least squares over the dead-time grid"
SOPDT_METHOD = "SOPDT, output-error least squares over the dead-time grid"


@dataclass(frozen=True)
class Identified:
    """A FOPDT or SOPDT identified from transients, or why none is suggested."""

    k: float
    tau_s: float
    theta_s: float
    nrmse: float
    condition: float
    transients: int
    refused: str = ""
    tau2_s: float = math.nan
    """The second time constant (τ₂ ≤ tau_s) of a SOPDT; NaN for a FOPDT."""
    model_type: Literal["fopdt", "sopdt"] = "fopdt"
    method: str = FOPDT_METHOD

    @property
    def ok(self) -> bool:
        return not self.refused

    def as_dict(self) -> dict[str, object]:
        return {
            "method": self.method,
            "type": self.model_type,
            "k": self.k,
            "tau_s": self.tau_s,
            "tau2_s": self.tau2_s,
            "theta_s": self.theta_s,
            "fit": {"nrmse": self.nrmse, "condition": self.condition},
            "transients": self.transients,
            "refused": self.refused,
        }


def model_line(found: Mapping[str, object]) -> str:
    """The ``model:`` line for a scenario or controller config, from :meth:`Identified.as_dict`."""
    k, tau, theta = found["k"], found["tau_s"], found["theta_s"]
    if found.get("type") == "sopdt":
        tau2 = found["tau2_s"]
        return (
            f"model: {{type: sopdt, k: {k:.4g}, tau_s: {tau:.4g}, tau2_s: {tau2:.4g}, theta_s: {theta:.4g}}}"
        )
    return f"model: {{type: fopdt, k: {k:.4g}, tau_s: {tau:.4g}, theta_s: {theta:.4g}}}"


def dead_time_grid(theta_model_s: float, ts_s: float) -> int:
    """How far the dead-time search looks, in samples: well past the model's own dead time."""
    return min(MAX_DEAD_TIME, max(20, 2 * round(theta_model_s / ts_s) + 10))


def windows(sp: FloatArray, min_len: int) -> list[tuple[int, int]]:
    """``[start, end)`` of each transient: from a setpoint change to the next (or the end)."""
    changes = [int(i) for i in np.nonzero(np.abs(np.diff(sp)) > 0.0)[0] + 1]
    bounds = [*changes, len(sp)]
    return [(a, b) for a, b in itertools.pairwise(bounds) if b - a >= min_len]


@dataclass
class _Fit:
    sse: float
    k: float
    per_window: list[float]
    condition: float


def _fit_fixed(y: FloatArray, u: FloatArray, wins: Sequence[tuple[int, int]], d: int, phi: float) -> _Fit:
    """K and each window's offset by linear least squares, for a given dead time and pole."""
    rows_u, rows_c, targets = [], [], []
    b, a = [1.0 - phi], [1.0, -phi]
    for w, (s, e) in enumerate(wins):
        n = e - s
        # The model's response from y[s] with no input, then to u[k − d] and to a constant.
        free = y[s] * phi ** np.arange(1, n)
        src = u[s - d : e - d - 1]
        resp_u = lfilter(b, a, src)
        resp_c = lfilter(b, a, np.ones(n - 1))
        rows_u.append(resp_u)
        col = np.zeros((n - 1, len(wins)))
        col[:, w] = resp_c
        rows_c.append(col)
        targets.append(y[s + 1 : e] - free)
    x = np.column_stack([np.concatenate(rows_u), np.vstack(rows_c)])
    t = np.concatenate(targets)
    return _solve(x, t, wins)


def _solve(x: FloatArray, t: FloatArray, wins: Sequence[tuple[int, int]]) -> _Fit:
    """The least-squares fit of ``t`` by the columns of ``x`` (K first), with each window's RMS error."""
    sol, *_ = np.linalg.lstsq(x, t, rcond=None)
    res = t - x @ sol
    per, i = [], 0
    for s, e in wins:
        m = e - s - 1
        per.append(float(np.sqrt(np.mean(res[i : i + m] ** 2))))
        i += m
    cond = float(np.linalg.cond(x)) if x.shape[0] > x.shape[1] else math.inf
    return _Fit(float(res @ res), float(sol[0]), per, cond)


def _best(
    y: FloatArray, u: FloatArray, wins: Sequence[tuple[int, int]], ts_s: float, d_max: int, tau_max_s: float
) -> tuple[int, float, _Fit]:
    taus = np.geomspace(ts_s * 0.5, tau_max_s, TAU_GRID)
    best: tuple[float, int, float] = (math.inf, 0, float(taus[0]))
    for d in range(d_max + 1):
        for tau in taus:
            sse = _fit_fixed(y, u, wins, d, math.exp(-ts_s / tau)).sse
            if sse < best[0]:
                best = (sse, d, float(tau))
    _, d, tau0 = best
    lo, hi = max(ts_s * 0.25, tau0 / 1.5), min(tau_max_s * 1.5, tau0 * 1.5)
    r = minimize_scalar(
        lambda tau: _fit_fixed(y, u, wins, d, math.exp(-ts_s / tau)).sse,
        bounds=(lo, hi),
        method="bounded",
        options={"xatol": 1e-4 * tau0},
    )
    tau = float(r.x)
    return d, tau, _fit_fixed(y, u, wins, d, math.exp(-ts_s / tau))


def sopdt_zoh(ts_s: float, tau1_s: float, tau2_s: float) -> tuple[FloatArray, FloatArray]:
    """``(b, a)`` of the exact ZOH discretisation of 1/((τ₁s + 1)(τ₂s + 1)), for ``lfilter``."""
    p1, p2 = math.exp(-ts_s / tau1_s), math.exp(-ts_s / tau2_s)
    # The unit step response after one sample is 1 − (τ₁p₁ − τ₂p₂)/(τ₁ − τ₂). That quotient loses
    # its digits as τ₂ → τ₁, where it tends to the derivative (1 + Ts/τ)·exp(−Ts/τ); within 1e-6
    # the two differ by ~1e-12, less than the quotient's own rounding there.
    if abs(tau1_s - tau2_s) <= 1e-6 * max(tau1_s, tau2_s):
        tau = 0.5 * (tau1_s + tau2_s)
        lead = (1.0 + ts_s / tau) * math.exp(-ts_s / tau)
    else:
        lead = (tau1_s * p1 - tau2_s * p2) / (tau1_s - tau2_s)
    b1 = 1.0 - lead
    # The second coefficient follows from the unit DC gain.
    b = np.array([0.0, b1, (1.0 - p1) * (1.0 - p2) - b1])
    a = np.array([1.0, -(p1 + p2), p1 * p2])
    return b, a


def _modes(n: int, p1: float, p2: float) -> FloatArray:
    """``n × 3``: a window's offset and the two modes of its homogeneous solution."""
    j = np.arange(n, dtype=float)
    first = p1**j
    if p2 < 0.5 * p1:
        second = p2**j
    else:
        # p₁ʲ and p₂ʲ become one column as p₂ → p₁; their divided difference stays independent.
        second = lfilter([0.0, 1.0], [1.0, -p1], p2**j)
    return np.column_stack([np.ones(n), first, second])


def _orthonormal(m: FloatArray) -> FloatArray:
    """An orthonormal basis of the columns of ``m`` (Gram–Schmidt, twice: as good as Householder
    for a well-conditioned few columns, at a fraction of a LAPACK call's cost on a small matrix)."""
    q = np.array(m, dtype=float)
    for c in range(q.shape[1]):
        v = q[:, c]
        for _ in range(2):
            v = v - q[:, :c] @ (q[:, :c].T @ v)
        q[:, c] = v / np.sqrt(v @ v)
    return q


def _sopdt_sse(
    y: FloatArray,
    u: FloatArray,
    wins: Sequence[tuple[int, int]],
    ts_s: float,
    tau1_s: float,
    tau2_s: float,
    ds: range,
) -> FloatArray:
    """The SOPDT's sum of squares for each dead time in ``ds`` (consecutive), for given τ₁, τ₂.

    K is fitted with each window's offset and modes projected out: with P the projection off a
    window's three columns, SSE = Σ‖Pt‖² − (Σ Pt·r_d)² / Σ‖Pr_d‖², and Pt·r_d and the parts of r_d
    along the columns are correlations, one per column for every d at once.
    """
    b, a = sopdt_zoh(ts_s, tau1_s, tau2_s)
    # Filtered over the whole record, the response differs inside a window from the one started
    # at rest at the window's start only by a homogeneous solution, which the free modes absorb.
    r = lfilter(b, a, u)
    p1, p2 = math.exp(-ts_s / tau1_s), math.exp(-ts_s / tau2_s)
    bases: dict[int, FloatArray] = {}
    tt, tr, rr = 0.0, np.zeros(len(ds)), np.zeros(len(ds))
    for s, e in wins:
        n = e - s - 1
        if n not in bases:
            bases[n] = _orthonormal(_modes(n, p1, p2))
        q = bases[n]
        t = y[s + 1 : e]
        pt = t - q @ (q.T @ t)
        # Correlated against this, entry i is for r[s + 1 − d : e − d] with d = ds[-1] − i.
        seg = r[s + 1 - ds[-1] : e - ds[0]]
        sq = np.concatenate([[0.0], np.cumsum(seg * seg)])
        norms = sq[n:] - sq[: len(ds)]
        along = sum(np.correlate(seg, q[:, c], "valid") ** 2 for c in range(q.shape[1]))
        tt += float(pt @ pt)
        tr += np.correlate(seg, pt, "valid")[::-1]
        rr += (norms - along)[::-1]
    return np.asarray(tt - np.divide(tr**2, rr, out=np.zeros_like(tr), where=rr > 0.0), dtype=float)


def _fit_sopdt(
    y: FloatArray,
    u: FloatArray,
    wins: Sequence[tuple[int, int]],
    ts_s: float,
    tau1_s: float,
    tau2_s: float,
    d: int,
) -> _Fit:
    """K and each window's offset and modes by linear least squares, for given τ₁, τ₂ and d."""
    b, a = sopdt_zoh(ts_s, tau1_s, tau2_s)
    r = lfilter(b, a, u)
    p1, p2 = math.exp(-ts_s / tau1_s), math.exp(-ts_s / tau2_s)
    m = sum(e - s - 1 for s, e in wins)
    x = np.zeros((m, 1 + 3 * len(wins)))
    i = 0
    for w, (s, e) in enumerate(wins):
        n = e - s - 1
        x[i : i + n, 0] = r[s + 1 - d : e - d]
        x[i : i + n, 1 + 3 * w : 4 + 3 * w] = _modes(n, p1, p2)
        i += n
    return _solve(x, np.concatenate([y[s + 1 : e] for s, e in wins]), wins)


def _best_sopdt(
    y: FloatArray, u: FloatArray, wins: Sequence[tuple[int, int]], ts_s: float, d_max: int, tau_max_s: float
) -> tuple[int, float, float, _Fit]:
    """The SOPDT's dead time, τ₁ ≥ τ₂ and fit: coarse (τ₁, τ₂/τ₁) grid over every d, then refined."""
    ds = range(d_max + 1)
    grid = np.full((len(ds), 3), math.inf)  # per d: the grid's best sse, ln τ₁, ln τ₂
    for tau1 in np.geomspace(ts_s * 0.5, tau_max_s, SOPDT_TAU_GRID):
        for ratio in np.geomspace(MIN_TAU2_RATIO, 1.0, SOPDT_RATIO_GRID):
            sse = _sopdt_sse(y, u, wins, ts_s, float(tau1), float(tau1 * ratio), ds)
            better = sse < grid[:, 0]
            grid[better, 0] = sse[better]
            grid[better, 1:] = (math.log(tau1), math.log(tau1 * ratio))

    def sse_at(x: FloatArray, d: range) -> FloatArray:
        t1, t2 = math.exp(max(x[0], x[1])), math.exp(min(x[0], x[1]))
        return _sopdt_sse(y, u, wins, ts_s, t1, t2, d)

    # Refined in (ln τa, ln τb) unordered: the sum of squares is symmetric in the two, so equal
    # lags (most of the shipped SOPDT plants) lie on a smooth ridge inside the search, not on its
    # edge, where Nelder–Mead's simplex would collapse.
    ln = (math.log(ts_s * MIN_TAU2_RATIO * 0.5), math.log(tau_max_s * 1.5))

    def refine(d: int) -> tuple[float, FloatArray]:
        res = minimize(
            lambda x: float(sse_at(x, range(d, d + 1))[0]),
            grid[d, 1:],
            method="Nelder-Mead",
            bounds=[ln, ln],
            # The lags to 0.01 %, whatever the size of the sum of squares.
            options={"xatol": 1e-4, "fatol": math.inf},
        )
        return float(res.fun), np.asarray(res.x, dtype=float)

    # A second lag trades against dead time, and the grid is too coarse to tell neighbouring dead
    # times apart (structural_sopdt: d = 4 at the grid's lags, 5 once refined): the best few are
    # refined, and any other d that the winner's refined lags fit better still.
    tried = {int(d): refine(int(d)) for d in np.argsort(grid[:, 0])[:SOPDT_REFINED]}
    while True:
        d = min(tried, key=lambda k: tried[k][0])
        sse = sse_at(tried[d][1], ds)
        beaten = [int(k) for k in np.argsort(sse) if sse[k] < tried[d][0] and int(k) not in tried]
        if not beaten:
            break
        grid[beaten[0], 1:] = tried[d][1]
        tried[beaten[0]] = refine(beaten[0])
    x = tried[d][1]
    tau1, tau2 = math.exp(max(x[0], x[1])), math.exp(min(x[0], x[1]))
    return d, tau1, tau2, _fit_sopdt(y, u, wins, ts_s, tau1, tau2, d)


P = TypeVar("P")


def _without_outliers(
    wins: list[tuple[int, int]], fit: Callable[[list[tuple[int, int]]], tuple[P, _Fit]], floor: float
) -> tuple[list[tuple[int, int]], P, _Fit]:
    """Fit, then drop the worst window while it stands out from the others, refitting each time."""
    params, found = fit(wins)
    while len(wins) > MIN_WINDOWS:
        # The worst window against the others: a disturbance inside it, not the plant's dynamics.
        worst = int(np.argmax(found.per_window))
        others = [r for i, r in enumerate(found.per_window) if i != worst]
        if found.per_window[worst] <= OUTLIER_FACTOR * max(float(np.median(others)), floor):
            break
        wins = [w for i, w in enumerate(wins) if i != worst]
        params, found = fit(wins)
    return wins, params, found


def noise_std(y: FloatArray) -> float:
    """The measurement noise's standard deviation, from the output's second differences.

    A smooth response hardly curves from one sample to the next, so second differences are mostly
    noise (variance 6σ² for white noise); the median ignores the samples where the response bends.
    """
    d2 = np.diff(y, 2)
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


def identify(trend: Mapping[str, FloatArray], ts_s: float, d_max: int) -> Identified:
    """A FOPDT, or a SOPDT where it explains clearly more, fitted to ``mv`` and ``pv`` over the transients."""
    # The record starts at rest: before it, the input was its first value. Padded by that, the
    # first transient can look back a whole dead-time grid too.
    pad = d_max + 1
    u0 = np.asarray(trend["mv"], dtype=float)
    y0 = np.asarray(trend["pv"], dtype=float)
    u = np.concatenate([np.full(pad, u0[0]), u0])
    y = np.concatenate([np.full(pad, y0[0]), y0])
    sp0 = np.asarray(trend["sp_target"] if "sp_target" in trend else trend["sp"], dtype=float)
    sp = np.concatenate([np.full(pad, sp0[0]), sp0])
    min_len = max(10, 2 * d_max)
    finite = np.isfinite(y) & np.isfinite(u)
    all_wins = [(s, e) for s, e in windows(sp, min_len) if finite[s - pad : e].all()]
    nothing = Identified(math.nan, math.nan, math.nan, math.nan, math.nan, 0)
    if not all_wins:
        return _refuse(nothing, "no complete transient recorded")
    span = float(np.ptp(np.concatenate([u[s - pad : e] for s, e in all_wins])))
    if span < MIN_INPUT_SPAN:
        return _refuse(nothing, f"the plant input moved {span:.3g}: too little excitation")
    tau_max_s = max(ts_s * 2.0, 0.5 * ts_s * max(e - s for s, e in all_wins))

    def fopdt(ws: list[tuple[int, int]]) -> tuple[tuple[int, float], _Fit]:
        d, tau, fit = _best(y, u, ws, ts_s, d_max, tau_max_s)
        return (d, tau), fit

    wins, (d, tau), fit = _without_outliers(all_wins, fopdt, 1e-12)
    nrmse = _nrmse(y, wins, fit.sse)
    found = Identified(fit.k, tau, d * ts_s, nrmse, fit.condition, len(wins))
    sigma = noise_std(np.concatenate([y[s:e] for s, e in all_wins]))
    second, why = _second_order(y, u, all_wins, ts_s, d_max, tau_max_s, sigma, (wins, fit))
    found = second if second is not None else dataclasses.replace(found, method=f"{FOPDT_METHOD} ({why})")
    if not found.nrmse <= MAX_NRMSE:
        return _refuse(found, f"the fit leaves {found.nrmse:.0%} of the output unexplained")
    why = _structure_refusal(found, y, sp, all_wins, sigma, tau_max_s)
    return _refuse(found, why) if why else found


def _structure_refusal(
    found: Identified,
    y: FloatArray,
    sp: FloatArray,
    wins: Sequence[tuple[int, int]],
    sigma: float,
    tau_max_s: float,
) -> str:
    """Why a fit that explains the output is still not the plant ("" if it is)."""
    at_rest, wrong = _wrong_way(y, sp, wins, sigma)
    if at_rest >= MIN_WINDOWS and 2 * wrong > at_rest:
        # A non-minimum-phase plant: a FOPDT or SOPDT fits its shape only by a wrong gain.
        return (
            f"inverse response: the PV first moved against the setpoint in {wrong} of {at_rest}"
            " transients started at rest; no FOPDT or SOPDT describes it"
        )
    if found.tau_s >= 0.95 * 1.5 * tau_max_s:
        # The response never bends inside the transients: only K/τ is seen, not K and τ apart.
        return (
            f"the time constant is longer than the transients show (τ at its bound {found.tau_s:.4g} s):"
            f" integrating-like, K/τ = {found.k / found.tau_s:.4g}/s"
        )
    if not found.condition <= MAX_CONDITION:
        return f"the gain is badly determined (condition number {found.condition:.3g})"
    return ""


def _second_order(
    y: FloatArray,
    u: FloatArray,
    all_wins: list[tuple[int, int]],
    ts_s: float,
    d_max: int,
    tau_max_s: float,
    sigma: float,
    first: tuple[list[tuple[int, int]], _Fit],
) -> tuple[Identified | None, str]:
    """The SOPDT where it explains clearly more than the FOPDT ``first`` (else None), and why."""
    f_wins, f_fit = first
    count = sum(e - s - 1 for s, e in f_wins)
    f_nrmse = _nrmse(y, f_wins, f_fit.sse)
    if not f_nrmse > SOPDT_NRMSE_MARGIN:
        return None, f"NRMSE {f_nrmse:.3g}: too little left for a SOPDT to explain"
    if not math.sqrt(f_fit.sse / count) > sigma / math.sqrt(SOPDT_SSE_RATIO):
        return None, f"NRMSE {f_nrmse:.3g}: at the noise level, no SOPDT tried"

    def sopdt(ws: list[tuple[int, int]]) -> tuple[tuple[int, float, float], _Fit]:
        d, tau1, tau2, fit = _best_sopdt(y, u, ws, ts_s, d_max, tau_max_s)
        return (d, tau1, tau2), fit

    # A window within a few noise deviations is not disturbed, however well the others fit.
    s_wins, (d, tau1, tau2), s_fit = _without_outliers(all_wins, sopdt, sigma)
    # Both judged over the windows both kept, from their per-window errors.
    both = [w for w in s_wins if w in f_wins]
    if not both:
        return None, "the SOPDT and the FOPDT kept no transient in common"
    sse_f = _window_sse(f_fit, f_wins, both)
    sse_s = _window_sse(s_fit, s_wins, both)
    nf, ns = _nrmse(y, both, sse_f), _nrmse(y, both, sse_s)
    if not (sse_s < SOPDT_SSE_RATIO * sse_f and nf - ns > SOPDT_NRMSE_MARGIN):
        return None, f"a SOPDT explains little more: NRMSE {nf:.3g} → {ns:.3g}"
    found = Identified(
        s_fit.k,
        tau1,
        d * ts_s,
        _nrmse(y, s_wins, s_fit.sse),
        s_fit.condition,
        len(s_wins),
        tau2_s=tau2,
        model_type="sopdt",
        method=f"{SOPDT_METHOD} (FOPDT NRMSE {nf:.3g} → {ns:.3g})",
    )
    return found, ""


def _window_sse(fit: _Fit, wins: Sequence[tuple[int, int]], keep: Sequence[tuple[int, int]]) -> float:
    return sum(
        rms**2 * (e - s - 1) for rms, (s, e) in zip(fit.per_window, wins, strict=True) if (s, e) in keep
    )


def _spread(y: FloatArray, wins: Sequence[tuple[int, int]]) -> float:
    return float(np.std(np.concatenate([y[s + 1 : e] for s, e in wins])))


def _nrmse(y: FloatArray, wins: Sequence[tuple[int, int]], sse: float) -> float:
    spread = _spread(y, wins)
    return math.sqrt(sse / sum(e - s - 1 for s, e in wins)) / spread if spread > 0 else math.inf


def _wrong_way(
    y: FloatArray, sp: FloatArray, wins: Sequence[tuple[int, int]], sigma: float
) -> tuple[int, int]:
    """(transients that started at rest, those of them whose PV then moved against the setpoint
    change, in the first quarter of the window, by more than 5 % of it plus four noise deviations —
    the mark of an inverse response). At rest: the last ten samples before the change within that
    band of the old setpoint; a loop still oscillating at the change moves any way at all."""
    at_rest = wrong = 0
    for s, e in wins:
        dr = float(sp[s] - sp[s - 1])
        band = WRONG_WAY * abs(dr) + 4.0 * sigma
        if dr == 0.0 or float(np.max(np.abs(y[max(s - 10, 0) : s] - sp[s - 1]))) > band:
            continue
        at_rest += 1
        early = math.copysign(1.0, dr) * (y[s : s + max((e - s) // 4, 2)] - y[s])
        if float(np.min(early)) < -band:
            wrong += 1
    return at_rest, wrong


def _refuse(found: Identified, why: str) -> Identified:
    return dataclasses.replace(found, refused=why)
