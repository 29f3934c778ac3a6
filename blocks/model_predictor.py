"""ŷ: the nominal step-response model driven by the controller output u (ALGORITHM.md §2).

The AWO layer compares the plant output y with ŷ. ŷ uses the same model and the same free-response
update as the DMC, so y − ŷ is exactly the DMC's bias. ŷ(k) depends on moves up to k−1 only (u does not feed
through), so the block may sit after the DMC in the same scan.

Ports
-----
====== ====== ==========================================================
input  kind   meaning
====== ====== ==========================================================
u      real   controller output (the DMC's out)
y_init real   value ŷ starts from (wired to the PV); read until it is finite
====== ====== ==========================================================

====== ====== ==========================================================
output kind   meaning
====== ====== ==========================================================
yhat   real   ŷ(k)
====== ====== ==========================================================
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from blocks.base import Inputs, Outputs, Port
from blocks.step_model import FloatArray, FreeResponseViews, extended_step


@dataclass(slots=True)
class ModelPredictorState:
    """Free response of the model and the last input (updated in place by ``step``)."""

    free: FloatArray
    u_last: float
    initialized: bool


class ModelPredictor:
    """Nominal model output ŷ(k) from the controller output.

    Parameters
    ----------
    step_response : s₁…s_N at the scan period (the DMC's model).
    u_init : controller output before the first scan.
    """

    INPUTS: ClassVar[tuple[Port, ...]] = (
        Port("u", "real", doc="controller output"),
        Port("y_init", "real", default=math.nan, doc="initial ŷ (the PV at start)"),
    )
    OUTPUTS: ClassVar[tuple[Port, ...]] = (Port("yhat", "real", doc="model output ŷ"),)
    FEEDTHROUGH: ClassVar[dict[str, tuple[str, ...]]] = {"yhat": ("y_init",)}

    def __init__(self, step_response: Sequence[float] | FloatArray, u_init: float = 0.0) -> None:
        s = np.asarray(step_response, dtype=float)
        if s.ndim != 1 or s.size < 1 or not np.all(np.isfinite(s)):
            raise ValueError("step_response must be a non-empty 1-D vector of finite numbers")
        self._s_ext = extended_step(s)
        self.u_init = float(u_init)
        self._views: FreeResponseViews | None = None

    def initial_state(self) -> ModelPredictorState:
        return ModelPredictorState(np.zeros(self._s_ext.size), self.u_init, False)

    def step(self, state: ModelPredictorState, inputs: Inputs) -> tuple[Outputs, ModelPredictorState]:
        u = float(inputs["u"])
        if not state.initialized:
            y0 = float(inputs["y_init"])
            if not math.isfinite(y0):
                # Without a starting value ŷ would be offset from y; wait, tracking u meanwhile.
                state.u_last = u
                return {"yhat": math.nan}, state
            state.free[:] = y0
            state.initialized = True
        free = state.free
        views = self._views
        if views is None or views.free is not free:
            views = self._views = FreeResponseViews(free, 1)
        yhat = float(free[0])
        views.advance(self._s_ext, u - state.u_last)
        state.u_last = u
        return {"yhat": yhat}, state
