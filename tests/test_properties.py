"""Hypothesis properties: limits hold, zero delay is the identity, split runs equal one run, no offset."""

from __future__ import annotations

import copy
import math
from collections import deque
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from blocks import modes, status
from blocks.base import defaults
from blocks.dead_time_shifter import DeadTimeShifter
from blocks.dmc import Dmc
from blocks.output_limiter import OutputLimiter
from blocks.peak_detector import PeakDetector
from blocks.step_model import fopdt_step
from blocks.weight_updater import WeightUpdater
from configs.models import fopdt
from configs.params import AwoParams, LoopParams
from plant_sim import Fopdt, PlantSimulator
from runtime.graph.executor import Command, Executor
from runtime.graph.spec import compile_graph
from runtime.loop.qp import daqp_solver
from runtime.loop.template import build_loop

NAN = math.nan
TS = 0.5
STEP = fopdt_step(1.5, 8.0, 2.0, TS, 40)
FINITE = st.floats(-10.0, 10.0, allow_nan=False)


def same(a: Any, b: Any) -> bool:
    """Equality that treats NaN as equal to NaN."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def same_outputs(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> bool:
    return len(a) == len(b) and all(
        x.keys() == y.keys() and all(same(x[k], y[k]) for k in x) for x, y in zip(a, b, strict=True)
    )


def run(blk: Any, state: Any, seq: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], Any]:
    base = defaults(blk.INPUTS)
    outs = []
    for item in seq:
        out, state = blk.step(state, {**base, **item})
        outs.append(dict(out))
    return outs, state


def split_equals_whole(make: Any, seq: list[dict[str, Any]], cut: int) -> None:
    """Run seq in one go, and again cut in two with the state deep-copied into a fresh instance."""
    whole, _ = run(make(), make().initial_state(), seq)
    first_blk = make()
    first, mid = run(first_blk, first_blk.initial_state(), seq[:cut])
    carried = copy.deepcopy(mid)
    # keep stepping the first instance too: the copy must not share anything with it
    run(first_blk, mid, seq[cut:])
    second, _ = run(make(), carried, seq[cut:])
    assert same_outputs(whole, first + second)


# -- (a) Dmc: OUT inside its limits, every move within the rate limit, in every mode ----------------

dmc_scan = st.fixed_dictionaries(
    {
        "mode_target": st.sampled_from([modes.AUTO, modes.MAN]),
        "out_man": st.one_of(st.just(NAN), FINITE),
        "sp": FINITE,
        "pv": st.one_of(FINITE, st.just(NAN)),
    }
)


@st.composite
def limits(draw: st.DrawFn) -> dict[str, float]:
    lo = draw(st.floats(-5.0, 0.0))
    hi = lo + draw(st.floats(0.5, 5.0))
    return {
        "out_lo_lim": lo,
        "out_hi_lim": hi,
        "out_rate_up": draw(st.floats(0.01, 2.0)),
        "out_rate_dn": draw(st.floats(0.01, 2.0)),
        "out_init": draw(st.floats(lo, hi)),
    }


def _assert_within(outs: list[float], start: float, lim: dict[str, float], ts: float) -> None:
    last = start
    for u in outs:
        assert lim["out_lo_lim"] - 1e-9 <= u <= lim["out_hi_lim"] + 1e-9
        assert u - last <= lim["out_rate_up"] * ts + 1e-9
        assert last - u <= lim["out_rate_dn"] * ts + 1e-9
        last = u


@settings(max_examples=60, deadline=None)
@given(lim=limits(), seq=st.lists(dmc_scan, min_size=1, max_size=40))
def test_dmc_out_within_limits_and_rate(lim: dict[str, float], seq: list[dict[str, Any]]) -> None:
    """Dmc (daqp solver) keeps OUT in [lo, hi] and every move within rate·Ts, AUTO and MAN alike."""
    dmc = Dmc(STEP, TS, 20, 4, 0.3, out_init=lim["out_init"], qp_solver=daqp_solver)
    fixed = {k: v for k, v in lim.items() if k != "out_init"}
    outs, _ = run(dmc, dmc.initial_state(), [{**fixed, **s} for s in seq])
    _assert_within([o["out"] for o in outs], lim["out_init"], lim, TS)


# -- (b) OutputLimiter -------------------------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(
    lim=limits(),
    xs=st.lists(
        st.one_of(st.floats(-100.0, 100.0), st.just(NAN), st.just(math.inf)), min_size=1, max_size=40
    ),
)
def test_output_limiter_within_limits_and_rate(lim: dict[str, float], xs: list[float]) -> None:
    """OutputLimiter keeps its output in [lo, hi] and every move within rate·Ts, whatever is requested."""
    blk = OutputLimiter(TS, out_init=lim["out_init"])
    seq = [
        {
            "x": x,
            "hi": lim["out_hi_lim"],
            "lo": lim["out_lo_lim"],
            "rate_up": lim["out_rate_up"],
            "rate_dn": lim["out_rate_dn"],
        }
        for x in xs
    ]
    outs, _ = run(blk, blk.initial_state(), seq)
    _assert_within([o["out"] for o in outs], lim["out_init"], lim, TS)


# -- (c) DeadTimeShifter -----------------------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(xs=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=60))
def test_shifter_zero_delay_is_identity(xs: list[float]) -> None:
    """With n = 0 the shifter is the identity."""
    blk = DeadTimeShifter(10, y_init=0.0)
    outs, _ = run(blk, blk.initial_state(), [{"x": x, "n": 0} for x in xs])
    assert [o["y"] for o in outs] == xs


@settings(max_examples=100, deadline=None)
@given(
    xs=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=60),
    n=st.integers(0, 12),
    y_init=st.floats(-1.0, 1.0),
)
def test_shifter_constant_delay_shifts_by_n(xs: list[float], n: int, y_init: float) -> None:
    """With n constant the output is x(k − n), y_init before that."""
    blk = DeadTimeShifter(12, y_init=y_init)
    outs, _ = run(blk, blk.initial_state(), [{"x": x, "n": n} for x in xs])
    expected = ([y_init] * n + xs)[: len(xs)]
    assert [o["y"] for o in outs] == expected


# -- (d) a run split in two equals one run -----------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(lim=limits(), seq=st.lists(dmc_scan, min_size=2, max_size=40), data=st.data())
def test_dmc_split_run_equals_one_run(
    lim: dict[str, float], seq: list[dict[str, Any]], data: st.DataObject
) -> None:
    """Dmc: stopping, copying the state into a new instance and continuing changes nothing."""
    cut = data.draw(st.integers(1, len(seq) - 1))
    fixed = {k: v for k, v in lim.items() if k != "out_init"}
    split_equals_whole(
        lambda: Dmc(STEP, TS, 20, 4, 0.3, out_init=lim["out_init"], qp_solver=daqp_solver),
        [{**fixed, **s} for s in seq],
        cut,
    )


@st.composite
def detector_signals(draw: st.DrawFn) -> list[dict[str, Any]]:
    """A random walk y, a smoother ŷ, and a setpoint that jumps now and then."""
    n = draw(st.integers(20, 160))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    y = np.cumsum(rng.normal(0.0, 0.2, n))
    yhat = np.convolve(y, np.ones(5) / 5.0, mode="same")
    sp = np.repeat(rng.normal(0.0, 3.0, n // 10 + 1), 10)[:n]
    bad = rng.random(n) < 0.03
    return [
        {
            "y": float(y[j]),
            "yhat": float(yhat[j]),
            "sp": float(sp[j]),
            "y_status": status.BAD if bad[j] else status.GOOD,
        }
        for j in range(n)
    ]


@settings(max_examples=40, deadline=None)
@given(seq=detector_signals(), data=st.data())
def test_peak_detector_split_run_equals_one_run(seq: list[dict[str, Any]], data: st.DataObject) -> None:
    """PeakDetector: a run split in two with the state carried over equals one run."""
    cut = data.draw(st.integers(1, len(seq) - 1))
    split_equals_whole(lambda: PeakDetector(1.0, 40.0, noise_factor=2.0), seq, cut)


updater_scan = st.fixed_dictionaries(
    {
        "sp_change": st.booleans(),
        "valid": st.booleans(),
        "onsets": st.booleans(),
        "n_detected": st.integers(-5, 5),
        "first_peak": st.booleans(),
        "y1": st.floats(0.01, 2.0),
        "yhat1": st.floats(0.01, 2.0),
        "second_peak": st.booleans(),
        "y2": st.floats(0.01, 1.0),
        "yhat2": st.floats(0.01, 1.0),
        "done": st.booleans(),
        "complete": st.booleans(),
        "direction": st.sampled_from([1, -1]),
        "overshoot": st.floats(0.0, 0.5),
        "iae": st.floats(0.0, 50.0),
        "diverging": st.booleans(),
        "in_auto": st.booleans(),
        "limited": st.booleans(),
        "freeze": st.booleans(),
        "reset": st.booleans(),
        "rearm": st.booleans(),
    }
)


@settings(max_examples=40, deadline=None)
@given(seq=st.lists(updater_scan, min_size=2, max_size=60), data=st.data())
def test_weight_updater_split_run_equals_one_run(seq: list[dict[str, Any]], data: st.DataObject) -> None:
    """WeightUpdater: a run split in two with the state carried over equals one run."""
    cut = data.draw(st.integers(1, len(seq) - 1))
    split_equals_whole(lambda: WeightUpdater(b_enable=True, n_max=8), seq, cut)


class LagPlant:
    """A first-order lag with whole-sample dead time and a constant output disturbance: plain state."""

    def __init__(self, k: float, tau: float, dead: int) -> None:
        self.phi = math.exp(-1.0 / tau)
        self.k = k
        self.x = 0.0
        self.queue: deque[float] = deque([0.0] * dead)

    def measure(self, k: int) -> float:
        return self.x + (0.3 if k >= 90 else 0.0)

    def advance(self, u: float) -> None:
        self.queue.append(u)
        self.x = self.phi * self.x + (1.0 - self.phi) * self.k * self.queue.popleft()


def _loop_executor() -> Executor:
    """The full AWO-DMC loop on a model that is not the plant, so the adaptive layer has work to do."""
    lp = LoopParams(
        ts_s=1.0,
        step_response=fopdt(1.0, 20.0, 6.0, 1.0),
        p=40,
        m=5,
        sp_init=0.0,
        out_hi_lim=20.0,
        out_lo_lim=-20.0,
        awo=AwoParams(n_max=10),
    )
    return Executor(compile_graph(build_loop("L", lp, daqp_solver).spec))


def _drive_loop(
    ex: Executor, plant: LagPlant, schedule: dict[int, float], ks: range
) -> list[tuple[float, ...]]:
    rows = []
    for k in ks:
        if k in schedule:
            ex.submit(Command("L_spl", "sp_target", schedule[k]))
        y = plant.measure(k)
        mv = ex.scan({"L.pv": (y, status.GOOD)})["L.mv"]
        plant.advance(mv)
        rows.append(
            (
                y,
                mv,
                ex.output("L_weights", "a"),
                ex.output("L_weights", "n"),
                ex.output("L_dmc", "out"),
                ex.output("L_weights", "update_count") + ex.output("L_weights", "declined_count"),
            )
        )
    return rows


@settings(max_examples=8, deadline=None)
@given(
    steps=st.lists(st.tuples(st.floats(0.3, 2.0), st.sampled_from([1.0, -1.0])), min_size=1, max_size=3),
    cut=st.integers(1, 449),
)
def test_loop_split_run_with_snapshot_equals_one_run(steps: list[tuple[float, float]], cut: int) -> None:
    """The whole loop graph: snapshot, restore into a freshly built executor and continue equals one run."""
    n = 450
    sps = [1.0]
    for size, sign in steps:
        sps.append(sps[-1] + sign * size)
    schedule = {10 + 110 * i: sp for i, sp in enumerate(sps)}
    whole = _drive_loop(_loop_executor(), LagPlant(1.4, 15.0, 4), schedule, range(n))
    assert whole[-1][5] > 0  # the adaptive layer decided within the run: an update made or declined

    ex = _loop_executor()
    plant = LagPlant(1.4, 15.0, 4)
    first = _drive_loop(ex, plant, schedule, range(cut))
    snap = ex.snapshot()
    plant2 = copy.deepcopy(plant)
    _drive_loop(ex, plant, schedule, range(cut, n))  # the original goes on: the snapshot must be independent
    fresh = _loop_executor()
    fresh.restore(snap)
    second = _drive_loop(fresh, plant2, schedule, range(cut, n))
    assert first + second == whole


# -- (e) perfect model, no noise: zero steady-state offset for any FOPDT -----------------------------


@settings(max_examples=15, deadline=None)
@given(k=st.floats(0.2, 5.0), tau=st.floats(5.0, 100.0), theta=st.floats(0.0, 20.0), sp=st.floats(-3.0, 3.0))
def test_loop_perfect_model_has_zero_offset(k: float, tau: float, theta: float, sp: float) -> None:
    """The full loop with the plant's own FOPDT model settles on the setpoint: |sp − pv| < 1e-6."""
    s = fopdt(k, tau, theta, 1.0)
    lp = LoopParams(ts_s=1.0, step_response=s, p=min(60, s.size), m=5, sp_init=0.0)
    ex = Executor(compile_graph(build_loop("L", lp, daqp_solver).spec))
    plant = PlantSimulator(Fopdt(k, tau, theta), 1.0)
    y = plant.measure()
    for i in range(4000):
        if i == 10:
            ex.submit(Command("L_spl", "sp_target", sp))
        y = plant.measure()
        plant.apply(ex.scan({"L.pv": (y, status.GOOD)})["L.mv"])
        plant.advance()
    assert abs(sp - plant.measure()) < 1e-6
    assert ex.output("L_dmc", "mode_actual") == modes.AUTO
