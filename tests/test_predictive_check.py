"""The predictive check (blocks/predictive_check.py, blocks/transient_fit.py) against real runs.

The check's forecast is only worth what its closed-loop simulation is: so its replay must
reproduce a recorded transient of the real loop graph, and its forecast with candidate weights
must match what the real loop then did with those weights.
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from blocks.dmc import Dmc
from blocks.predictive_check import APPLY, DECLINE, STAGE, UNPREDICTABLE, PredictiveCheck, TransientRecord
from blocks.transient_fit import fit_fopdt
from configs import PAPER_DIR
from configs.load import load_scenario
from runtime.loop.template import default_window_s
from runtime.studies.sim import SimResult, run_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "configs" / "scenarios"
NO_LIMITS = (math.inf, -math.inf, 0.0, 0.0)


def test_fit_recovers_a_fopdt_from_one_transient() -> None:
    """Open loop, at rest before the change, then an irregular input: K, τ and d exactly."""
    rng = np.random.default_rng(5)
    k, phi, d, pre, n = 1.7, math.exp(-1.0 / 23.0), 7, 12, 150
    mv = np.r_[np.full(pre, 0.3), np.repeat(rng.normal(0.0, 1.0, n // 5 + 1), 5)][: pre + n - 1]
    y = np.zeros(n)
    x = k * 0.3  # at rest at the input before the change
    for i in range(n):
        y[i] = x
        if i < n - 1:
            x = phi * x + (1.0 - phi) * k * mv[pre + i - d]
    fit = fit_fopdt(mv, y, pre, 11, 1.0, 500.0)
    assert fit is not None
    assert (fit.k, fit.tau_s(1.0), fit.d) == (pytest.approx(k, rel=1e-4), pytest.approx(23.0, rel=1e-3), d)
    assert fit.rms < 1e-4  # τ is refined to about 1e-4 of itself
    assert fit_fopdt(np.ones(pre + n - 1), y, pre, 11, 1.0, 500.0) is None  # the input never moved


@cache
def _run(name: str, adapt: bool) -> SimResult:
    path = SCENARIOS / f"{name}.yaml" if (SCENARIOS / f"{name}.yaml").exists() else PAPER_DIR / f"{name}.yaml"
    return run_scenario(load_scenario(path), path.parent, adapt=adapt)


def _check_and_record(
    name: str, adapt: bool, step: int, scans: int
) -> tuple[PredictiveCheck, TransientRecord]:
    """The check built as the loop template builds it, fed the run's trend as the updater is."""
    path = SCENARIOS / f"{name}.yaml" if (SCENARIOS / f"{name}.yaml").exists() else PAPER_DIR / f"{name}.yaml"
    cfg = load_scenario(path)
    ts = cfg.scan_period_s
    s = cfg.loop.step_response(ts, path.parent)
    tun = cfg.loop.dmc
    dmc = Dmc(s, ts, tun.p, tun.m, tun.move_suppression, tun.output_weight)
    window = round(default_window_s(s, ts) / ts)
    check = PredictiveCheck(s, dmc.gain[0], tun.p, ts, window, 60)
    tr = _run(name, adapt).trend
    changes = list(np.nonzero(np.abs(np.diff(tr["sp_target"])) > 0.0)[0] + 1)
    k0 = int(changes[step])
    rec = check.new_record()
    for k in range(k0 + min(scans, window)):
        rec.push(tr["u"][k], tr["pv"][k], tr["sp"][k], tr["mv"][k - 1] if k else tr["mv"][0])
        if k == k0:
            rec.mark_start()
    return check, rec


def test_replay_reproduces_the_real_loop_and_the_forecast_what_it_then_did() -> None:
    """gain_over (plant gain half the model's): from the second transient of plain DMC, the replay
    is the recorded PV, and the forecast with a = 1.6 is the AWO run's transient with a = 1.6."""
    check, rec = _check_and_record("gain_over", adapt=False, step=1, scans=10_000)
    v = check.judge(rec, (1.0, 1.0, 0), (1.6, 1.0, 0), online=False, limits=NO_LIMITS)
    assert v.kind == APPLY
    assert v.replay_error < 1e-3  # the first transient has not quite settled at the change
    assert v.fit is not None and v.fit.d == 10 and v.fit.k == pytest.approx(1.5, rel=1e-4)
    dmc_steps = _steps("gain_over", adapt=False)
    awo_steps = _steps("gain_over", adapt=True)
    # The AWO run applies a = 1.6 at its third change (found in the first transient, confirmed by
    # the second); its transient there is what the forecast says, in the forecast's units (|Δr| = 1).
    assert _run("gain_over", True).updates[0]["a"] == pytest.approx(1.6)
    assert v.current is not None and v.candidate is not None
    assert v.current.iae == pytest.approx(dmc_steps[1]["iae"], rel=0.05)
    # Within 8 %: the forecast starts the candidate from rest; the real transient started from
    # the end of the one before.
    assert v.candidate.iae == pytest.approx(awo_steps[2]["iae"], rel=0.08)
    assert v.candidate.overshoot * 100.0 == pytest.approx(awo_steps[2]["overshoot_pct"], abs=0.5)


def _steps(name: str, adapt: bool) -> list[dict[str, float]]:
    from runtime.studies.analysis import step_metrics

    return step_metrics(_run(name, adapt).trend, 1.0, 0.0)


def test_an_online_update_too_late_to_help_is_staged() -> None:
    """gain_under_noisy: 23 s into the first transient the overshoot is beyond the limit, but a
    lower a from there would only slow the return: STAGE, not APPLY."""
    check, rec = _check_and_record("gain_under_noisy", adapt=False, step=0, scans=24)
    v = check.judge(rec, (1.0, 1.0, 0), (0.706, 1.0, 0), online=True, limits=NO_LIMITS)
    assert v.kind == STAGE
    assert v.candidate is not None and v.current is not None and v.candidate.iae > v.current.iae


def test_an_online_update_that_saves_the_transient_is_applied() -> None:
    """sim_a (plain DMC unstable): 19 s into the first transient a = 0.44 cuts the forecast IAE
    several-fold."""
    check, rec = _check_and_record("sim_a", adapt=False, step=0, scans=20)
    v = check.judge(rec, (1.0, 1.0, 0), (0.439, 1.0, 0), online=True, limits=NO_LIMITS)
    assert v.kind == APPLY
    assert v.candidate is not None and v.current is not None
    assert v.candidate.iae < 0.5 * v.current.iae


def test_a_structural_candidate_is_forecast_worse_and_declined() -> None:
    """structural_sopdt: the slope ratio's a = 1.6, n = 9 on the FOPDT identified from a whole
    transient: far more overshoot than without it."""
    check, rec = _check_and_record("structural_sopdt", adapt=False, step=0, scans=10_000)
    v = check.judge(rec, (1.0, 1.0, 0), (1.6, 1.0, 9), online=False, limits=NO_LIMITS)
    assert v.kind == DECLINE
    assert v.candidate is not None and v.current is not None
    assert v.candidate.overshoot > v.current.overshoot + 0.2


def test_the_record_reads_back_what_was_pushed_across_the_wrap() -> None:
    """since_start against the scans pushed, for every start, length and pre of a small ring: u, y,
    r from the change, mv from pre scans before it to the scan before now, pre cut to the ring."""
    size = 7
    for total in range(2, 3 * size):
        for start in range(total):
            rec = TransientRecord(size)
            for k in range(total):
                rec.push(10.0 + k, 20.0 + k, 30.0 + k, k - 1.0)  # mv of scan k − 1
                if k == start:
                    rec.mark_start()
            for pre in range(1, 5):
                for drop in (False, True):
                    got = rec.since_start(pre, drop)
                    end = total - int(drop)
                    cut = min(pre, size - (end - start))
                    if end - start < 2 or cut < 1 or start < 1:
                        assert got is None
                        continue
                    assert got is not None
                    u, y, r, mv, got_pre = got
                    assert got_pre == cut
                    scans = np.arange(start, end)
                    np.testing.assert_array_equal(u, 10.0 + scans)
                    np.testing.assert_array_equal(y, 20.0 + scans)
                    np.testing.assert_array_equal(r, 30.0 + scans)
                    before = np.arange(start - cut, end - 1, dtype=float)
                    np.testing.assert_array_equal(mv, np.maximum(before, 0.0))  # at rest before scan 0


def test_a_record_too_short_is_unpredictable() -> None:
    check, rec = _check_and_record("gain_over", adapt=False, step=0, scans=1)
    assert check.judge(rec, (1.0, 1.0, 0), (1.6, 1.0, 0), online=True, limits=NO_LIMITS).kind == UNPREDICTABLE
