"""Delay of the plant input by n samples, with the paper's gap fill (ALGORITHM.md §3).

A FIFO holds what is still to be sent. Each scan the new value is queued; while more than n values
are queued the oldest leaves, so with n constant the output is x(k−n) exactly and n = 0 is the
identity. When n grows by Δ the queue is short by Δ and the last output is repeated for Δ scans —
the gap fill — after which the output continues with x(k−n), without a bump. When n shrinks, the
oldest values are dropped and the output jumps ahead (downstream rate limits apply).

``enable`` False (e.g. the loop is not in AUTO) sends x straight through and refills the queue with it, so
resuming with n > 0 holds the output for n scans instead of replaying stale values.

Ports
-----
====== ====== ==============================================
input  kind   meaning
====== ====== ==============================================
x      real   value to delay (the weighted output u_p)
n      int    delay in samples, clamped to [0, n_max]
enable bool   delay on (False: pass through)
====== ====== ==============================================

====== ====== ==============================================
output kind   meaning
====== ====== ==============================================
y      real   delayed value
n_act  int    delay in effect after clamping
====== ====== ==============================================
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from blocks.base import Inputs, Outputs, Port
from blocks.batch import ALL, Rows, case_inputs, mask, split, take


@dataclass(slots=True)
class DeadTimeShifterState:
    """Queued values (oldest first) and the last output (updated in place by ``step``)."""

    queue: deque[float]
    last: float


class DeadTimeShifterBatch:
    """Every case's queue right-aligned in a ``(B, n_max + 1)`` array (newest last), its length
    and the last output beside it (see :meth:`DeadTimeShifter.step_batch`)."""

    def __init__(self, states: Sequence[DeadTimeShifterState], capacity: int) -> None:
        self.size = len(states)
        self.capacity = capacity
        self.queue = np.zeros((self.size, capacity))
        self.length = np.zeros(self.size, dtype=np.int64)
        self.last = np.array([s.last for s in states], dtype=float)
        self._rows = np.arange(self.size)
        for i, s in enumerate(states):
            self.put(i, s)

    def row(self, i: int) -> DeadTimeShifterState:
        n = int(self.length[i])
        return DeadTimeShifterState(deque(self.queue[i, self.capacity - n :].tolist()), float(self.last[i]))

    def put(self, i: int, state: DeadTimeShifterState) -> None:
        n = len(state.queue)
        self.length[i] = n
        if n:
            self.queue[i, self.capacity - n :] = state.queue
        self.last[i] = state.last

    def oldest(self, rows: Rows, n: np.ndarray, block: np.ndarray) -> np.ndarray:
        """The value n + 1 places from the newest, per case (the one that leaves the queue)."""
        index = self._rows if rows is ALL else np.arange(block.shape[0])
        leaving: np.ndarray = block[index, self.capacity - 1 - n]
        return leaving


class DeadTimeShifter:
    """Variable delay line with gap fill.

    Parameters
    ----------
    n_max : longest delay in samples; the queue never holds more than n_max + 1 values.
    y_init : output before any input was seen.
    """

    INPUTS: ClassVar[tuple[Port, ...]] = (
        Port("x", "real", doc="value to delay"),
        Port("n", "int", default=0, doc="delay in samples"),
        Port("enable", "bool", default=True, doc="delay on; False passes x through"),
    )
    OUTPUTS: ClassVar[tuple[Port, ...]] = (
        Port("y", "real", doc="delayed value"),
        Port("n_act", "int", doc="delay in effect", diagnostic=True),
    )
    FEEDTHROUGH: ClassVar[dict[str, tuple[str, ...]]] = {"y": ("x", "n", "enable"), "n_act": ("n",)}

    def __init__(self, n_max: int, y_init: float = math.nan) -> None:
        if n_max < 0:
            raise ValueError(f"n_max must be ≥ 0, got {n_max}")
        self.n_max = int(n_max)
        self.y_init = float(y_init)

    def initial_state(self) -> DeadTimeShifterState:
        return DeadTimeShifterState(deque(), self.y_init)

    def step(self, state: DeadTimeShifterState, inputs: Inputs) -> tuple[Outputs, DeadTimeShifterState]:
        x = float(inputs["x"])
        n = min(max(int(inputs["n"]), 0), self.n_max)
        q = state.queue
        if not inputs["enable"]:
            q.clear()
            q.extend((x,) * n)
            state.last = x
            return {"y": x, "n_act": n}, state
        q.append(x)
        while len(q) > n + 1:
            q.popleft()
        if len(q) == n + 1:
            y = q.popleft()
        else:
            y = state.last if math.isfinite(state.last) else x
        state.last = y
        return {"y": y, "n_act": n}, state

    # --- a batch of cases (blocks.batch) ---------------------------------------------------------

    def batch_state(self, states: Sequence[DeadTimeShifterState]) -> DeadTimeShifterBatch:
        return DeadTimeShifterBatch(states, self.n_max + 1)

    def case_states(self, state: DeadTimeShifterBatch) -> list[DeadTimeShifterState]:
        return [state.row(i) for i in range(state.size)]

    def step_batch(self, state: DeadTimeShifterBatch, inputs: Inputs) -> tuple[Outputs, DeadTimeShifterBatch]:
        """:meth:`step` for every case: a delay that holds (the queue is n long, so one value enters
        and the oldest leaves) as arrays; a change of n, the gap fill and the pass-through case by case."""
        n = np.clip(np.asarray(inputs["n"], dtype=np.int64), 0, self.n_max)
        common = mask(np.asarray(inputs["enable"], dtype=bool) & (state.length == n), state.size)

        def vector(rows: Rows) -> Outputs:
            ins = take(inputs, rows)
            nr = np.broadcast_to(n, (state.size,))[rows]
            block = state.queue[rows]
            block[:, :-1] = block[:, 1:]
            block[:, -1] = ins["x"]
            if rows is not ALL:
                state.queue[rows] = block
            y = state.oldest(rows, nr, block)
            state.last[rows] = y
            return {"y": y, "n_act": nr.copy()}

        def scalar(i: int) -> Outputs:
            st = state.row(i)
            out, st = self.step(st, case_inputs(inputs, i))
            state.put(i, st)
            return out

        return split(state.size, common, vector, scalar, self.OUTPUTS), state
