"""Analog input: the plant's PV as read, checked, becomes the loop's PV with a status.

NaN or infinite values and Bad statuses give Bad; a value outside the engineering range
[eu_lo, eu_hi] widened by ``range_margin`` gives BadOutOfRange (a broken transmitter reads off
scale). The value itself passes unchanged, so trends show what the plant sent.

Ports
-----
========== ====== ==================================
input      kind   meaning
========== ====== ==================================
raw        real   value read from the plant
raw_status status status of the read
========== ====== ==================================

========== ====== ==================================
output     kind   meaning
========== ====== ==================================
pv         real   process value
pv_status  status its quality
========== ====== ==================================
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from blocks import status
from blocks.base import Inputs, Outputs, Port
from blocks.batch import Rows, case_inputs, mask, split, take

_BAD_BIT = 0x80000000  # OPC UA severity Bad (blocks.status.is_bad)


@dataclass(frozen=True, slots=True)
class AnalogInputState:
    """No memory is needed; kept for the uniform block shape."""


class AnalogInput:
    """PV quality check at the I/O boundary.

    Parameters
    ----------
    eu_lo, eu_hi : engineering range of the transmitter.
    range_margin : fraction of the span tolerated beyond the range before the value is Bad.
    """

    INPUTS: ClassVar[tuple[Port, ...]] = (
        Port("raw", "real", default=math.nan, doc="value read from the plant"),
        Port("raw_status", "status", default=status.BAD_WAITING_FOR_INITIAL_DATA, doc="status of the read"),
    )
    OUTPUTS: ClassVar[tuple[Port, ...]] = (
        Port("pv", "real", doc="process value"),
        Port("pv_status", "status", doc="quality of pv"),
    )
    FEEDTHROUGH: ClassVar[dict[str, tuple[str, ...]]] = {
        "pv": ("raw",),
        "pv_status": ("raw", "raw_status"),
    }

    def __init__(self, eu_lo: float = -math.inf, eu_hi: float = math.inf, range_margin: float = 0.1) -> None:
        if not eu_lo < eu_hi:
            raise ValueError(f"need eu_lo < eu_hi, got {eu_lo}, {eu_hi}")
        span = eu_hi - eu_lo
        margin = range_margin * span if math.isfinite(span) else 0.0
        self._lo = eu_lo - margin
        self._hi = eu_hi + margin

    def initial_state(self) -> AnalogInputState:
        return AnalogInputState()

    def step(self, state: AnalogInputState, inputs: Inputs) -> tuple[Outputs, AnalogInputState]:
        raw = float(inputs["raw"])
        code = int(inputs["raw_status"])
        if not math.isfinite(raw):
            code = code if status.is_bad(code) else status.BAD
        elif not status.is_bad(code) and not self._lo <= raw <= self._hi:
            code = status.BAD_OUT_OF_RANGE
        return {"pv": raw, "pv_status": code}, state

    # --- a batch of cases (blocks.batch) ---------------------------------------------------------

    def batch_state(self, states: Sequence[AnalogInputState]) -> list[AnalogInputState]:
        return list(states)

    def case_states(self, state: list[AnalogInputState]) -> list[AnalogInputState]:
        return list(state)

    def step_batch(
        self, state: list[AnalogInputState], inputs: Inputs
    ) -> tuple[Outputs, list[AnalogInputState]]:
        """:meth:`step` for every case: a good value in range as arrays, the rest case by case."""
        raw = inputs["raw"]
        code = np.asarray(inputs["raw_status"])
        common = mask(
            np.isfinite(raw) & ((code & _BAD_BIT) == 0) & (self._lo <= raw) & (raw <= self._hi), len(state)
        )

        def vector(rows: Rows) -> Outputs:
            ins = take(inputs, rows)
            return {"pv": ins["raw"], "pv_status": ins["raw_status"]}

        def scalar(i: int) -> Outputs:
            out, _ = self.step(state[i], case_inputs(inputs, i))
            return out

        return split(len(state), common, vector, scalar, self.OUTPUTS), state
