"""Blocks over a batch of cases (blocks/batch.py, runtime/graph/batch.py) equal each case run alone.

The batched step of a block runs its common path as arrays and every other scan through the
scalar ``step``; these tests drive both through the rare paths — modes, limits, the QP, operator
pulses, bad samples, changes of the dead-time shift — and compare every output of every scan.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
import pytest

from blocks import modes, status
from blocks.batch import PerCase, Stacked, case_inputs
from blocks.dead_time_shifter import DeadTimeShifter
from blocks.dmc import Dmc, DmcState
from blocks.output_limiter import OutputLimiter
from blocks.output_weighting import OutputWeighting
from blocks.peak_detector import PeakDetector
from blocks.setpoint import SetpointLimiter
from blocks.step_model import fopdt_step
from configs import PAPER_DIR
from configs.load import load_scenario
from edge.errors import ConfigError
from runtime.graph.batch import BatchExecutor
from runtime.graph.executor import Command, Executor
from runtime.graph.spec import compile_graph
from runtime.loop.qp import daqp_solver
from runtime.loop.template import build_loop
from runtime.studies import robustness

B = 5


def _same(got: Any, want: Any, what: str, rel: float = 0.0) -> None:
    """Equal, NaN equal to NaN; ``rel`` > 0 allows rounding relative to max(1, |want|)."""
    if isinstance(want, float) and math.isnan(want):
        assert math.isnan(float(got)), what
    elif rel and isinstance(want, float) and math.isfinite(want):
        assert abs(float(got) - want) <= rel * max(1.0, abs(want)), (what, got, want)
    else:
        assert got == want, (what, got, want)


def _drive(block: Any, sequence: list[dict[str, Any]], rel: float = 0.0) -> tuple[list[Any], Any]:
    """Run ``block`` batched and case by case over ``sequence`` (inputs per scan, values scalars or
    (B,) arrays); assert every output of every case at every scan is the scalar step's."""
    singles = [block.initial_state() for _ in range(B)]
    batch = block.batch_state([block.initial_state() for _ in range(B)])
    for k, inputs in enumerate(sequence):
        out, batch = block.step_batch(batch, inputs)
        for i in range(B):
            want, singles[i] = block.step(singles[i], case_inputs(inputs, i))
            for port, value in want.items():
                got = np.broadcast_to(out[port], (B,))[i].item()
                _same(got, value, f"scan {k} case {i} {port}", rel)
    return singles, block.case_states(batch)


def test_the_dmc_matches_through_modes_limits_and_the_qp() -> None:
    rng = np.random.default_rng(1)
    dmc = Dmc(fopdt_step(2.0, 20.0, 5.0, 1.0, 80), 1.0, 30, 4, 0.5, 1.0, 1.0, daqp_solver)
    seq = []
    pv = np.full(B, 1.0)
    for k in range(300):
        pv = pv + rng.normal(0.0, 0.05, B)
        ins: dict[str, Any] = {
            "sp": 2.0 if k > 20 else 1.0,
            "pv": pv.copy(),
            "pv_status": status.GOOD,
            "mode_target": modes.AUTO,
            "out_man": math.nan,
            "out_hi_lim": math.inf,
            "out_lo_lim": -math.inf,
            "out_rate_up": 0.0,
            "out_rate_dn": 0.0,
            "out_path_status": status.GOOD,
        }
        if 100 <= k < 140:  # case 1 in MAN, moved by the operator once
            ins["mode_target"] = np.array([modes.AUTO, modes.MAN, modes.AUTO, modes.AUTO, modes.AUTO])
            ins["out_man"] = np.array([math.nan, 3.0 if k == 110 else math.nan, math.nan, math.nan, math.nan])
        if 150 <= k < 220:  # case 2 against limits (the QP), case 3 rate-limited
            ins["out_hi_lim"] = np.array([math.inf, math.inf, 1.5, math.inf, math.inf])
            ins["out_rate_up"] = np.array([0.0, 0.0, 0.0, 0.01, 0.0])
        if 230 <= k < 236:  # case 4: the PV goes bad, then NaN
            ins["pv_status"] = np.array([status.GOOD] * 4 + [status.BAD])
            ins["pv"] = np.where(np.arange(B) == 4, math.nan if k > 232 else pv, pv)
        seq.append(ins)
    singles, batched = _drive(dmc, seq, rel=1e-9)
    for s, b in zip(singles, batched, strict=True):
        assert isinstance(b, DmcState) and b.initialized == s.initialized
        np.testing.assert_allclose(b.free, s.free, rtol=1e-9, atol=1e-12)


def test_the_weighting_and_the_limiters_match() -> None:
    rng = np.random.default_rng(2)
    seq_w, seq_sp, seq_ao = [], [], []
    for k in range(200):
        b = np.where(np.arange(B) == 2, 1.3, 1.0) if k > 50 else 1.0
        seq_w.append(
            {
                "u": rng.normal(1.0, 0.3, B),
                "a": np.where(np.arange(B) == 0, math.nan, rng.uniform(0.5, 2.0, B)),
                "b": b,
                "sp_change": k % 40 == 0,
                "in_auto": (np.arange(B) != 1) | (k < 100),
                "out_hi_lim": 3.0,
                "out_lo_lim": -1.0,
                "out_rate_up": np.where(np.arange(B) == 3, 0.5, 0.0),
                "out_rate_dn": 0.0,
                "out_man": 2.0 if k == 120 else math.nan,
            }
        )
        seq_sp.append(
            {
                "sp_target": np.where(np.arange(B) == 4, math.nan, 5.0 + (k // 30)) if k % 50 else 5.0,
                "sp_hi_lim": 8.0,
                "sp_lo_lim": 0.0,
                "sp_rate_up": np.where(np.arange(B) == 1, 0.2, 0.0),
                "sp_rate_dn": 0.0,
            }
        )
        seq_ao.append(
            {
                "x": np.where((np.arange(B) == 0) & (k == 7), math.nan, rng.normal(0.0, 2.0, B)),
                "hi": 1.5,
                "lo": -1.5,
                "rate_up": np.where(np.arange(B) == 2, 0.3, 0.0),
                "rate_dn": 0.0,
            }
        )
    _drive(OutputWeighting(1.0, 1.0), seq_w)
    _drive(SetpointLimiter(1.0, math.nan), seq_sp)
    _drive(OutputLimiter(1.0, math.nan), seq_ao)


def test_the_shifter_matches_as_the_shift_grows_shrinks_and_pauses() -> None:
    rng = np.random.default_rng(3)
    seq = []
    n = np.zeros(B, dtype=np.int64)
    for k in range(300):
        if k % 37 == 0:
            n = rng.integers(0, 7, B)
        seq.append({"x": rng.normal(0.0, 1.0, B), "n": n.copy(), "enable": np.arange(B) != (k // 60)})
    singles, batched = _drive(DeadTimeShifter(5, 0.0), seq)
    assert [list(s.queue) for s in singles] == [list(b.queue) for b in batched]


def test_the_peak_detector_matches_through_transients_noise_and_bad_samples() -> None:
    rng = np.random.default_rng(4)
    det = PeakDetector(1.0, 120.0, noise_factor=4.0)
    gains = np.array([0.5, 1.0, 1.5, 2.2, 3.0])
    s_y = np.concatenate((np.zeros(1), fopdt_step(1.0, 8.0, 3.0, 1.0, 599)))
    s_hat = np.concatenate((np.zeros(1), fopdt_step(1.0, 10.0, 2.0, 1.0, 599)))
    seq = []
    sp = 0.0
    for k in range(600):
        if k in (50, 250, 400):
            sp += 1.0 if k != 250 else -2.0
        j = k % 200
        # An underdamped response for the large gains: y overshoots and rings.
        ring = gains * np.exp(-j / 30.0) * np.sin(j / 6.0)
        y = sp * s_y[j] + (gains - 1.0) * ring * 0.3 + rng.normal(0.0, 0.002, B)
        status_ = np.where((np.arange(B) == 3) & (300 <= k < 304), status.BAD, status.GOOD)
        seq.append({"y": y, "y_status": status_, "yhat": sp * s_hat[j] * np.ones(B), "sp": sp})
    singles, batched = _drive(det, seq)
    for s, b in zip(singles, batched, strict=True):
        # repr: a search not yet at its second peak holds NaN, which equals nothing.
        assert repr((s.ty, s.tyhat, s.noise_var, list(s.y_hist))) == repr(
            (b.ty, b.tyhat, b.noise_var, list(b.y_hist))
        )


def test_a_block_without_a_batched_step_runs_per_case() -> None:
    det = PeakDetector(1.0, 30.0)
    per_case = PerCase(det, ["yp", "events"])
    states = per_case.batch_state([det.initial_state() for _ in range(B)])
    singles = [det.initial_state() for _ in range(B)]
    for k in range(60):
        ins = {"y": np.arange(B) * 0.1 * k, "y_status": status.GOOD, "yhat": 0.05 * k, "sp": float(k > 10)}
        out, states = per_case.step_batch(states, ins)
        assert set(out) == {"yp", "events"}
        for i in range(B):
            want, singles[i] = det.step(singles[i], case_inputs(ins, i))
            _same(float(out["yp"][i]), want["yp"], f"scan {k} case {i}")
            assert out["events"][i] == want["events"]


def test_a_stacked_row_is_a_view_and_put_stores_it_back() -> None:
    states = [DmcState(np.zeros(4) + i, float(i), False, 0.0) for i in range(3)]
    st = Stacked(states)
    row = st.row(1)
    row.free[:] = 7.0  # in place: the stack sees it
    row.out = 9.0
    st.put(1, row)
    assert st.free[1].tolist() == [7.0] * 4 and st.out.tolist() == [0.0, 9.0, 2.0]
    assert st.cases()[1].free is not st.free[1]


# --- the whole loop ---------------------------------------------------------------------------


_FITTED = {"model_k", "model_tau_s", "model_theta_s", "model_nrmse", "forecast_ratio"}


def _loop(adapt: bool = True) -> tuple[Any, Any, Any]:
    cfg = load_scenario(PAPER_DIR / "sim_a.yaml")
    lp = cfg.loop.to_params(cfg.scan_period_s, PAPER_DIR)
    return cfg, lp, build_loop(cfg.loop.tag, lp, daqp_solver)


def test_the_loop_in_a_batch_equals_each_case_alone_through_operator_actions() -> None:
    """Five plants, one loop; per-case operator actions at different scans (MAN and back, a
    position limit that needs the QP, reset / freeze / re-arm of the weights, a bad PV): every
    output of every block at every scan is the case's own run's, and the plant writes too."""
    cfg, _, graph = _loop()
    refs = graph.refs
    compiled = compile_graph(graph.spec)
    cases = [robustness.Case(i, g, 1.0, 0, 0.0, 0) for i, g in enumerate((0.6, 1.0, 1.4, 1.8, 2.4))]
    cfgs = [robustness.case_config(cfg, c) for c in cases]
    ts = cfg.scan_period_s
    plants_b = [c.plant.build(ts, cfg.loop.out_init, c.seed) for c in cfgs]
    plants_s = [c.plant.build(ts, cfg.loop.out_init, c.seed) for c in cfgs]
    every = [(b, p.name) for b in compiled.order for p in compiled.spec.blocks[b].OUTPUTS]
    batch = BatchExecutor(compiled, B, keep=every)
    dmc = next(b for b in compiled.order if b.endswith("_dmc"))
    qp = np.zeros(B, dtype=int)
    singles = [Executor(compiled) for _ in range(B)]
    schedule = {round(s.t_s / ts): s.sp for s in cfg.setpoints}
    actions: dict[int, list[tuple[int, str, Any]]] = {
        200: [(1, "mode_target", modes.MAN)],
        230: [(1, "out_man", 55.0)],
        330: [(1, "mode_target", modes.AUTO)],
        640: [(2, "out_hi_lim", 0.3)],
        700: [(3, "reset_weights", True)],
        900: [(2, "out_hi_lim", math.inf)],
        800: [(4, "freeze", True)],
        1000: [(4, "rearm", True)],
    }
    bad = {(0, k) for k in range(600, 606)}
    pv_ch, mv_ch = refs.pv_channel, refs.mv_channel
    for k in range(round(cfg.duration_s / ts)):
        if k in schedule:
            for cmd in refs.set("sp_target", schedule[k]):
                batch.submit(cmd)
                for ex in singles:
                    ex.submit(cmd)
        for i, name, value in actions.get(k, ()):
            cmds = [refs.pulse(name)] if name in refs.pulses else refs.set(name, value)
            for cmd in cmds:
                ex_i = singles[i]
                ex_i.submit(cmd)
                now = np.array([singles[j].param_next(cmd.block, cmd.port) for j in range(B)])
                batch.submit(Command(cmd.block, cmd.port, now))
        ys = np.array([p.measure() for p in plants_b])
        codes = np.array([status.BAD if (i, k) in bad else status.GOOD for i in range(B)])
        mv_b = np.broadcast_to(batch.scan({pv_ch: (ys, codes)})[mv_ch], (B,))
        qp += np.broadcast_to(batch.output(dmc, "qp_used"), (B,))
        for i, ex in enumerate(singles):
            y_i = plants_s[i].measure()
            assert y_i == pytest.approx(ys[i], rel=1e-9, abs=1e-12)
            mv_s = ex.scan({pv_ch: (y_i, int(codes[i]))})[mv_ch]
            assert mv_b[i] == pytest.approx(mv_s, rel=1e-9, abs=1e-12), (k, i)
            for j, name in enumerate(compiled.order):
                for port, value in ex.outputs[j].items():
                    got = np.broadcast_to(batch.outputs[j][port], (B,))[i].item()
                    # The FOPDT the check fitted is the vertex of a flat minimum: a rounding in its
                    # record moves it by about the square root of that (1e-8, not 1e-16).
                    rel = 1e-6 if port in _FITTED else 1e-9
                    _same(got, value, f"scan {k} case {i} {name}.{port}", rel)
            plants_s[i].apply(mv_s)
            plants_s[i].advance()
        for p, u in zip(plants_b, mv_b.tolist(), strict=True):
            p.apply(u)
            p.advance()
    weights = next(b for b in compiled.order if b.endswith("_weights"))
    for i, st in enumerate(batch.case_states(weights)):
        want = singles[i].state(weights)
        assert (st.adapt_state, st.reason, st.update_count) == (
            want.adapt_state,
            want.reason,
            want.update_count,
        )
        assert st.record is not None and want.record is not None and st.record.count == want.record.count
        np.testing.assert_allclose(np.asarray(st.record.y), np.asarray(want.record.y), rtol=1e-9)
    assert qp[2] > 0 and qp[[0, 1, 3, 4]].sum() == 0  # the limit made case 2's DMC solve its QP
    assert singles[2].state(dmc).out == pytest.approx(batch.case_states(dmc)[2].out, rel=1e-9)


def test_a_batch_command_of_the_wrong_shape_or_port_is_refused() -> None:
    _, _, graph = _loop()
    compiled = compile_graph(graph.spec)
    batch = BatchExecutor(compiled, B)
    cmd = graph.refs.set("sp_target", 1.0)[0]
    with pytest.raises(ValueError, match=r"expected shape \(5,\)"):
        batch.submit(Command(cmd.block, cmd.port, np.zeros(3)))
    with pytest.raises(ConfigError, match="no input"):
        batch.submit(Command(cmd.block, "nope", 1.0))
    with pytest.raises(ConfigError, match="no output"):
        BatchExecutor(compiled, B, keep=[(cmd.block, "nope")])
    with pytest.raises(ValueError, match="at least one case"):
        BatchExecutor(compiled, 0)


def test_deque_rows_of_the_shifter_keep_their_order() -> None:
    sh = DeadTimeShifter(4, 0.0)
    st = sh.initial_state()
    st.queue.extend([1.0, 2.0, 3.0])
    batch = sh.batch_state([st, sh.initial_state()])
    assert batch.row(0).queue == deque([1.0, 2.0, 3.0]) and batch.row(1).queue == deque()
