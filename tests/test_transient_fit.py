"""The transient fit (blocks/transient_fit.py) against direct computations and the fits it replaced.

``data/transient_fits.npz`` holds records the predictive check fitted in the paper's and our own
scenarios (the first two of each file's AWO-DMC run), with the fits that ``fit_fopdt`` made of them
when it was a batched FFT fit (commit 253303d, before the speed work of issue 10). The fit now
runs as discounted cumulative sums and closed forms; it must find the same dead time, and K and τ
to 1e-4.

Regenerate (only for an intended change of the fit, and say so in the commit)::

    .venv/bin/python tests/test_transient_fit.py
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import lfilter

import blocks.transient_fit as tf

GOLDEN = Path(__file__).resolve().parent / "data" / "transient_fits.npz"
PER_FILE = 2


def _records() -> list[tuple[np.ndarray, np.ndarray, int, int, float, tuple[float, float, int]]]:
    """(mv, y, pre, d_max, tau_hi, (k, τ, d)) of each golden record."""
    g = np.load(GOLDEN)
    mv_at, y_at = np.cumsum(np.r_[0, g["mv_len"]]), np.cumsum(np.r_[0, g["y_len"]])
    return [
        (
            g["mv"][mv_at[i] : mv_at[i + 1]],
            g["y"][y_at[i] : y_at[i + 1]],
            int(g["pre"][i]),
            int(g["d_max"][i]),
            float(g["tau_hi"][i]),
            (float(g["k"][i]), float(g["tau"][i]), int(g["d"][i])),
        )
        for i in range(g["pre"].size)
    ]


def test_the_fits_made_by_the_fft_fit_are_found_again() -> None:
    """Every golden record: the same d, and K and τ within 1e-4 of the FFT fit's."""
    records = _records()
    assert len(records) >= 30
    for mv, y, pre, d_max, tau_hi, (k, tau, d) in records:
        fit = tf.FopdtFitter(d_max, 1.0, tau_hi, mv.size).fit(mv, y, pre)
        assert fit is not None
        assert fit.d == d
        assert fit.k == pytest.approx(k, rel=1e-4)
        assert fit.tau_s(1.0) == pytest.approx(tau, rel=1e-4)


def test_a_fitter_made_once_fits_as_fit_fopdt() -> None:
    """One FopdtFitter for records of several lengths gives fit_fopdt's fits, exactly."""
    fitter = tf.FopdtFitter(70, 1.0, 1128.0, 600)
    for mv, y, pre, d_max, tau_hi, _ in _records()[:8]:
        if (d_max, tau_hi) == (70, 1128.0):
            assert fitter.fit(mv, y, pre) == tf.fit_fopdt(mv, y, pre, 70, 1.0, 1128.0)


@pytest.mark.parametrize(("tau_lo", "m"), [(1.0, 50), (1.0, 400), (0.05, 400), (0.02, 7)])
def test_the_discounted_sum_is_a_first_order_filter(tau_lo: float, m: int) -> None:
    """s[j] = φ·s[j−1] + x[j] for every φ of a grid, as scipy's lfilter runs it, in one chunk and in
    many (φ^−l would overflow over 400 samples at τ = 0.05), for one x and for one x per φ."""
    rng = np.random.default_rng(3)
    phis = np.exp(-1.0 / np.geomspace(tau_lo, 900.0, 9))
    pw = tf._Powers(phis, m)
    assert (pw.chunk < m) == (m > 600 * tau_lo + 1)
    x = rng.normal(size=m)
    xs = rng.normal(size=(phis.size, m))
    for got, rows in ((tf._discounted_cumsum(x, pw.decay, pw.grow), [x] * phis.size),
                      (tf._discounted_cumsum(xs, pw.decay, pw.grow), list(xs))):  # fmt: skip
        want = np.array([lfilter([1.0], [1.0, -phi], row) for phi, row in zip(phis, rows, strict=True)])
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * float(np.max(np.abs(want))))


def _direct_sse(u: np.ndarray, t: np.ndarray, pre: int, phi: float, d: int) -> tuple[float, float]:
    """SSE and K for one (φ, d), the regressor simulated sample by sample from rest."""
    z = np.zeros(t.size)
    x = 0.0
    for k in range(t.size):
        x = phi * x + (1.0 - phi) * u[pre - d + k]
        z[k] = x
    k_gain = float(z @ t) / float(z @ z)
    return float(t @ t) - k_gain * float(z @ t), k_gain


def _problem(seed: int, pre: int, n: int) -> tf._Problem:
    rng = np.random.default_rng(seed)
    u = np.r_[np.zeros(pre), np.repeat(rng.normal(size=n // 4 + 1), 4)][: pre + n - 1]
    y = np.cumsum(rng.normal(size=n)) * 0.1
    return tf._Problem(u, y - y[0], pre)


@pytest.mark.parametrize(("pre", "n", "tau_lo"), [(12, 60, 1.0), (30, 200, 1.0), (30, 200, 0.1)])
def test_the_grid_is_the_direct_sum_of_squares(pre: int, n: int, tau_lo: float) -> None:
    """The grid's SSE for every (φ, d) — correlations, window sums run one sample at a time — equals
    the SSE of the regressor simulated directly."""
    prob = _problem(pre + n, pre, n)
    phis = np.exp(-1.0 / np.geomspace(tau_lo, 500.0, 7))
    ds = np.arange(min(pre - 1, n - 3) + 1)
    got = prob.grid(tf._Powers(phis, prob.u.size), ds)
    want = np.array([[_direct_sse(prob.u, prob.t, pre, phi, int(d))[0] for d in ds] for phi in phis])
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * prob.tt)


def test_the_closed_forms_at_a_dead_time_are_the_direct_sum_of_squares() -> None:
    """SSE and K at chosen dead times from the window's correlations equal the direct ones, for τ
    from below a sample to far beyond the record."""
    pre, n = 20, 150
    prob = _problem(7, pre, n)
    ds = np.array([4, 13])
    at_d = tf._AtDeadTimes(prob, ds)
    taus = np.geomspace(0.3, 5000.0, 12).reshape(2, 6)  # row i at dead time ds[i]
    sse, k = at_d.fits(np.log(taus))
    np.testing.assert_array_equal(at_d.sse(np.log(taus)), sse)
    for (row, col), tau in np.ndenumerate(taus):
        want_sse, want_k = _direct_sse(prob.u, prob.t, pre, math.exp(-1.0 / tau), int(ds[row]))
        assert sse[row, col] == pytest.approx(want_sse, rel=1e-9, abs=1e-9 * prob.tt)
        assert k[row, col] == pytest.approx(want_k, rel=1e-9)


def test_a_fopdt_is_recovered_with_a_grid_from_far_below_a_sample() -> None:
    """τ searched from 0.05 samples over a 300-sample record (the discounted sums then run in
    chunks): K, τ and d exactly."""
    rng = np.random.default_rng(11)
    k, phi, d, pre, n = -0.8, math.exp(-1.0 / 9.0), 3, 8, 300
    mv = np.r_[np.full(pre, 1.0), np.repeat(rng.normal(0.0, 1.0, n // 6 + 1), 6)][: pre + n - 1]
    y = np.zeros(n)
    x = k * 1.0
    for i in range(n):
        y[i] = x
        if i < n - 1:
            x = phi * x + (1.0 - phi) * k * mv[pre + i - d]
    fitter = tf.FopdtFitter(6, 0.05, 400.0, mv.size)
    assert fitter.grid.chunk < mv.size
    fit = fitter.fit(mv, y, pre)
    assert fit is not None
    assert (fit.k, fit.tau_s(1.0), fit.d) == (pytest.approx(k, rel=1e-4), pytest.approx(9.0, rel=1e-3), d)


def _regenerate() -> None:
    """The first PER_FILE records each scenario file's AWO-DMC run fits, and fit_fopdt's fits."""
    from blocks.predictive_check import PredictiveCheck
    from configs import PAPER_DIR
    from configs.load import load_scenario
    from runtime.studies.sim import run_scenario

    scenarios = Path(__file__).resolve().parents[1] / "configs" / "scenarios"
    seen: list[tuple[np.ndarray, np.ndarray, int, int, float]] = []
    limit = [0]
    identify = PredictiveCheck._identify

    def capture(self: PredictiveCheck, got: tuple | None) -> object:
        if got is not None and len(seen) < limit[0]:
            _, y, _, mv, pre = got
            seen.append((np.array(mv), np.array(y), int(pre), self.d_max, 4.0 * self.window))
        return identify(self, got)

    PredictiveCheck._identify = capture
    for path in sorted([*PAPER_DIR.glob("*.yaml"), *scenarios.glob("*.yaml")]):
        limit[0] = len(seen) + PER_FILE
        run_scenario(load_scenario(path), path.parent, adapt=True)
    PredictiveCheck._identify = identify
    fits = [tf.fit_fopdt(mv, y, pre, d_max, 1.0, tau_hi) for mv, y, pre, d_max, tau_hi in seen]
    kept = [(rec, f) for rec, f in zip(seen, fits, strict=True) if f is not None]
    GOLDEN.parent.mkdir(exist_ok=True)
    np.savez_compressed(
        GOLDEN,
        mv=np.concatenate([r[0] for r, _ in kept]),
        mv_len=np.array([r[0].size for r, _ in kept]),
        y=np.concatenate([r[1] for r, _ in kept]),
        y_len=np.array([r[1].size for r, _ in kept]),
        pre=np.array([r[2] for r, _ in kept]),
        d_max=np.array([r[3] for r, _ in kept]),
        tau_hi=np.array([r[4] for r, _ in kept]),
        k=np.array([f.k for _, f in kept]),
        tau=np.array([f.tau_s(1.0) for _, f in kept]),
        d=np.array([f.d for _, f in kept]),
    )
    print(f"wrote {GOLDEN}: {len(kept)} records")


if __name__ == "__main__":
    sys.exit(_regenerate())
