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

Only a FOPDT is fitted: a SOPDT plant gets the FOPDT that matches its transients best, and its
structure shows in the fit error.

For fixed τ and d the simulated output is linear in K and the c_w, so those come from one linear
least-squares solve; d is searched over the whole grid of samples and τ over a log grid, then
refined (scipy's bounded scalar minimiser) at the best d.

It refuses to suggest a model when the excitation is too poor (the plant input hardly moved), when
the fit explains too little of the output, or when the gain is badly determined (the condition
number of the regression).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar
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
TAU_GRID = 40
MAX_DEAD_TIME = 90


@dataclass(frozen=True)
class Identified:
    """A FOPDT identified from transients, or why none is suggested."""

    k: float
    tau_s: float
    theta_s: float
    nrmse: float
    condition: float
    transients: int
    refused: str = ""

    @property
    def ok(self) -> bool:
        return not self.refused

    def as_dict(self) -> dict[str, object]:
        return {
            "method": "FOPDT, output-error least squares over the dead-time grid",
            "k": self.k,
            "tau_s": self.tau_s,
            "theta_s": self.theta_s,
            "fit": {"nrmse": self.nrmse, "condition": self.condition},
            "transients": self.transients,
            "refused": self.refused,
        }


def model_line(found: Mapping[str, object]) -> str:
    """The ``model:`` line for a scenario or controller config, from :meth:`Identified.as_dict`."""
    k, tau, theta = found["k"], found["tau_s"], found["theta_s"]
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


def identify(trend: Mapping[str, FloatArray], ts_s: float, d_max: int) -> Identified:
    """A FOPDT fitted to the plant's input (``mv``) and output (``pv``) over the transients."""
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
    wins = [(s, e) for s, e in windows(sp, min_len) if finite[s - pad : e].all()]
    nothing = Identified(math.nan, math.nan, math.nan, math.nan, math.nan, 0)
    if not wins:
        return _refuse(nothing, "no complete transient recorded")
    span = float(np.ptp(np.concatenate([u[s - pad : e] for s, e in wins])))
    if span < MIN_INPUT_SPAN:
        return _refuse(nothing, f"the plant input moved {span:.3g}: too little excitation")
    tau_max_s = max(ts_s * 2.0, 0.5 * ts_s * max(e - s for s, e in wins))
    d, tau, fit = _best(y, u, wins, ts_s, d_max, tau_max_s)
    while len(wins) > MIN_WINDOWS:
        # The worst window against the others: a disturbance inside it, not the plant's dynamics.
        worst = int(np.argmax(fit.per_window))
        others = [r for i, r in enumerate(fit.per_window) if i != worst]
        if fit.per_window[worst] <= OUTLIER_FACTOR * max(float(np.median(others)), 1e-12):
            break
        wins = [w for i, w in enumerate(wins) if i != worst]
        d, tau, fit = _best(y, u, wins, ts_s, d_max, tau_max_s)
    spread = float(np.std(np.concatenate([y[s + 1 : e] for s, e in wins])))
    nrmse = math.sqrt(fit.sse / sum(e - s - 1 for s, e in wins)) / spread if spread > 0 else math.inf
    found = Identified(fit.k, tau, d * ts_s, nrmse, fit.condition, len(wins))
    if not nrmse <= MAX_NRMSE:
        return _refuse(found, f"the fit leaves {nrmse:.0%} of the output unexplained")
    if tau >= 0.95 * 1.5 * tau_max_s:
        # The response never bends inside the transients: only K/τ is seen, not K and τ apart.
        return _refuse(
            found,
            f"the time constant is longer than the transients show (τ at its bound {tau:.4g} s):"
            f" integrating-like, K/τ = {fit.k / tau:.4g}/s",
        )
    if not fit.condition <= MAX_CONDITION:
        return _refuse(found, f"the gain is badly determined (condition number {fit.condition:.3g})")
    return found


def _refuse(found: Identified, why: str) -> Identified:
    return Identified(
        found.k, found.tau_s, found.theta_s, found.nrmse, found.condition, found.transients, why
    )
