"""Unit tests per block, at their boundaries, against values worked out from each block's equations."""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import pytest

from blocks import status
from blocks import weight_updater as wu
from blocks.analog_input import AnalogInput
from blocks.base import defaults
from blocks.dead_time_shifter import DeadTimeShifter
from blocks.model_predictor import ModelPredictor
from blocks.output_limiter import OutputLimiter
from blocks.output_weighting import OutputWeighting
from blocks.peak_detector import PeakDetector
from blocks.setpoint import SetpointLimiter
from blocks.step_model import fopdt_step
from blocks.weight_updater import WeightUpdater

NAN = math.nan
INF = math.inf


def run(blk: Any, seq: Iterable[Mapping[str, Any]], state: Any = None) -> tuple[list[dict[str, Any]], Any]:
    """Step ``blk`` through ``seq`` (each item overrides the block's default inputs)."""
    base = defaults(blk.INPUTS)
    st = blk.initial_state() if state is None else state
    outs = []
    for item in seq:
        out, st = blk.step(st, {**base, **item})
        outs.append(dict(out))
    return outs, st


# == SetpointLimiter =================================================================================


@pytest.mark.parametrize(
    ("target", "lo", "hi", "sp", "code"),
    [
        (5.0, 0.0, 10.0, 5.0, status.GOOD),
        (10.0, 0.0, 10.0, 10.0, status.GOOD),  # on the limit: not clamped
        (0.0, 0.0, 10.0, 0.0, status.GOOD),
        (10.5, 0.0, 10.0, 10.0, status.GOOD_CLAMPED),
        (-3.0, 0.0, 10.0, 0.0, status.GOOD_CLAMPED),
        (1e9, -INF, INF, 1e9, status.GOOD),
    ],
)
def test_setpoint_clamp(target: float, lo: float, hi: float, sp: float, code: int) -> None:
    """The working setpoint is the target clamped to [sp_lo_lim, sp_hi_lim]; clamping is reported."""
    outs, _ = run(
        SetpointLimiter(1.0, sp_init=5.0), [{"sp_target": target, "sp_lo_lim": lo, "sp_hi_lim": hi}]
    )
    assert outs[0]["sp"] == sp
    assert outs[0]["sp_goal"] == sp
    assert outs[0]["sp_status"] == code


@pytest.mark.parametrize(
    ("start", "target", "rate_up", "rate_dn", "ts", "expected"),
    [
        (0.0, 5.0, 2.0, 0.0, 0.5, [1.0, 2.0, 3.0, 4.0, 5.0, 5.0]),  # ramp up by rate·Ts per scan
        (5.0, 0.0, 0.0, 4.0, 0.5, [3.0, 1.0, 0.0, 0.0]),  # ramp down, last step shorter
        (0.0, 5.0, 0.0, 4.0, 0.5, [5.0, 5.0]),  # a down rate does not slow a rise
        (5.0, 0.0, 2.0, 0.0, 0.5, [0.0, 0.0]),  # an up rate does not slow a fall
        (0.0, 5.0, 0.0, 0.0, 1.0, [5.0, 5.0]),  # rate 0 = no ramp
    ],
)
def test_setpoint_ramp(
    start: float, target: float, rate_up: float, rate_dn: float, ts: float, expected: list[float]
) -> None:
    """The working setpoint moves toward the target at most rate·Ts per scan in each direction."""
    blk = SetpointLimiter(ts, sp_init=start)
    inp = {"sp_target": target, "sp_rate_up": rate_up, "sp_rate_dn": rate_dn}
    outs, _ = run(blk, [inp] * len(expected))
    assert [o["sp"] for o in outs] == pytest.approx(expected, abs=1e-12)
    assert all(o["sp_goal"] == target for o in outs)
    ramping = [o["sp_status"] == status.GOOD_CLAMPED for o in outs]
    assert ramping == [abs(e - target) > 1e-12 for e in expected]


def test_setpoint_first_target_without_ramp_when_uninitialised() -> None:
    """With sp_init NaN the first usable target is taken at once, then ramps apply."""
    outs, _ = run(
        SetpointLimiter(1.0), [{"sp_target": 50.0, "sp_rate_up": 1.0}, {"sp_target": 60.0, "sp_rate_up": 1.0}]
    )
    assert [o["sp"] for o in outs] == [50.0, 51.0]


def test_setpoint_nan_target_holds() -> None:
    """A NaN target holds the last working setpoint (Uncertain), and is Bad before any target."""
    outs, _ = run(SetpointLimiter(1.0), [{"sp_target": NAN}, {"sp_target": 3.0}, {"sp_target": NAN}])
    assert math.isnan(outs[0]["sp"])
    assert outs[0]["sp_status"] == status.BAD
    assert outs[1]["sp"] == 3.0
    assert outs[2]["sp"] == 3.0
    assert outs[2]["sp_status"] == status.UNCERTAIN_LAST_USABLE_VALUE


def test_setpoint_nan_target_does_not_interrupt_ramp_state() -> None:
    """A NaN target mid-ramp holds, and the ramp then continues from the held value."""
    blk = SetpointLimiter(1.0, sp_init=0.0)
    seq = [{"sp_target": 10.0, "sp_rate_up": 1.0}, {"sp_target": NAN}, {"sp_target": 10.0, "sp_rate_up": 1.0}]
    outs, _ = run(blk, seq)
    assert [o["sp"] for o in outs] == [1.0, 1.0, 2.0]


def test_setpoint_rejects_bad_period() -> None:
    """ts_s ≤ 0 is a configuration error."""
    with pytest.raises(ValueError, match="ts_s"):
        SetpointLimiter(0.0)


# == DeadTimeShifter ================================================================================


def _xs(n: int) -> list[float]:
    """A sequence with no repeated values, so every shift is visible."""
    return [float(i * i + 1) for i in range(n)]


def test_shifter_zero_delay_is_identity() -> None:
    """n = 0 passes every value through in the same scan."""
    xs = _xs(20)
    outs, _ = run(DeadTimeShifter(5, y_init=-1.0), [{"x": x, "n": 0} for x in xs])
    assert [o["y"] for o in outs] == xs


@pytest.mark.parametrize("n", [1, 2, 5])
def test_shifter_constant_delay(n: int) -> None:
    """With n constant the output is x(k − n), and y_init until the line has filled."""
    xs = _xs(30)
    outs, _ = run(DeadTimeShifter(5, y_init=-1.0), [{"x": x, "n": n} for x in xs])
    expected = [-1.0] * n + xs[:-n]
    assert [o["y"] for o in outs] == expected
    assert all(o["n_act"] == n for o in outs)


def test_shifter_uninitialised_repeats_first_value() -> None:
    """With y_init NaN the first value is sent at once and held until x(k − n) is available."""
    xs = _xs(10)
    outs, _ = run(DeadTimeShifter(5), [{"x": x, "n": 2} for x in xs])
    assert [o["y"] for o in outs] == [xs[0], xs[0], *xs[:-2]]


@pytest.mark.parametrize(("n0", "n1"), [(0, 3), (2, 5), (1, 2)])
def test_shifter_growing_delay_fills_gap_without_bump(n0: int, n1: int) -> None:
    """When n grows by Δ the last output repeats for Δ scans, then x(k − n) continues."""
    xs = _xs(40)
    k_switch = 20
    seq = [{"x": x, "n": n0 if k < k_switch else n1} for k, x in enumerate(xs)]
    ys = [o["y"] for o in run(DeadTimeShifter(10, 0.0), seq)[0]]
    assert ys[:k_switch] == [0.0] * n0 + xs[: k_switch - n0]
    gap = n1 - n0
    held = xs[k_switch - 1 - n0]
    assert ys[k_switch : k_switch + gap] == [held] * gap
    assert ys[k_switch + gap :] == [xs[k - n1] for k in range(k_switch + gap, len(xs))]
    # no bump: after the gap the output continues with the sample right after the held one
    assert ys[k_switch + gap] == xs[k_switch - n0]


@pytest.mark.parametrize(("n0", "n1"), [(5, 2), (3, 0)])
def test_shifter_shrinking_delay_jumps_ahead(n0: int, n1: int) -> None:
    """When n shrinks the oldest values are dropped and the output is x(k − n) at once."""
    xs = _xs(40)
    k_switch = 20
    seq = [{"x": x, "n": n0 if k < k_switch else n1} for k, x in enumerate(xs)]
    ys = [o["y"] for o in run(DeadTimeShifter(10, 0.0), seq)[0]]
    assert ys[k_switch:] == [xs[k - n1] for k in range(k_switch, len(xs))]


@pytest.mark.parametrize(("n", "n_act"), [(-4, 0), (0, 0), (3, 3), (4, 3), (100, 3)])
def test_shifter_delay_clamped(n: int, n_act: int) -> None:
    """The delay in effect is n clamped to [0, n_max]."""
    xs = _xs(15)
    outs, _ = run(DeadTimeShifter(3, 0.0), [{"x": x, "n": n} for x in xs])
    assert all(o["n_act"] == n_act for o in outs)
    assert [o["y"] for o in outs][n_act:] == xs[: len(xs) - n_act]


def test_shifter_disabled_passes_through_and_refills() -> None:
    """enable False sends x straight through; resuming holds that value n scans, then x(k − n)."""
    xs = _xs(30)
    n = 3
    seq = [{"x": x, "n": n, "enable": not 10 <= k < 15} for k, x in enumerate(xs)]
    ys = [o["y"] for o in run(DeadTimeShifter(5, 0.0), seq)[0]]
    assert ys[10:15] == xs[10:15]
    assert ys[15:18] == [xs[14]] * n
    assert ys[18:] == [xs[k - n] for k in range(18, 30)]


def test_shifter_rejects_negative_n_max() -> None:
    """n_max < 0 is a configuration error."""
    with pytest.raises(ValueError, match="n_max"):
        DeadTimeShifter(-1)


# == OutputWeighting =================================================================================


def test_weighting_b1_deviation_form_with_refs_at_sp_change() -> None:
    """For b = 1, u_p = u_p,ref + a·(u − u_ref), with the refs the previous scan's u and u_p at sp_change."""
    u = [2.0, 2.5, 3.0, 3.4, 3.0, 4.0, 1.0]
    a = [1.0, 1.0, 0.5, 0.5, 0.5, 0.5, 0.5]
    change = [False, False, True, False, False, False, False]
    seq = [{"u": ui, "a": ai, "sp_change": c} for ui, ai, c in zip(u, a, change, strict=True)]
    outs, _ = run(OutputWeighting(1.0, out_init=2.0), seq)
    u_ref, up_ref = 2.5, 2.5  # u and u_p of the scan before the change
    expected = [2.0, 2.5] + [up_ref + 0.5 * (ui - u_ref) for ui in u[2:]]
    assert [o["up"] for o in outs] == pytest.approx(expected, abs=1e-12)


def test_weighting_second_sp_change_recaptures_refs() -> None:
    """Each sp change captures new refs, so a new weight never bumps the output at the change."""
    u = [0.0, 1.0, 1.0, 2.0, 2.0, 3.0]
    a = [2.0, 2.0, 2.0, 2.0, 0.5, 0.5]
    change = [True, False, False, False, True, False]
    seq = [{"u": ui, "a": ai, "sp_change": c} for ui, ai, c in zip(u, a, change, strict=True)]
    ups = [o["up"] for o in run(OutputWeighting(1.0, out_init=0.0), seq)[0]]
    assert ups[:4] == pytest.approx([0.0, 2.0, 2.0, 4.0])
    # at the second change the refs are (u, u_p) = (2, 4): no jump, then moves scaled by 0.5
    assert ups[4:] == pytest.approx([4.0, 4.5])


def test_weighting_not_in_auto_weights_scale_moves_only() -> None:
    """Outside AUTO the refs follow, so u_p(k) = u_p(k−1) + a·(u(k) − u(k−1))."""
    u = [1.0, 1.5, 0.5, 0.5, 2.0]
    seq = [{"u": ui, "a": 2.0, "in_auto": False} for ui in u]
    ups = [o["up"] for o in run(OutputWeighting(1.0, out_init=1.0), seq)[0]]
    expected, up_prev, u_prev = [], 1.0, 1.0
    for ui in u:
        up_prev = up_prev + 2.0 * (ui - u_prev)
        u_prev = ui
        expected.append(up_prev)
    assert ups == pytest.approx(expected)


def test_weighting_man_to_auto_keeps_last_man_refs() -> None:
    """Entering AUTO without an sp change keeps the refs of the last MAN scan: no bump."""
    u = [1.0, 3.0, 3.0, 4.0]
    auto = [False, False, True, True]
    seq = [{"u": ui, "a": 2.0, "in_auto": au} for ui, au in zip(u, auto, strict=True)]
    ups = [o["up"] for o in run(OutputWeighting(1.0, out_init=1.0), seq)[0]]
    assert ups == pytest.approx([1.0, 5.0, 5.0, 7.0])


@pytest.mark.parametrize("a", [0.5, 1.0, 2.5])
@pytest.mark.parametrize(("hi", "lo", "r_up", "r_dn"), [(10.0, -4.0, 0.4, 0.2), (6.0, 1.0, 0.0, 1.0)])
def test_weighting_b1_mapped_limits(a: float, hi: float, lo: float, r_up: float, r_dn: float) -> None:
    """For b = 1: u_hi = u + (OUT_HI − u_p)/a, u_lo likewise, u_rate = OUT_RATE/a (0 stays 0)."""
    seq = [
        {"u": 3.0, "a": a, "sp_change": True},
        {"u": 3.8, "a": a, "out_hi_lim": hi, "out_lo_lim": lo, "out_rate_up": r_up, "out_rate_dn": r_dn},
    ]
    out = run(OutputWeighting(0.5, out_init=2.0), seq)[0][-1]
    up = 2.0 + a * (3.8 - 2.0)  # refs at the change: the initial (2, 2)
    assert out["up"] == pytest.approx(up)
    assert out["u_hi_lim"] == pytest.approx(3.8 + (hi - up) / a)
    assert out["u_lo_lim"] == pytest.approx(3.8 + (lo - up) / a)
    assert out["u_rate_up"] == pytest.approx(r_up / a)
    assert out["u_rate_dn"] == pytest.approx(r_dn / a)
    assert math.isnan(out["u_man"])


def test_weighting_infinite_limits_stay_infinite() -> None:
    """Unbounded OUT limits map to unbounded u limits for any weights."""
    for b in (1.0, 0.6):
        out = run(OutputWeighting(1.0), [{"u": 1.0, "a": 0.7, "b": b}])[0][0]
        assert out["u_hi_lim"] == INF
        assert out["u_lo_lim"] == -INF


def _weighting_at(
    a: float, b: float, u1: float
) -> tuple[OutputWeighting, Any, dict[str, Any], dict[str, Any]]:
    """A weighting with refs (u, u_p) = (2, 3) captured at an sp change, then stepped to u1, limits set."""
    blk = OutputWeighting(0.5, out_init=0.0)
    seq = [
        {"u": 1.0, "in_auto": False},  # MAN, a = 1: u_p = 1
        {"u": 2.0, "a": 2.0, "in_auto": False},  # MAN, a = 2: u_p = 1 + 2·1 = 3
        {"u": 2.0, "a": a, "b": b, "sp_change": True},  # refs (2, 3)
    ]
    outs, st = run(blk, seq)
    assert outs[-1]["up"] == pytest.approx(3.0)
    limits = {"out_hi_lim": 9.0, "out_lo_lim": -2.0, "out_rate_up": 0.8, "out_rate_dn": 1.4}
    inp = {**defaults(blk.INPUTS), "a": a, "b": b, **limits, "u": u1, "out_man": 4.5}
    out, st = blk.step(st, inp)
    return blk, st, dict(out), inp


@pytest.mark.parametrize("b", [0.5, 0.8, 1.0, 1.7, 2.5])
@pytest.mark.parametrize("a", [0.6, 1.4])
@pytest.mark.parametrize("u1", [2.7, 1.2])
def test_weighting_inverse_map_is_consistent(a: float, b: float, u1: float) -> None:
    """Feeding back a mapped u-space value gives the plant value it came from: forward(inverse(x)) == x."""
    blk, st, out, inp = _weighting_at(a, b, u1)
    u_ref, up_ref = 2.0, 3.0  # u and u_p of the scan before the sp change
    d = a * (u1 - u_ref)
    assert out["up"] == pytest.approx(up_ref + math.copysign(abs(d) ** b, d), abs=1e-12)
    checks = {
        "u_hi_lim": 9.0,
        "u_lo_lim": -2.0,
        "u_man": 4.5,
    }
    ts = 0.5
    for port, plant_value in checks.items():
        out2, _ = blk.step(copy.deepcopy(st), {**inp, "u": out[port], "out_man": NAN})
        assert out2["up"] == pytest.approx(plant_value, abs=1e-9), port
    up_next, _ = blk.step(copy.deepcopy(st), {**inp, "u": u1 + out["u_rate_up"] * ts, "out_man": NAN})
    assert up_next["up"] == pytest.approx(out["up"] + 0.8 * ts, abs=1e-9)
    dn_next, _ = blk.step(copy.deepcopy(st), {**inp, "u": u1 - out["u_rate_dn"] * ts, "out_man": NAN})
    assert dn_next["up"] == pytest.approx(out["up"] - 1.4 * ts, abs=1e-9)


@pytest.mark.parametrize("a", [0.0, -1.0, NAN, INF])
def test_weighting_invalid_a_is_one(a: float) -> None:
    """A weight that is not a positive finite number is treated as 1 (no scaling)."""
    seq = [{"u": 0.0, "a": a, "sp_change": True}, {"u": 2.0, "a": a}]
    assert run(OutputWeighting(1.0), seq)[0][-1]["up"] == pytest.approx(2.0)


# == OutputLimiter ===================================================================================


@pytest.mark.parametrize(
    ("last", "x", "hi", "lo", "r_up", "r_dn", "ts", "out", "limited"),
    [
        (5.0, 6.0, 10.0, 0.0, 0.0, 0.0, 1.0, 6.0, False),
        (5.0, 12.0, 10.0, 0.0, 0.0, 0.0, 1.0, 10.0, True),
        (5.0, -3.0, 10.0, 0.0, 0.0, 0.0, 1.0, 0.0, True),
        (5.0, 9.0, 10.0, 0.0, 1.0, 0.0, 2.0, 7.0, True),  # rise limited to rate·Ts
        (5.0, 7.0, 10.0, 0.0, 1.0, 0.0, 2.0, 7.0, False),  # exactly rate·Ts
        (5.0, 1.0, 10.0, 0.0, 0.0, 0.5, 2.0, 4.0, True),  # fall limited
        (5.0, 1.0, 10.0, 0.0, 0.5, 0.0, 2.0, 1.0, False),  # an up rate does not limit a fall
        (5.0, 5.0, 3.0, 0.0, 0.1, 0.1, 1.0, 3.0, True),  # limits moved below: onto them at once
        (5.0, 5.0, 10.0, 8.0, 0.1, 0.1, 1.0, 8.0, True),  # limits moved above: onto them at once
        (NAN, 42.0, 10.0, 0.0, 0.1, 0.1, 1.0, 10.0, True),  # no history: position limits only
        (NAN, 4.0, 10.0, 0.0, 0.1, 0.1, 1.0, 4.0, False),
    ],
)
def test_output_limiter_table(
    last: float,
    x: float,
    hi: float,
    lo: float,
    r_up: float,
    r_dn: float,
    ts: float,
    out: float,
    limited: bool,
) -> None:
    """Position limits clamp at once; rates limit each move to rate·Ts; the limiter says when it acted."""
    blk = OutputLimiter(ts, out_init=last)
    o = run(blk, [{"x": x, "hi": hi, "lo": lo, "rate_up": r_up, "rate_dn": r_dn}])[0][0]
    assert o["out"] == pytest.approx(out, abs=1e-12)
    assert o["limited"] is limited
    assert o["out_status"] == (status.GOOD_CLAMPED if limited else status.GOOD)


@pytest.mark.parametrize(("last", "held"), [(3.0, 3.0), (NAN, 0.0)])
def test_output_limiter_nan_request_holds(last: float, held: float) -> None:
    """A non-finite request holds the last output (0 before any), flagged Bad."""
    o, _ = run(OutputLimiter(1.0, out_init=last), [{"x": NAN}, {"x": INF}])
    assert [v["out"] for v in o] == [held, held]
    assert all(v["out_status"] == status.BAD for v in o)


def test_output_limiter_ramps_over_scans() -> None:
    """A large step is spread over scans at rate·Ts until reached."""
    outs, _ = run(OutputLimiter(0.5, out_init=0.0), [{"x": 1.0, "rate_up": 0.8}] * 4)
    assert [o["out"] for o in outs] == pytest.approx([0.4, 0.8, 1.0, 1.0])


# == AnalogInput =====================================================================================


@pytest.mark.parametrize(
    ("raw", "raw_status", "expected"),
    [
        (50.0, status.GOOD, status.GOOD),
        (NAN, status.GOOD, status.BAD),
        (INF, status.GOOD, status.BAD),
        (-INF, status.GOOD, status.BAD),
        (NAN, status.BAD_NO_COMMUNICATION, status.BAD_NO_COMMUNICATION),  # a Bad code is kept
        (50.0, status.BAD_SENSOR_FAILURE, status.BAD_SENSOR_FAILURE),
        (50.0, status.UNCERTAIN_LAST_USABLE_VALUE, status.UNCERTAIN_LAST_USABLE_VALUE),
        (110.0, status.GOOD, status.GOOD),  # at the edge of the 10 % margin
        (-10.0, status.GOOD, status.GOOD),
        (110.001, status.GOOD, status.BAD_OUT_OF_RANGE),
        (-10.001, status.GOOD, status.BAD_OUT_OF_RANGE),
        (500.0, status.UNCERTAIN_LAST_USABLE_VALUE, status.BAD_OUT_OF_RANGE),
        (500.0, status.BAD_SENSOR_FAILURE, status.BAD_SENSOR_FAILURE),
    ],
)
def test_analog_input_status(raw: float, raw_status: int, expected: int) -> None:
    """NaN/inf → Bad, beyond the range ± margin → BadOutOfRange, otherwise the read status passes."""
    o = run(AnalogInput(0.0, 100.0, range_margin=0.1), [{"raw": raw, "raw_status": raw_status}])[0][0]
    assert o["pv_status"] == expected
    assert o["pv"] == raw or (math.isnan(raw) and math.isnan(o["pv"]))


def test_analog_input_default_range_accepts_any_finite_value() -> None:
    """Without a range every finite value with a Good read stays Good."""
    o = run(AnalogInput(), [{"raw": -1e300, "raw_status": status.GOOD}])[0][0]
    assert o["pv_status"] == status.GOOD


def test_analog_input_rejects_empty_range() -> None:
    """eu_lo ≥ eu_hi is a configuration error."""
    with pytest.raises(ValueError, match="eu_lo"):
        AnalogInput(5.0, 5.0)


# == ModelPredictor ==================================================================================


def _convolution(s: np.ndarray, u: list[float], u_init: float, y0: float) -> list[float]:
    """ŷ(k) = y0 + Σ_{j<k} s_{k−j}·Δu(j), with s held at s_N beyond the model length."""
    n = len(s)
    du = np.diff(np.concatenate(([u_init], u)))
    out = []
    for k in range(len(u)):
        total = y0
        for j in range(k):
            lag = k - j
            total += (s[lag - 1] if lag <= n else s[-1]) * du[j]
        out.append(total)
    return out


def test_model_predictor_is_convolution() -> None:
    """ŷ equals a direct convolution of the step response with the moves, beyond N included."""
    s = fopdt_step(1.7, 6.0, 2.0, 1.0, 25)
    rng = np.random.default_rng(3)
    u = list(np.round(rng.normal(0.0, 1.0, 60), 3))
    outs, _ = run(ModelPredictor(s, u_init=0.4), [{"u": ui, "y_init": 12.0} for ui in u])
    np.testing.assert_allclose([o["yhat"] for o in outs], _convolution(s, u, 0.4, 12.0), atol=1e-10)


def test_model_predictor_has_no_feedthrough_from_u() -> None:
    """ŷ(k) does not depend on u(k): two different u in the same scan give the same ŷ."""
    s = fopdt_step(1.0, 4.0, 0.0, 1.0, 10)
    blk = ModelPredictor(s)
    _, st = run(blk, [{"u": 1.0, "y_init": 0.0}, {"u": 2.0}])
    a, _ = blk.step(copy.deepcopy(st), {"u": -50.0, "y_init": 0.0})
    b, _ = blk.step(copy.deepcopy(st), {"u": 50.0, "y_init": 0.0})
    assert a["yhat"] == b["yhat"]
    assert a["yhat"] == pytest.approx(_convolution(s, [1.0, 2.0, 0.0], 0.0, 0.0)[2])


def test_model_predictor_waits_for_y_init_tracking_u() -> None:
    """ŷ is NaN until y_init is finite; moves made while waiting are not in the prediction."""
    s = fopdt_step(2.0, 3.0, 0.0, 1.0, 15)
    seq = [
        {"u": 5.0, "y_init": NAN},
        {"u": 7.0, "y_init": NAN},
        {"u": 7.0, "y_init": 1.0},
        {"u": 8.0, "y_init": 9.0},
    ]
    seq += [{"u": 8.0, "y_init": 9.0}] * 5
    yh = [o["yhat"] for o in run(ModelPredictor(s, u_init=0.0), seq)[0]]
    assert math.isnan(yh[0])
    assert math.isnan(yh[1])
    u = [7.0, 8.0, 8.0, 8.0, 8.0, 8.0, 8.0]
    np.testing.assert_allclose(yh[2:], _convolution(s, u, 7.0, 1.0), atol=1e-12)


# == PeakDetector ====================================================================================

TS = 1.0
SMOOTH = 3


def _deriv(x: np.ndarray, sgn: int, n: int = SMOOTH) -> np.ndarray:
    """Sign-corrected smoothed derivative (x(k) − x(k−n))/(n·Ts); NaN for the first n samples."""
    d = np.full(x.size, np.nan)
    d[n:] = (x[n:] - x[:-n]) / (n * TS) * sgn
    return d


def _ybar(x: np.ndarray, n: int = SMOOTH) -> np.ndarray:
    """Causal moving average of the last n samples."""
    out = np.full(x.size, np.nan)
    for j in range(n - 1, x.size):
        out[j] = x[j - n + 1 : j + 1].mean()
    return out


def _first_order(i: np.ndarray, gain: float, theta: float, tau: float) -> np.ndarray:
    return np.where(i > theta, gain * (1.0 - np.exp(-np.maximum(i - theta, 0.0) / tau)), 0.0)


def _second_order(i: np.ndarray, zeta: float, omega: float, theta: float) -> np.ndarray:
    t = np.maximum(i - theta, 0.0)
    wd = omega * math.sqrt(1.0 - zeta * zeta)
    r = 1.0 - np.exp(-zeta * omega * t) * (
        np.cos(wd * t) + zeta / math.sqrt(1.0 - zeta * zeta) * np.sin(wd * t)
    )
    return np.where(i > theta, r, 0.0)


def _drive(
    det: PeakDetector, y: np.ndarray, yhat: np.ndarray, sp: np.ndarray, y_status: Any = None
) -> list[dict[str, Any]]:
    codes = [status.GOOD] * y.size if y_status is None else y_status
    outs, _ = run(
        det, [{"y": y[j], "yhat": yhat[j], "sp": sp[j], "y_status": codes[j]} for j in range(y.size)]
    )
    return outs


def _pulses(outs: list[dict[str, Any]], port: str) -> list[int]:
    return [j for j, o in enumerate(outs) if o[port]]


def _lobe_peaks(d: np.ndarray, start: int, stop: int) -> list[tuple[int, float]]:
    """(index, value) of the maximum of each positive lobe of d in [start, stop)."""
    peaks: list[tuple[int, float]] = []
    j = start
    while j < stop:
        if d[j] > 0.0:
            k = j
            while k < stop and d[k] > 0.0:
                k += 1
            seg = d[j:k]
            peaks.append((j + int(np.argmax(seg)), float(seg.max())))
            j = k
        else:
            j += 1
    return peaks


K0 = 20  # scan of the setpoint change
WIN = 150


def _scenario(direction: int) -> dict[str, Any]:
    """y: gain 1.3, θ 6, τ 15; ŷ: gain 1.0, θ 10, τ 20; an sp step of 2·direction at K0."""
    n = K0 + WIN + 40
    i = np.arange(n, dtype=float) - K0
    dr = 2.0 * direction
    sp = np.where(i >= 0, 5.0 + dr, 5.0)
    y = 5.0 + dr * _first_order(i, 1.3, 6.0, 15.0)
    yhat = 5.0 + dr * _first_order(i, 1.0, 10.0, 20.0)
    return {"y": y, "yhat": yhat, "sp": sp, "dr": dr, "r": 5.0 + dr}


def _onset(d: np.ndarray, thr: float) -> int:
    return K0 + int(np.argmax(d[K0:] > thr))


@pytest.mark.parametrize("direction", [1, -1])
def test_peak_detector_onsets_and_first_peaks_of_first_order_responses(direction: int) -> None:
    """Onsets, n = onset(ŷ′) − onset(y′) and first peaks match an independent computation."""
    sc = _scenario(direction)
    outs = _drive(PeakDetector(TS, WIN), sc["y"], sc["yhat"], sc["sp"])
    dy, dyh = _deriv(sc["y"], direction), _deriv(sc["yhat"], direction)
    thr = 0.001 * abs(sc["dr"])
    on_y, on_yh = _onset(dy, thr), _onset(dyh, thr)
    assert on_yh - on_y == 4  # the dead times differ by 4 samples
    assert _pulses(outs, "sp_change") == [K0]
    assert _pulses(outs, "onsets") == [max(on_y, on_yh)]
    assert outs[-1]["n_detected"] == on_yh - on_y
    assert outs[-1]["yhat_onset_k"] - outs[-1]["y_onset_k"] == on_yh - on_y

    (py_k, py), *_ = _lobe_peaks(dy, K0, K0 + WIN)
    (pyh_k, pyh), *_ = _lobe_peaks(dyh, K0, K0 + WIN)
    # a peak is confirmed once the derivative has fallen 10 % below it (no noise: no extra margin)
    conf_y = next(j for j in range(py_k, K0 + WIN) if dy[j] < 0.9 * py)
    conf_yh = next(j for j in range(pyh_k, K0 + WIN) if dyh[j] < 0.9 * pyh)
    assert _pulses(outs, "first_peak") == [max(conf_y, conf_yh)]
    at = outs[max(conf_y, conf_yh)]
    assert at["y1"] == pytest.approx(py, rel=1e-12)
    assert at["yhat1"] == pytest.approx(pyh, rel=1e-12)
    assert at["y1_k"] - at["y_onset_k"] == py_k - on_y
    assert at["yhat1_k"] - at["yhat_onset_k"] == pyh_k - on_yh
    # the first-order peak is the slope over the first smoothing interval after the dead time
    assert py == pytest.approx(2.0 * 1.3 * (1.0 - math.exp(-3.0 / 15.0)) / 3.0, rel=1e-12)
    assert _pulses(outs, "second_peak") == []


@pytest.mark.parametrize("direction", [1, -1])
def test_peak_detector_metrics_and_done_at_window_end(direction: int) -> None:
    """Overshoot and IAE over the window equal a direct computation, and done/complete pulse at its end."""
    sc = _scenario(direction)
    outs = _drive(PeakDetector(TS, WIN), sc["y"], sc["yhat"], sc["sp"])
    end = K0 + WIN - 1  # the window is WIN scans, the change scan included
    assert _pulses(outs, "done") == [end]
    assert outs[end]["complete"] is True
    assert outs[end]["direction"] == direction
    assert outs[end]["active"] is False
    assert all(o["active"] for o in outs[K0:end])
    ybar = _ybar(sc["y"])[K0 : end + 1]
    dr = abs(sc["dr"])
    overshoot = max(0.0, float(np.max(direction * (ybar - sc["r"]))) / dr)
    iae = float(np.sum(np.abs(sc["r"] - ybar))) * TS / dr
    assert overshoot == pytest.approx(0.3, rel=1e-3)  # gain 1.3 settles 30 % beyond the setpoint
    assert outs[end]["overshoot"] == pytest.approx(overshoot, rel=1e-12)
    assert outs[end]["iae"] == pytest.approx(iae, rel=1e-12)
    assert outs[end]["valid"] is True


def test_peak_detector_second_peaks_of_oscillating_responses() -> None:
    """Second peaks of y′ and ŷ′ are the maxima of their second positive lobes."""
    n = K0 + 200
    i = np.arange(n, dtype=float) - K0
    sp = np.where(i >= 0, 1.0, 0.0)
    y = _second_order(i, 0.15, 0.1, 3.0)
    yhat = _second_order(i, 0.25, 0.12, 5.0)
    outs = _drive(PeakDetector(TS, 200.0), y, yhat, sp)
    dy, dyh = _deriv(y, 1), _deriv(yhat, 1)
    lobes_y = _lobe_peaks(dy, K0, n)
    lobes_yh = _lobe_peaks(dyh, K0, n)
    assert len(_pulses(outs, "second_peak")) == 1
    at = outs[_pulses(outs, "second_peak")[0]]
    assert at["y1"] == pytest.approx(lobes_y[0][1], rel=1e-12)
    assert at["yhat1"] == pytest.approx(lobes_yh[0][1], rel=1e-12)
    assert at["y2"] == pytest.approx(lobes_y[1][1], rel=1e-12)
    assert at["yhat2"] == pytest.approx(lobes_yh[1][1], rel=1e-12)
    assert at["y2_k"] - at["y1_k"] == lobes_y[1][0] - lobes_y[0][0]
    # the ratio of successive lobes of a second-order response is e^{−2πζ/√(1−ζ²)}
    assert lobes_y[1][1] / lobes_y[0][1] == pytest.approx(
        math.exp(-2 * math.pi * 0.15 / math.sqrt(1 - 0.15**2)), rel=0.05
    )


def test_peak_detector_small_second_lobe_is_not_a_second_peak() -> None:
    """A second lobe below second_peak_min of the first is not reported."""
    n = K0 + 200
    i = np.arange(n, dtype=float) - K0
    sp = np.where(i >= 0, 1.0, 0.0)
    y = _second_order(i, 0.45, 0.1, 3.0)  # second lobe ≈ e^{−3.17} ≈ 4 % of the first
    outs = _drive(PeakDetector(TS, 200.0), y, y.copy(), sp)
    lobes = _lobe_peaks(_deriv(y, 1), K0, n)
    assert lobes[1][1] < 0.15 * lobes[0][1]
    assert len(_pulses(outs, "first_peak")) == 1
    assert _pulses(outs, "second_peak") == []


def test_peak_detector_new_change_cuts_transient_short() -> None:
    """A change before the window ends gives done with complete False; the new transient is not valid."""
    sc = _scenario(1)
    k2 = K0 + 60
    pad = k2 + WIN + 10 - sc["y"].size
    y, yhat, sp = (np.concatenate((sc[k], np.full(pad, sc[k][-1]))) for k in ("y", "yhat", "sp"))
    sp[k2:] += 1.0
    outs = _drive(PeakDetector(TS, WIN), y, yhat, sp)
    assert _pulses(outs, "sp_change") == [K0, k2]
    assert _pulses(outs, "done") == [k2, k2 + WIN - 1]
    assert outs[k2]["complete"] is False
    ybar = _ybar(y)[K0:k2]
    assert outs[k2]["iae"] == pytest.approx(float(np.sum(np.abs(sc["r"] - ybar))) / 2.0, rel=1e-12)
    assert outs[k2]["valid"] is False
    assert not any(o["onsets"] or o["first_peak"] for o in outs[k2:])
    # the cut-short transient's successor still runs its full window, flagged not valid
    assert outs[k2 + WIN - 1]["complete"] is True
    assert outs[k2 + WIN - 1]["valid"] is False


def test_peak_detector_valid_again_after_complete_window() -> None:
    """A change after a completed window starts a valid transient."""
    n = K0 + 2 * WIN + 20
    i = np.arange(n, dtype=float) - K0
    k2 = K0 + WIN + 5
    sp = np.where(i >= 0, 1.0, 0.0) + np.where(np.arange(n) >= k2, 1.0, 0.0)
    y = _first_order(i, 1.0, 4.0, 10.0) + _first_order(np.arange(n, dtype=float) - k2, 1.0, 4.0, 10.0)
    outs = _drive(PeakDetector(TS, WIN), y, y.copy(), sp)
    assert outs[k2]["sp_change"] is True
    assert outs[k2]["valid"] is True
    assert len(_pulses(outs, "first_peak")) == 2


def test_peak_detector_bad_y_invalidates_transient() -> None:
    """A Bad y during the transient makes it not valid, and no peaks are reported from it."""
    sc = _scenario(1)
    codes = [status.GOOD] * sc["y"].size
    codes[K0 + 3] = status.BAD
    outs = _drive(PeakDetector(TS, WIN), sc["y"], sc["yhat"], sc["sp"], codes)
    assert outs[K0]["valid"] is True
    assert outs[K0 + 3]["valid"] is False
    assert not any(o["onsets"] or o["first_peak"] for o in outs)


def test_peak_detector_noise_alone_creates_nothing() -> None:
    """White noise on y at a constant setpoint makes no transient, onset or peak; its level is estimated."""
    rng = np.random.default_rng(11)
    n, sigma = 3000, 0.01
    y = 5.0 + rng.normal(0.0, sigma, n)
    outs = _drive(PeakDetector(TS, WIN), y, np.full(n, 5.0), np.full(n, 5.0))
    for port in ("sp_change", "onsets", "first_peak", "second_peak", "done", "diverging", "active"):
        assert _pulses(outs, port) == [], port
    expected = sigma * math.sqrt(2.0) / SMOOTH  # std of (n(k) − n(k−3))/3
    mean_noise = float(np.mean([o["noise"] for o in outs[n // 2 :]]))
    assert mean_noise == pytest.approx(expected, rel=0.2)


def test_peak_detector_noise_on_y_does_not_fake_an_onset() -> None:
    """With noise on y and equal dead times n is 0, peaks agree within the noise, nothing after the window."""
    rng = np.random.default_rng(5)
    n = K0 + 400 + WIN + 100
    k0 = K0 + 400  # a long quiet period first: the noise estimate settles
    i = np.arange(n, dtype=float) - k0
    sp = np.where(i >= 0, 1.0, 0.0)
    clean = _first_order(i, 1.0, 10.0, 20.0)
    sigma = 0.002
    y = clean + rng.normal(0.0, sigma, n)
    outs = _drive(PeakDetector(TS, WIN), y, clean, sp)
    assert _pulses(outs, "sp_change") == [k0]
    assert len(_pulses(outs, "onsets")) == 1
    assert outs[-1]["n_detected"] == 0
    assert outs[-1]["y_onset_k"] >= outs[-1]["yhat_onset_k"] - 1
    (fp,) = _pulses(outs, "first_peak")
    sigma_d = sigma * math.sqrt(2.0) / SMOOTH
    assert outs[fp]["y1"] == pytest.approx(outs[fp]["yhat1"], abs=4.0 * sigma_d)
    end = _pulses(outs, "done")[0]
    assert end == k0 + WIN - 1
    for port in ("onsets", "first_peak", "second_peak", "done", "diverging"):
        assert _pulses(outs[end + 1 :], port) == [], port


def _oscillation(rho: float, half: int, n_after: int) -> dict[str, np.ndarray]:
    """y = r − Δr·ρ^{i/h}·cos(πi/h) after a unit sp step: error half-cycles scale by ρ."""
    n = K0 + n_after
    i = np.arange(n, dtype=float) - K0
    sp = np.where(i >= 0, 1.0, 0.0)
    y = np.where(i >= 0, 1.0 - rho ** (i / half) * np.cos(math.pi * i / half), 0.0)
    return {"y": y, "sp": sp}


@pytest.mark.parametrize("rho", [1.0, 1.3])
def test_peak_detector_divergence_pulse_on_growing_oscillation(rho: float) -> None:
    """A growing or undamped oscillation pulses diverging exactly once, before the runaway bound."""
    osc = _oscillation(rho, 15, 300)
    outs = _drive(PeakDetector(TS, 300.0), osc["y"], np.zeros_like(osc["y"]), osc["sp"])
    pulses = _pulses(outs, "diverging")
    assert len(pulses) == 1
    e = np.abs(1.0 - _ybar(osc["y"]))
    assert np.nanmax(e[K0 : pulses[0] + 1]) < 3.0  # the envelope rule fired, not the runaway rule
    assert pulses[0] < K0 + 6 * 15  # within a few half-cycles


@pytest.mark.parametrize("rho", [0.5, 0.7, 0.9])
def test_peak_detector_no_divergence_on_decaying_oscillation(rho: float) -> None:
    """An oscillation that shrinks by more than diverge_ratio per cycle never pulses diverging."""
    assert rho * rho < 0.9  # per full cycle, below the default diverge_ratio
    osc = _oscillation(rho, 15, 300)
    outs = _drive(PeakDetector(TS, 300.0), osc["y"], np.zeros_like(osc["y"]), osc["sp"])
    assert _pulses(outs, "diverging") == []


def test_peak_detector_runaway_pulses_when_error_exceeds_bound() -> None:
    """An error drifting beyond runaway·|Δr| pulses diverging at the first such scan."""
    n = K0 + 120
    i = np.arange(n, dtype=float) - K0
    sp = np.where(i >= 0, 1.0, 0.0)
    y = np.where(i >= 0, -0.05 * i, 0.0)  # moving away from the setpoint
    outs = _drive(PeakDetector(TS, 300.0), y, np.zeros(n), sp)
    e = np.abs(1.0 - _ybar(y))
    first = K0 + int(np.argmax(e[K0:] > 3.0))
    assert _pulses(outs, "diverging") == [first]


def test_peak_detector_rejects_bad_parameters() -> None:
    """Non-positive period, a window shorter than a scan and smooth_n < 1 are configuration errors."""
    with pytest.raises(ValueError, match="ts_s"):
        PeakDetector(0.0, 10.0)
    with pytest.raises(ValueError, match="window_s"):
        PeakDetector(1.0, 0.5)
    with pytest.raises(ValueError, match="smooth_n"):
        PeakDetector(1.0, 10.0, smooth_n=0)


# == WeightUpdater ===================================================================================

WU_BASE = defaults(WeightUpdater.INPUTS)


class Driver:
    """Feeds a WeightUpdater input dictionaries and keeps its last outputs."""

    def __init__(self, blk: WeightUpdater) -> None:
        self.blk = blk
        self.state = blk.initial_state()
        self.out: dict[str, Any] = {}

    def scan(self, **inputs: Any) -> dict[str, Any]:
        out, self.state = self.blk.step(self.state, {**WU_BASE, **inputs})
        self.out = dict(out)
        return self.out

    def quiet(self, n: int = 3, **inputs: Any) -> None:
        for _ in range(n):
            self.scan(valid=True, **inputs)

    def change(self, **inputs: Any) -> dict[str, Any]:
        return self.scan(sp_change=True, valid=True, **inputs)

    def peak(self, y1: float, yhat1: float, overshoot: float = 0.0, **inputs: Any) -> dict[str, Any]:
        return self.scan(valid=True, first_peak=True, y1=y1, yhat1=yhat1, overshoot=overshoot, **inputs)

    def done(self, overshoot: float, iae: float, direction: int = 1, complete: bool = True) -> dict[str, Any]:
        return self.scan(
            valid=True, done=True, complete=complete, direction=direction, overshoot=overshoot, iae=iae
        )

    def transient(
        self,
        y1: float | None = None,
        yhat1: float | None = None,
        os_peak: float = 0.0,
        os_end: float = 0.0,
        iae: float = 10.0,
        direction: int = 1,
        complete: bool = True,
    ) -> None:
        """One whole transient: change, quiet, optional first peak, quiet (running overshoot os_end), done."""
        self.change(direction=direction)
        self.quiet(direction=direction)
        if y1 is not None and yhat1 is not None:
            self.peak(y1, yhat1, os_peak, direction=direction)
        self.quiet(direction=direction, overshoot=os_end)
        self.done(os_end, iae, direction, complete)


@pytest.mark.parametrize(
    ("a_init", "y1", "yhat1", "a_new"),
    [
        (1.0, 2.0, 1.0, 0.5),  # ratio 0.5 applied as is
        (1.0, 1.0, 1.25, 1.25),
        (2.0, 1.0, 1.25, 2.5),  # multiplicative
        (1.0, 1.0, 3.0, 1.6),  # ratio clamped to 1 + max_step
        (1.0, 1.0, 0.2, 0.4),  # ratio clamped to 1 − max_step
        (4.0, 1.0, 1.5, 5.0),  # a clamped to a_hi
        (0.1, 1.0, 0.3, 0.05),  # 0.1·0.4 = 0.04 clamped to a_lo
    ],
)
def test_weight_a_update_is_multiplicative_and_clamped(
    a_init: float, y1: float, yhat1: float, a_new: float
) -> None:
    """a ← clamp(a·clamp(ŷ′₁/y′₁, 1 ± max_step), a_lo, a_hi): a lowering update at once when the
    transient goes badly; a raising one (a sluggish loop, no overshoot) staged for the next change."""
    d = Driver(WeightUpdater(a_init=a_init))
    d.change()
    d.quiet()
    lowers = yhat1 < y1
    out = d.peak(y1, yhat1, overshoot=0.2 if lowers else 0.0)
    if not lowers:
        d.quiet()
        d.done(overshoot=0.0, iae=10.0)
        out = d.change()
    assert out["a"] == pytest.approx(a_new, rel=1e-12)
    assert out["a_ratio"] == pytest.approx(yhat1 / y1, rel=1e-12)
    assert out["update_count"] == 1


def test_weight_update_applied_when_transient_turns_bad_after_peak() -> None:
    """A proposal waits; it applies at once on the first later scan whose overshoot exceeds the limit."""
    d = Driver(WeightUpdater(overshoot_limit=0.05))
    d.change()
    d.peak(1.5, 1.0, overshoot=0.01)
    assert d.scan(valid=True, overshoot=0.05)["a"] == 1.0
    out = d.scan(valid=True, overshoot=0.06)
    assert (out["a"], out["adapt_state"]) == (pytest.approx(1.0 / 1.5), wu.UPDATED)


@pytest.mark.parametrize("overshoot", [0.0, 0.05])
def test_weight_update_raising_staged_within_the_limit(overshoot: float) -> None:
    """A sluggish loop's update (a up) within the overshoot limit is staged for the next sp change."""
    d = Driver(WeightUpdater(overshoot_limit=0.05))
    d.change()
    d.quiet()
    assert d.peak(1.0, 1.5, overshoot=overshoot)["a"] == 1.0
    d.quiet(overshoot=overshoot)
    assert d.done(overshoot=overshoot, iae=10.0)["a"] == 1.0
    d.quiet()
    assert d.out["a"] == 1.0
    assert d.change()["a"] == 1.5


@pytest.mark.parametrize("overshoot", [0.0501, 0.3])
def test_weight_update_lowering_at_once_beyond_the_limit(overshoot: float) -> None:
    """An aggressive loop's update (a down) beyond the overshoot limit applies at once."""
    d = Driver(WeightUpdater(overshoot_limit=0.05))
    d.change()
    d.quiet()
    assert d.peak(1.5, 1.0, overshoot=overshoot)["a"] == pytest.approx(1.0 / 1.5)
    assert d.out["adapt_state"] == wu.UPDATED


@pytest.mark.parametrize("at_peak", [True, False])
def test_weight_update_raising_while_overshooting_is_declined(at_peak: bool) -> None:
    """Raising the loop gain while the loop overshoots beyond the limit contradicts the evidence:
    declined (state, reason, count), the weights unchanged — online, or at the transient's end —
    and the next transient is learned from again."""
    d = Driver(WeightUpdater(overshoot_limit=0.05))
    d.change()
    d.quiet()
    out = d.peak(1.0, 1.5, overshoot=0.2 if at_peak else 0.0)
    if at_peak:
        assert (out["adapt_state"], out["reason"]) == (wu.DECLINED, wu.R_CONTRADICTORY)
    d.quiet(overshoot=0.2)
    out = d.done(overshoot=0.2, iae=10.0)
    assert (out["a"], out["adapt_state"], out["reason"]) == (1.0, wu.DECLINED, wu.R_CONTRADICTORY)
    assert (out["declined_count"], out["update_count"]) == (1, 0)
    assert d.change()["a"] == 1.0
    d.quiet()
    assert d.peak(1.5, 1.0, overshoot=0.2)["a"] == pytest.approx(1.0 / 1.5)


def test_weight_nothing_to_gain_stops_adaptation() -> None:
    """A transient within the overshoot limit whose proposal only lowers a converges with a unchanged."""
    d = Driver(WeightUpdater())
    d.transient(y1=1.0, yhat1=0.8, os_peak=0.01, os_end=0.02)
    assert d.out["adapt_state"] == wu.CONVERGED
    assert d.out["reason"] == wu.R_OVERSHOOT_OK
    assert d.change()["a"] == 1.0
    d.quiet()
    d.peak(1.0, 0.5, overshoot=0.3)  # stopped for good: even a bad transient does not update
    assert d.out["a"] == 1.0


def test_weight_cut_short_transient_stages_lowering_proposal() -> None:
    """The nothing-to-gain rule needs a complete transient; a cut-short one stages its proposal."""
    d = Driver(WeightUpdater())
    d.transient(y1=1.0, yhat1=0.8, os_peak=0.01, os_end=0.02, complete=False)
    assert d.out["adapt_state"] != wu.CONVERGED
    assert d.change()["a"] == pytest.approx(0.8)


@pytest.mark.parametrize(
    ("ratio", "state", "reason", "a_next"),
    [
        (1.04, wu.CONVERGED, wu.R_SUPERIMPOSED, 1.0),
        (0.96, wu.CONVERGED, wu.R_SUPERIMPOSED, 1.0),
        (1.0, wu.CONVERGED, wu.R_SUPERIMPOSED, 1.0),
        (1.06, wu.IDLE, wu.R_NONE, 1.06),  # beyond converge_tol: a staged update
        (0.94, wu.CONVERGED, wu.R_OVERSHOOT_OK, 1.0),  # beyond tol, but nothing to gain
    ],
)
def test_weight_converges_on_superimposed_ratios(
    ratio: float, state: int, reason: int, a_next: float
) -> None:
    """Ratios within converge_tol of 1 stop adaptation (CONVERGED, superimposed) and keep a."""
    d = Driver(WeightUpdater(converge_tol=0.05))
    d.transient(y1=1.0, yhat1=ratio, os_peak=0.01, os_end=0.01)
    assert d.out["adapt_state"] == state
    assert d.out["reason"] == reason
    assert d.change()["a"] == pytest.approx(a_next)


def test_weight_rearm_after_convergence_learns_again() -> None:
    """After CONVERGED nothing is learned until a rearm pulse; then the next transient updates."""
    d = Driver(WeightUpdater())
    d.transient(y1=1.0, yhat1=1.0, os_end=0.01)
    assert d.out["adapt_state"] == wu.CONVERGED
    d.transient(y1=2.0, yhat1=1.0, os_peak=0.3, os_end=0.3)
    assert d.out["a"] == 1.0
    d.scan(rearm=True)
    assert d.out["adapt_state"] == wu.IDLE
    d.change()
    d.peak(2.0, 1.0, overshoot=0.3)
    assert d.out["a"] == 0.5


def test_weight_freeze_latches_until_rearm() -> None:
    """The operator's freeze pulse gives FROZEN (operator) and holds the weights across transients."""
    d = Driver(WeightUpdater())
    out = d.scan(freeze=True)
    assert (out["adapt_state"], out["reason"]) == (wu.FROZEN, wu.R_OPERATOR)
    for _ in range(2):
        d.transient(y1=2.0, yhat1=1.0, os_peak=0.3, os_end=0.3)
        assert d.out["a"] == 1.0
        assert d.out["adapt_state"] == wu.FROZEN
    d.scan(rearm=True)
    assert d.out["adapt_state"] == wu.IDLE
    d.change()
    assert d.peak(2.0, 1.0, overshoot=0.3)["a"] == 0.5


@pytest.mark.parametrize("a_init", [1.0, 2.0])
def test_weight_reset_restores_unit_weights(a_init: float) -> None:
    """A reset pulse restores a = b = 1, n = 0 with reason reset."""
    d = Driver(WeightUpdater(a_init=a_init, n_max=10))
    d.change()
    d.scan(valid=True, onsets=True, n_detected=3, overshoot=0.3)
    d.peak(2.0, 1.0, overshoot=0.3)
    assert (d.out["a"], d.out["n"]) == (a_init * 0.5, 3)
    out = d.scan(reset=True)
    assert (out["a"], out["b"], out["n"]) == (1.0, 1.0, 0)
    assert (out["adapt_state"], out["reason"]) == (wu.IDLE, wu.R_RESET)


def test_weight_adapt_disabled_holds_weights() -> None:
    """adapt_enable False gives DISABLED and learns nothing; enabling again resumes at the next change."""
    d = Driver(WeightUpdater())
    d.change(adapt_enable=False)
    d.scan(valid=True, first_peak=True, y1=2.0, yhat1=1.0, overshoot=0.3, adapt_enable=False)
    assert (d.out["adapt_state"], d.out["a"]) == (wu.DISABLED, 1.0)
    d.scan(valid=True, done=True, complete=True, overshoot=0.3, iae=5.0, adapt_enable=False)
    assert d.out["adapt_state"] == wu.DISABLED
    d.scan()
    assert d.out["adapt_state"] == wu.IDLE
    d.change()
    assert d.peak(2.0, 1.0, overshoot=0.3)["a"] == 0.5


@pytest.mark.parametrize(
    ("inhibit", "reason"),
    [
        ({"in_auto": False}, wu.R_NOT_AUTO),
        ({"limited": True}, wu.R_LIMITED),
        ({"pv_status": status.BAD}, wu.R_PV_BAD),
        ({"pv_status": status.BAD_SENSOR_FAILURE}, wu.R_PV_BAD),
    ],
)
def test_weight_inhibit_freezes_with_reason_then_idles(inhibit: dict[str, Any], reason: int) -> None:
    """Not AUTO, a limited output or a bad PV abandons the transient (FROZEN, reason), then back to IDLE."""
    d = Driver(WeightUpdater())
    d.change()
    out = d.scan(valid=True, **inhibit)
    assert (out["adapt_state"], out["reason"]) == (wu.FROZEN, reason)
    out = d.scan(valid=True)
    assert (out["adapt_state"], out["reason"]) == (wu.IDLE, wu.R_NONE)
    assert d.peak(2.0, 1.0, overshoot=0.3)["a"] == 1.0  # the abandoned transient teaches nothing
    d.done(0.3, 10.0)
    assert d.change()["a"] == 1.0
    assert d.peak(2.0, 1.0, overshoot=0.3)["a"] == 0.5  # the next one does


@pytest.mark.parametrize(
    ("inhibit", "reason"),
    [
        ({"in_auto": False}, wu.R_NOT_AUTO),
        ({"limited": True}, wu.R_LIMITED),
        ({"pv_status": status.BAD}, wu.R_PV_BAD),
    ],
)
def test_weight_inhibit_at_change_learns_nothing(inhibit: dict[str, Any], reason: int) -> None:
    """A transient that starts while inhibited is not learned from and says why (FROZEN with the reason)."""
    d = Driver(WeightUpdater())
    out = d.change(**inhibit)
    assert out["a"] == 1.0
    assert (out["adapt_state"], out["reason"]) == (wu.FROZEN, reason)
    d.scan(valid=True)
    assert d.peak(2.0, 1.0, overshoot=0.3)["a"] == 1.0
    assert d.out["adapt_state"] == wu.IDLE


def _updated_once(**kw: Any) -> Driver:
    """A driver after one online update a 1 → 0.5 in a transient (direction +1, overshoot 0.2, IAE 10)."""
    d = Driver(WeightUpdater(**kw))
    d.transient(y1=2.0, yhat1=1.0, os_peak=0.2, os_end=0.2, iae=10.0)
    assert d.out["a"] == 0.5
    return d


@pytest.mark.parametrize(
    ("overshoot", "iae", "rolled_back", "at_once"),
    [
        (0.40, 10.0, True, True),  # overshoot grew beyond guard_overshoot and the limit
        (0.2301, 10.0, True, True),
        (0.2299, 10.0, False, False),  # within guard_overshoot
        (0.20, 11.51, True, True),  # IAE grew by more than guard_iae = 15 %, in a bad transient
        (0.04, 11.51, False, False),  # brought inside the overshoot limit: the IAE trade is allowed
        (0.04, 19.99, False, False),
        (0.04, 20.01, True, False),  # ... unless the IAE more than doubled: staged (within the limit)
        (0.10, 9.0, False, False),  # better
    ],
)
def test_weight_do_no_harm_rollback(overshoot: float, iae: float, rolled_back: bool, at_once: bool) -> None:
    """A worse transient after an update rolls back to the weights before it: at once if bad, else staged."""
    d = _updated_once()
    d.change()
    d.quiet(overshoot=overshoot)
    out = d.done(overshoot, iae)
    if rolled_back:
        assert (out["adapt_state"], out["reason"]) == (wu.ROLLED_BACK, wu.R_WORSE)
        assert out["a"] == (1.0 if at_once else 0.5)
        assert d.change()["a"] == 1.0
        d.quiet()
        assert d.peak(2.0, 1.0, overshoot=0.1)["a"] == 1.0  # latched: nothing learned
        d.scan(rearm=True)
        assert d.out["adapt_state"] == wu.IDLE
    else:
        assert out["adapt_state"] != wu.ROLLED_BACK
        assert d.change()["a"] == 0.5


def test_weight_worse_iae_counts_when_the_baseline_was_acceptable() -> None:
    """With a baseline inside the overshoot limit, IAE growth beyond guard_iae alone is worse."""
    w = WeightUpdater()
    assert w.worse(0.03, 10.0, 0.03, 11.6, w.guard_iae)
    assert not w.worse(0.03, 10.0, 0.03, 11.4, w.guard_iae)
    assert w.worse(0.03, 10.0, 0.10, 9.0, w.guard_iae)  # overshoot grew beyond the limit


@pytest.mark.parametrize("direction", [1, -1])
def test_weight_do_no_harm_early_warning(direction: int) -> None:
    """A running overshoot beyond the baseline's by guard_overshoot rolls back in that scan, any direction."""
    d = _updated_once()
    d.change(direction=direction)
    assert d.scan(valid=True, direction=direction, overshoot=0.22)["a"] == 0.5
    out = d.scan(valid=True, direction=direction, overshoot=0.24)
    assert out["a"] == 1.0
    assert (out["adapt_state"], out["reason"]) == (wu.ROLLED_BACK, wu.R_WORSE)


def test_weight_one_unvalidated_update_at_a_time() -> None:
    """While an update waits for its check, a transient that goes badly proposes nothing new."""
    d = _updated_once()
    d.change()
    d.quiet()
    assert d.peak(2.0, 1.0, overshoot=0.1)["a"] == 0.5
    assert d.out["update_count"] == 1


@pytest.mark.parametrize(("iae", "rolled_back"), [(12.5, False), (13.1, True)])
def test_weight_do_no_harm_other_direction_only_gross_harm(iae: float, rolled_back: bool) -> None:
    """A transient in the other direction fails the check only if its IAE grew by more than 2·guard_iae."""
    d = _updated_once()
    d.transient(os_end=0.1, iae=iae, direction=-1)
    assert (d.out["adapt_state"] == wu.ROLLED_BACK) is rolled_back
    if not rolled_back:
        # still pending: the next same-direction transient is the like-for-like check
        d.transient(os_end=0.1, iae=12.5, direction=1)
        assert (d.out["adapt_state"], d.out["reason"]) == (wu.ROLLED_BACK, wu.R_WORSE)
    assert d.change()["a"] == 1.0


def test_weight_diverging_rolls_back_at_once_to_plain_dmc() -> None:
    """A diverging pulse after an unvalidated update restores the weights before it in the same scan."""
    d = Driver(WeightUpdater())
    d.change()
    d.quiet()
    assert d.peak(2.0, 1.0, overshoot=0.3)["a"] == 0.5
    out = d.scan(valid=True, diverging=True)
    assert out["a"] == 1.0
    assert (out["adapt_state"], out["reason"]) == (wu.ROLLED_BACK, wu.R_DIVERGING)


def test_weight_diverging_rolls_back_to_last_validated_weights() -> None:
    """After a validated update, divergence rolls back to it, not to a = 1."""
    d = _updated_once()
    d.transient(os_end=0.1, iae=9.0)  # not worse: a = 0.5 is validated
    assert d.out["adapt_state"] == wu.IDLE
    d.change()
    assert d.peak(2.0, 1.0, overshoot=0.3)["a"] == 0.25
    out = d.scan(valid=True, diverging=True)
    assert out["a"] == 0.5
    assert out["reason"] == wu.R_DIVERGING


def test_weight_diverging_without_update_changes_nothing() -> None:
    """Divergence with the weights already at their last good values rolls nothing back."""
    d = Driver(WeightUpdater())
    d.change()
    out = d.scan(valid=True, diverging=True)
    assert out["a"] == 1.0
    assert out["adapt_state"] != wu.ROLLED_BACK


@pytest.mark.parametrize(
    ("n_init", "n_max", "n_detected", "n_next", "hint"),
    [
        (0, 10, 4, 4, 0),  # the plant leads: delay its input
        (0, 10, 15, 10, 0),  # clamped to n_max
        (0, 10, -3, 0, 3),  # the plant lags with n = 0: a hint, no shift
        (5, 10, -3, 2, 0),  # a shift already in place is reduced
        (2, 10, -5, 0, 3),  # reduced to 0, the rest is a hint
    ],
)
def test_weight_dead_time_shift_from_onsets(
    n_init: int, n_max: int, n_detected: int, n_next: int, hint: int
) -> None:
    """n ← clamp(n + n_detected, 0, n_max); what a negative difference cannot undo goes to dead_time_hint."""
    d = Driver(WeightUpdater(n_max=n_max, n_init=n_init))
    d.change()
    d.scan(valid=True, onsets=True, n_detected=n_detected)
    assert d.out["n"] == n_init  # small overshoot: staged
    d.quiet()
    out = d.done(0.01, 10.0)
    assert out["dead_time_hint"] == hint
    assert d.change()["n"] == n_next


def test_weight_dead_time_shift_disabled() -> None:
    """With n_enable False the onset difference changes nothing."""
    d = Driver(WeightUpdater(n_max=10, n_enable=False))
    d.change()
    d.scan(valid=True, onsets=True, n_detected=4, overshoot=0.3)
    d.done(0.3, 10.0)
    out = d.change()
    assert (out["n"], out["dead_time_hint"]) == (0, 0)


def test_weight_b_update_only_after_a_in_effect() -> None:
    """With b_enable, b ← b·y′₂/ŷ′₂ once a was applied; without an a update the second peak is ignored."""
    d = Driver(WeightUpdater(b_enable=True))
    d.change()
    d.peak(1.0, 1.0)  # superimposed first peaks: no a update
    d.scan(valid=True, second_peak=True, y2=0.3, yhat2=0.2, overshoot=0.3)
    assert d.out["b"] == 1.0

    d = Driver(WeightUpdater(b_enable=True))
    d.change()
    d.peak(2.0, 1.0, overshoot=0.3)
    out = d.scan(valid=True, second_peak=True, y2=0.3, yhat2=0.2, overshoot=0.3)
    assert out["b"] == pytest.approx(1.5)
    assert out["b_ratio"] == pytest.approx(1.5)


def test_weight_b_not_adapted_by_default() -> None:
    """b stays 1 when b_enable is False, whatever the second peaks say."""
    d = Driver(WeightUpdater())
    d.change()
    d.peak(2.0, 1.0, overshoot=0.3)
    assert d.scan(valid=True, second_peak=True, y2=0.3, yhat2=0.2, overshoot=0.3)["b"] == 1.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"a_lo": 0.0},
        {"a_init": 6.0},
        {"b_lo": 2.0, "b_init": 1.0},
        {"max_step": 0.0},
        {"max_step": 1.0},
        {"n_init": 3, "n_max": 2},
    ],
)
def test_weight_updater_rejects_bad_parameters(kwargs: dict[str, Any]) -> None:
    """Inconsistent bounds, steps or shifts are configuration errors."""
    with pytest.raises(ValueError, match=r"need|must"):
        WeightUpdater(**kwargs)
