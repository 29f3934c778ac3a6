"""The weight updater over a batch of cases (:mod:`blocks.batch`): quiet scans as arrays.

Most scans of :meth:`blocks.weight_updater.WeightUpdater.step` change nothing but the predictive
check's record: no command, no setpoint change, no event of the peak detector, no inhibit, and no
transient going badly with a proposal waiting. Such a scan's outputs are the last scan's, because
they are a function of the state alone. So the batch keeps

- every case's scalar :class:`~blocks.adapt_state.WeightUpdaterState` (the rare scans run the
  scalar ``step`` on it, unchanged),
- the record's buffers as ``(B, size)`` arrays, each case's :class:`TransientRecord` holding views
  of its row, and its write position ``count`` as an array (synchronised around a scalar step),
- what the quiet test reads of each state, and the outputs, as arrays refreshed after every
  scalar step.

A scan then costs four fancy-indexed stores for the quiet cases and one scalar step per other case.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from blocks.adapt_state import DISABLED, FROZEN, R_LIMITED, R_NOT_AUTO, R_PV_BAD, WeightUpdaterState
from blocks.base import Inputs, Outputs, Port
from blocks.batch import case_inputs, dtype_of, mask
from blocks.predictive_check import TransientRecord

_BAD_BIT = 0x80000000
_BUFFERS = ("u", "y", "r", "mv")


@dataclass
class WeightUpdaterBatch:
    """The batch's state: the scalar states, the records' arrays, the quiet test's and the outputs'."""

    states: list[WeightUpdaterState]
    buffers: dict[str, np.ndarray] | None
    count: np.ndarray
    records: list[TransientRecord | None]
    adapt_state: np.ndarray
    reason: np.ndarray
    busy: np.ndarray
    """Cases whose state makes a scan with nothing new do more than record: a check pending on a
    measured transient (the early warning), a proposal waiting to be judged, or a frozen state that
    an inhibit's end would clear."""
    watch_overshoot: np.ndarray
    outputs: dict[str, np.ndarray]


class AdaptBatch:
    """Batch machinery of one :class:`~blocks.weight_updater.WeightUpdater` (its ``step_batch``).

    Parameters
    ----------
    step : the block's scalar step.
    outputs_of : the block's outputs as a function of a state.
    record_size : the predictive check's record length; 0 without a check.
    overshoot_limit : the block's accepted overshoot (the "going badly" test).
    ports : the block's outputs.
    """

    def __init__(
        self,
        step: Callable[[WeightUpdaterState, Inputs], tuple[Outputs, WeightUpdaterState]],
        outputs_of: Callable[[WeightUpdaterState], Outputs],
        record_size: int,
        overshoot_limit: float,
        ports: Sequence[Port],
    ) -> None:
        self._step = step
        self._outputs_of = outputs_of
        self._size = record_size
        self._limit = overshoot_limit
        self._ports = tuple(ports)

    def batch_state(self, states: Sequence[WeightUpdaterState]) -> WeightUpdaterBatch:
        size = len(states)
        if size < 1:
            raise ValueError("a batch needs at least one case")
        outputs = {p.name: np.zeros(size, dtype=dtype_of(p)) for p in self._ports}
        batch = WeightUpdaterBatch(
            states=list(states),
            buffers=None,
            count=np.zeros(size, dtype=np.int64),
            records=[None] * size,
            adapt_state=np.zeros(size, dtype=np.int64),
            reason=np.zeros(size, dtype=np.int64),
            busy=np.zeros(size, dtype=bool),
            watch_overshoot=np.zeros(size, dtype=bool),
            outputs=outputs,
        )
        if self._size:
            batch.buffers = {b: np.zeros((size, self._size)) for b in _BUFFERS}
        for i in range(size):
            self._adopt(batch, i)
            self._refresh(batch, i)
        return batch

    def case_states(self, batch: WeightUpdaterBatch) -> list[WeightUpdaterState]:
        for i in range(len(batch.states)):
            self._lend(batch, i)
        return list(batch.states)

    def step_batch(self, batch: WeightUpdaterBatch, inputs: Inputs) -> tuple[Outputs, WeightUpdaterBatch]:
        size = len(batch.states)
        enable = mask(inputs["adapt_enable"], size)
        state = batch.adapt_state
        # Anything that makes the scalar step do more than record (see the module docstring).
        busy = batch.busy & ~batch.watch_overshoot
        for name in ("reset", "rearm", "freeze", "sp_change", "done", "diverging", "onsets", "first_peak",
                     "second_peak", "limited"):  # fmt: skip
            busy = busy | inputs[name]
        busy = busy | np.logical_not(inputs["in_auto"])
        busy = busy | ((np.asarray(inputs["pv_status"]) & _BAD_BIT) != 0)
        busy = busy | (batch.busy & (np.asarray(inputs["overshoot"]) > self._limit))
        quiet = ~mask(busy, size)
        # Disabled and staying so: nothing at all; enabled: the record, unless it is the first scan
        # since being enabled (DISABLED → IDLE is a state change).
        quiet &= np.where(enable, state != DISABLED, state == DISABLED)
        if batch.buffers is not None:
            rows = np.flatnonzero(quiet & enable)
            if rows.size:
                pos = batch.count[rows] % self._size
                b = batch.buffers
                for name, port in (("u", "u"), ("y", "pv"), ("r", "sp")):
                    v = inputs[port]
                    b[name][rows, pos] = v[rows] if isinstance(v, np.ndarray) else v
                v = inputs["mv_prev"]
                b["mv"][rows, pos - 1] = v[rows] if isinstance(v, np.ndarray) else v
                batch.count[rows] += 1
        for i in np.flatnonzero(~quiet).tolist():
            self._lend(batch, i)
            _, batch.states[i] = self._step(batch.states[i], case_inputs(inputs, i))
            self._adopt(batch, i)
            self._refresh(batch, i)
        return {k: v.copy() for k, v in batch.outputs.items()}, batch

    def _lend(self, batch: WeightUpdaterBatch, i: int) -> None:
        """Case ``i``'s record is up to date for its scalar state."""
        rec = batch.records[i]
        if rec is not None:
            rec.count = int(batch.count[i])

    def _adopt(self, batch: WeightUpdaterBatch, i: int) -> None:
        """Case ``i``'s record, after a scalar step, lives in the batch's arrays."""
        st = batch.states[i]
        rec = st.record
        if batch.buffers is None:
            return
        if rec is None:
            # The scalar step creates its record at its first scan; the batch's exists from the start.
            rec = st.record = TransientRecord(self._size)
        if rec is not batch.records[i]:
            for name in _BUFFERS:
                row = batch.buffers[name][i]
                row[:] = getattr(rec, name)
                setattr(rec, name, row)
            batch.records[i] = rec
        batch.count[i] = rec.count

    def _refresh(self, batch: WeightUpdaterBatch, i: int) -> None:
        st = batch.states[i]
        batch.adapt_state[i] = st.adapt_state
        batch.reason[i] = st.reason
        waiting = st.learning and st.proposal is not None and st.proposal != st.judged
        early = bool(st.pending) and st.measured
        clears = st.adapt_state == FROZEN and st.reason in (R_NOT_AUTO, R_LIMITED, R_PV_BAD)
        batch.busy[i] = waiting or early or clears
        # Only an overshoot beyond the limit makes a waiting proposal or a pending check act.
        batch.watch_overshoot[i] = not clears
        for k, v in self._outputs_of(st).items():
            batch.outputs[k][i] = v
