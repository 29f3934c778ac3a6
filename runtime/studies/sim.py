"""Simulated time: one loop against the plant simulator, in-process, no sockets, no clock.

The scan is the executor's, unchanged; only the I/O differs: the plant read is
``plant.measure()`` and the write is ``plant.apply(mv)``, then the plant advances one sample. At scan
k the controller sees y(k) (which depends on inputs up to k−1) and its output is held over
[k·Ts, (k+1)·Ts) — the same convention as the DMC's model.
"""

from __future__ import annotations

import dataclasses
import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from blocks import status
from blocks.peak_events import EV_FIRST_PEAK, EV_ONSETS, EV_SECOND_PEAK, EV_SP_CHANGE
from blocks.step_model import FloatArray
from blocks.weight_updater import ROLLED_BACK
from configs.schema import ScenarioConfig
from plant_sim.batch import BatchSimulator
from runtime.graph.batch import BatchExecutor
from runtime.graph.executor import Command, Executor
from runtime.graph.spec import compile_graph
from runtime.loop.qp import daqp_solver
from runtime.loop.template import LoopGraph, LoopRefs, LoopView, build_loop

TREND_COLUMNS = (
    "t_s", "sp", "sp_target", "pv", "yhat", "yp", "yhatp", "u", "up", "mv",
    "a", "b", "n", "adapt_state", "mode",
)  # fmt: skip

_RECORD: dict[str, str] = {
    "sp": "sp",
    "sp_target": "sp_target",
    "yhat": "yhat",
    "yp": "yp",
    "yhatp": "yhatp",
    "u": "u",
    "up": "up",
    "mv": "out",
    "a": "a",
    "b": "b",
    "n": "n",
    "adapt_state": "adapt_state",
    "mode": "mode_actual",
}
"""Trend column → the loop signal it records (:data:`runtime.loop.template.SIGNALS`)."""

_FINAL_INT = {
    "n": "n",
    "adapt_state": "adapt_state",
    "reason": "reason",
    "dead_time_hint": "dead_time_hint",
    "mode": "mode_actual",
}
"""The integer final values of a run (summary key → loop signal), beside the weights a and b."""


@dataclass
class SimResult:
    """Trends, events and final values of one simulated run."""

    trend: dict[str, FloatArray]
    events: list[dict[str, Any]] = field(default_factory=list)
    updates: list[dict[str, float]] = field(default_factory=list)
    final: dict[str, float] = field(default_factory=dict)
    qp_solves: int = 0
    """Scans whose move came from the constrained QP (the unconstrained one broke a limit)."""


class _Recorder:
    """Appends the recorded signals of each scan to lists, one C-level itemgetter call per block.

    Recording scalars rather than the output dictionaries themselves matters: keeping the
    dictionaries would defeat CPython's dictionary free list and was measured twice as slow.
    """

    def __init__(self, ex: Executor, refs: LoopRefs) -> None:
        self._outputs = ex.outputs
        self._per_block: dict[str, list[tuple[str, str]]] = {}
        for col, signal in _RECORD.items():
            b, p = refs.signals[signal]
            self._per_block.setdefault(b, []).append((col, p))
        self._rows: dict[str, list[Any]] = {b: [] for b in self._per_block}
        self.steps = [
            (self._rows[b].append, ex.position(b), operator.itemgetter(*(p for _, p in cp)))
            for b, cp in self._per_block.items()
        ]

    def columns(self, n: int) -> dict[str, FloatArray]:
        out: dict[str, FloatArray] = {}
        for b, cp in self._per_block.items():
            table = np.asarray(self._rows[b], dtype=float).reshape(n, len(cp))
            for j, (col, _) in enumerate(cp):
                out[col] = table[:, j]
        return out


def _loop_graph(cfg: ScenarioConfig, base_dir: Path, adapt: bool) -> LoopGraph:
    """The scenario's loop; ``adapt=False``: plain DMC (the AWO layer built but disabled)."""
    lp = cfg.loop.to_params(cfg.scan_period_s, base_dir)
    if not adapt:
        lp = dataclasses.replace(lp, awo=dataclasses.replace(lp.awo, enable=False))
    return build_loop(cfg.loop.tag, lp, daqp_solver)


def run_scenario(
    cfg: ScenarioConfig, base_dir: Path, *, adapt: bool = True, seed: int | None = None
) -> SimResult:
    """Run a scenario in simulated time; ``adapt=False`` is plain DMC on the same plant and noise."""
    ts = cfg.scan_period_s
    loop = cfg.loop
    graph = _loop_graph(cfg, base_dir, adapt)
    refs = graph.refs
    ex = Executor(compile_graph(graph.spec))
    plant = cfg.plant.build(ts, loop.out_init, cfg.seed if seed is None else seed)
    n = round(cfg.duration_s / ts)
    schedule = {round(s.t_s / ts): refs.set("sp_target", s.sp) for s in cfg.setpoints}
    recorder = _Recorder(ex, refs)
    rec = recorder.steps
    outputs = ex.outputs
    pv_hist: list[float] = []
    pv_col = pv_hist.append
    peaks = ex.position(refs.signals["events"][0])
    dmc = ex.position(refs.signals["u"][0])
    qp_solves = 0
    event_scans: list[tuple[int, dict[str, Any]]] = []
    pv_ch, mv_ch = refs.pv_channel, refs.mv_channel
    reads: dict[str, tuple[float, int]] = {}
    scan = ex.scan
    measure, apply, advance = plant.measure, plant.apply, plant.advance
    for k in range(n):
        for cmd in schedule.get(k, ()):
            ex.submit(cmd)
        y = measure()
        reads[pv_ch] = (y, status.GOOD)
        apply(scan(reads)[mv_ch])
        advance()
        pv_col(y)
        for append, i, get in rec:
            append(get(outputs[i]))
        po = outputs[peaks]
        if po["events"]:
            event_scans.append((k, dict(po)))
        qp_solves += outputs[dmc]["qp_used"]
    columns = {"t_s": np.arange(n) * ts, "pv": np.asarray(pv_hist, dtype=float), **recorder.columns(n)}
    trend = {c: columns[c] for c in TREND_COLUMNS}
    events, updates = _events(trend, event_scans, ts)
    view = LoopView(ex, refs)
    final: dict[str, float] = {"a": float(view.signal("a")), "b": float(view.signal("b"))}
    for key, signal in _FINAL_INT.items():
        final[key] = int(view.signal(signal))
    return SimResult(trend=trend, events=events, updates=updates, final=final, qp_solves=int(qp_solves))


_EVENT_PORTS = (
    "events", "y_onset_k", "yhat_onset_k", "y1_k", "yhat1_k", "y1", "yhat1", "y2_k", "yhat2_k", "y2", "yhat2",
)  # fmt: skip
"""What :func:`_events` reads of the peak detector's outputs on an event scan."""


def _same_but_plant(cfgs: Sequence[ScenarioConfig]) -> None:
    first = cfgs[0].model_dump(exclude={"plant", "seed"})
    for i, c in enumerate(cfgs[1:], 1):
        if c.model_dump(exclude={"plant", "seed"}) != first:
            raise ValueError(
                f"case {i}: a batch runs one loop and one schedule; only the plant and the seed may differ"
            )


def run_batch(cfgs: Sequence[ScenarioConfig], base_dir: Path, *, adapt: bool = True) -> list[SimResult]:
    """:func:`run_scenario` for each of ``cfgs`` at once, in lockstep (:mod:`runtime.graph.batch`).

    The configurations must differ only in their plant and seed: one loop, one setpoint schedule.
    Each result equals the per-case run's to rounding (``tests/test_map_batch.py``).
    """
    if not cfgs:
        return []
    _same_but_plant(cfgs)
    cfg = cfgs[0]
    ts = cfg.scan_period_s
    loop = cfg.loop
    graph = _loop_graph(cfg, base_dir, adapt)
    refs = graph.refs
    keep = {refs.signals[s] for s in (*_RECORD.values(), "a", "b", *_FINAL_INT.values())}
    keep |= {(refs.signals["events"][0], p) for p in _EVENT_PORTS}
    keep.add((refs.signals["u"][0], "qp_used"))
    ex = BatchExecutor(compile_graph(graph.spec), len(cfgs), keep=keep)
    plant = BatchSimulator([c.plant.build(ts, loop.out_init, c.seed) for c in cfgs])
    n = round(cfg.duration_s / ts)
    schedule = {round(s.t_s / ts): refs.set("sp_target", s.sp) for s in cfg.setpoints}
    run = _lockstep(ex, refs, plant, n, schedule)
    t: FloatArray = np.arange(n, dtype=np.float64) * ts
    finals = {key: np.broadcast_to(ex.output(*refs.signals[s]), (len(cfgs),)) for key, s in _FINAL.items()}
    results = []
    for i in range(len(cfgs)):
        trend: dict[str, FloatArray] = {"t_s": t, "pv": run.pv[:, i].copy()}
        trend |= {c: run.columns[c][:, i].copy() for c in run.columns}
        trend = {c: trend[c] for c in TREND_COLUMNS}
        events, updates = _events(trend, run.event_scans[i], ts)
        final: dict[str, float] = {"a": float(finals["a"][i]), "b": float(finals["b"][i])}
        for key in _FINAL_INT:
            final[key] = int(finals[key][i])
        results.append(SimResult(trend, events, updates, final, int(run.qp_solves[i])))
    return results


_FINAL = {"a": "a", "b": "b", **_FINAL_INT}


@dataclass
class _Lockstep:
    """What a batch run recorded: the PV and the trend columns as (samples, cases), each case's
    event scans, and its QP solves."""

    pv: FloatArray
    columns: dict[str, FloatArray]
    event_scans: list[list[tuple[int, dict[str, Any]]]]
    qp_solves: np.ndarray


def _lockstep(
    ex: BatchExecutor, refs: LoopRefs, plant: BatchSimulator, n: int, schedule: dict[int, list[Command]]
) -> _Lockstep:
    size = ex.size
    recorded = [
        (col, ex.position(b), p) for col, (b, p) in ((c, refs.signals[s]) for c, s in _RECORD.items())
    ]
    rows: dict[str, list[Any]] = {col: [] for col, _, _ in recorded}
    pv_rows: list[FloatArray] = []
    outputs = ex.outputs
    pi = ex.position(refs.signals["events"][0])
    di = ex.position(refs.signals["u"][0])
    qp_solves = np.zeros(size, dtype=np.int64)
    event_scans: list[list[tuple[int, dict[str, Any]]]] = [[] for _ in range(size)]
    pv_ch, mv_ch = refs.pv_channel, refs.mv_channel
    good = np.full(size, status.GOOD, dtype=np.int64)
    for k in range(n):
        for cmd in schedule.get(k, ()):
            ex.submit(cmd)
        y = plant.measure()
        plant.apply(np.broadcast_to(ex.scan({pv_ch: (y, good)})[mv_ch], (size,)))
        plant.advance()
        pv_rows.append(y)
        for col, bi, p in recorded:
            rows[col].append(outputs[bi][p])
        po = outputs[pi]
        ev = po["events"]
        if np.any(ev):
            hit = np.flatnonzero(np.broadcast_to(ev, (size,)))
            values = [np.broadcast_to(po[p], (size,))[hit].tolist() for p in _EVENT_PORTS]
            for j, i in enumerate(hit.tolist()):
                event_scans[i].append((k, {p: v[j] for p, v in zip(_EVENT_PORTS, values, strict=True)}))
        qp_solves += outputs[di]["qp_used"]
    columns = {
        col: np.stack([np.broadcast_to(v, (size,)) for v in r]).astype(np.float64) for col, r in rows.items()
    }
    return _Lockstep(np.stack(pv_rows), columns, event_scans, qp_solves)


def _events(
    trend: dict[str, FloatArray], event_scans: list[tuple[int, dict[str, Any]]], ts: float
) -> tuple[list[dict[str, Any]], list[dict[str, float]]]:
    """Onset, peak, update and rollback events from the detector's event scans and the weights."""
    events: list[dict[str, Any]] = []
    change_k = 0
    for k, po in event_scans:
        bits = po["events"]
        if bits & EV_SP_CHANGE:
            change_k = k
        if bits & EV_ONSETS:
            for sig in ("y", "yhat"):
                t = (change_k + po[f"{sig}_onset_k"]) * ts
                events.append({"t_s": t, "kind": "onset", "signal": sig, "value": math.nan})
        for bit, kind, i in ((EV_FIRST_PEAK, "first_peak", "1"), (EV_SECOND_PEAK, "second_peak", "2")):
            if bits & bit:
                for sig in ("y", "yhat"):
                    t = (change_k + po[f"{sig}{i}_k"]) * ts
                    events.append({"t_s": t, "kind": kind, "signal": sig, "value": float(po[f"{sig}{i}"])})
    updates: list[dict[str, float]] = []
    weights = np.column_stack((trend["a"], trend["b"], trend["n"]))
    before = np.vstack(((1.0, 1.0, 0.0), weights[:-1]))
    state = trend["adapt_state"]
    # A scan whose weights differ from the scan before (a NaN differs from everything).
    for k in np.flatnonzero(np.any(weights != before, axis=1)).tolist():
        a, b, n = weights[k].tolist()
        kind = "rollback" if state[k] == ROLLED_BACK else "update"
        updates.append({"t_s": k * ts, "a": a, "b": b, "n": int(n)})
        events.append({"t_s": k * ts, "kind": kind, "signal": "", "value": a})
    events.sort(key=lambda e: e["t_s"])
    return events, updates
