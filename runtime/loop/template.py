"""The standard AWO-DMC loop, defined once: its blocks, their wiring, and the names of its signals.

::

    plant PV ─► ai ─► dmc ─► awo ─► shift ─► ao ─► plant MV
                 │     ▲  │    ▲ (u-space limits, next scan)
                 │   spl  └(ŷ)─► peaks ─► weights ─(a, b)─► awo
                 └─────────────────┘          └──(n)──► shift

``ai`` AnalogInput, ``spl`` SetpointLimiter, ``dmc`` Dmc, ``peaks`` PeakDetector, ``weights``
WeightUpdater, ``awo`` OutputWeighting, ``shift`` DeadTimeShifter, ``ao`` OutputLimiter. Block names
are prefixed with the loop tag (``FIC101_dmc``), so many loops share one graph.

Nothing outside this module spells a block or a port of the loop. The rest of softdcs names what it
wants from a loop in the loop's own vocabulary, and :class:`LoopRefs` resolves the names to
``(block, port)`` once, when the loop is built:

- :data:`SIGNALS` — what the loop shows: ``"mode_actual"`` is ``dmc.mode_actual``;
- :data:`PARAMETERS` — what an operator or engineer sets, and every input it sets:
  ``"out_hi_lim"`` sets both the weighting (which maps it into the DMC's units) and the final
  output limiter;
- :data:`PULSES` — one-scan commands (``"reset_weights"``).

The tag table (:mod:`runtime.loop.tags`), the simulated-time runner and the live engine all read
through these names.

ŷ — the nominal model driven by the controller output — is the DMC's own free response F_k[0]:
the same model, advanced by the moves actually applied, so y − ŷ is exactly the DMC's bias
(ALGORITHM.md §2). A separate :class:`blocks.model_predictor.ModelPredictor` would compute the
same vector a second time (a quarter of the scan budget); it is the block to use when the AWO layer
sits on a controller that has no model of its own.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from blocks.analog_input import AnalogInput
from blocks.base import Block
from blocks.dead_time_shifter import DeadTimeShifter
from blocks.dmc import Dmc, QpSolver
from blocks.output_limiter import OutputLimiter
from blocks.output_weighting import OutputWeighting
from blocks.peak_detector import PeakDetector
from blocks.predictive_check import PredictiveCheck
from blocks.setpoint import SetpointLimiter
from blocks.step_model import FloatArray
from blocks.weight_updater import WeightUpdater
from configs.params import LoopParams
from runtime.graph.executor import Command, Executor
from runtime.graph.spec import Connection, GraphSpec, IoInput, parse_ref

Ref = tuple[str, str]
"""``(block, port)`` in the graph, the block name prefixed with the loop tag."""

SIGNALS: Mapping[str, str] = MappingProxyType(
    {
        "pv": "ai.pv",
        "pv_status": "ai.pv_status",
        "sp": "spl.sp",
        "sp_status": "spl.sp_status",
        "sp_target": "spl.sp_goal",
        "out": "ao.out",
        "out_status": "ao.out_status",
        "mode_actual": "dmc.mode_actual",
        "yhat": "dmc.yhat",
        "u": "dmc.out",
        "bias": "dmc.bias",
        "block_err": "dmc.out_status",
        "up": "awo.up",
        "a": "weights.a",
        "b": "weights.b",
        "n": "weights.n",
        "adapt_state": "weights.adapt_state",
        "reason": "weights.reason",
        "update_count": "weights.update_count",
        "a_ratio": "weights.a_ratio",
        "dead_time_hint": "weights.dead_time_hint",
        "declined_count": "weights.declined_count",
        "forecast_ratio": "weights.forecast_ratio",
        "model_k": "weights.model_k",
        "model_tau_s": "weights.model_tau_s",
        "model_theta_s": "weights.model_theta_s",
        "model_nrmse": "weights.model_nrmse",
        "yp": "peaks.yp",
        "yhatp": "peaks.yhatp",
        "events": "peaks.events",
    }
)
"""What a loop shows: signal name → the block output that carries it."""

PARAMETERS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        "sp_target": ("spl.sp_target",),
        "sp_hi_lim": ("spl.sp_hi_lim",),
        "sp_lo_lim": ("spl.sp_lo_lim",),
        "sp_rate_up": ("spl.sp_rate_up",),
        "sp_rate_dn": ("spl.sp_rate_dn",),
        "mode_target": ("dmc.mode_target",),
        "out_man": ("awo.out_man",),
        "out_hi_lim": ("awo.out_hi_lim", "ao.hi", "weights.out_hi_lim"),
        "out_lo_lim": ("awo.out_lo_lim", "ao.lo", "weights.out_lo_lim"),
        "out_rate_up": ("awo.out_rate_up", "ao.rate_up", "weights.out_rate_up"),
        "out_rate_dn": ("awo.out_rate_dn", "ao.rate_dn", "weights.out_rate_dn"),
        "adapt_enable": ("weights.adapt_enable",),
    }
)
"""What can be set: parameter name → every block input it sets (the first one is read back)."""

PULSES: Mapping[str, str] = MappingProxyType(
    {"reset_weights": "weights.reset", "freeze": "weights.freeze", "rearm": "weights.rearm"}
)
"""One-scan commands: name → the pulse input it sets for one scan."""

_WIRING = (
    "ai.pv -> dmc.pv",
    "ai.pv_status -> dmc.pv_status",
    "ai.pv -> peaks.y",
    "ai.pv_status -> peaks.y_status",
    "ai.pv_status -> weights.pv_status",
    "spl.sp -> dmc.sp",
    "spl.sp_goal -> peaks.sp",
    "dmc.out -> awo.u",
    "dmc.in_auto -> awo.in_auto",
    "dmc.in_auto -> weights.in_auto",
    "dmc.in_auto -> shift.enable",
    "dmc.saturated -> weights.limited",
    "dmc.yhat -> peaks.yhat",
    "peaks.sp_change -> awo.sp_change",
    "weights.a -> awo.a",
    "weights.b -> awo.b",
    "weights.n -> shift.n",
    "awo.up -> shift.x",
    "awo.u_hi_lim -> dmc.out_hi_lim",
    "awo.u_lo_lim -> dmc.out_lo_lim",
    "awo.u_rate_up -> dmc.out_rate_up",
    "awo.u_rate_dn -> dmc.out_rate_dn",
    "awo.u_man -> dmc.out_man",
    "shift.y -> ao.x",
    "dmc.out -> weights.u",
    "ai.pv -> weights.pv",
    "spl.sp -> weights.sp",
    "ao.sent -> weights.mv_prev",
)

_DETECTOR_TO_UPDATER = (
    "sp_change", "valid", "onsets", "n_detected", "first_peak", "y1", "yhat1", "second_peak", "y2",
    "yhat2", "done", "complete", "direction", "overshoot", "iae", "diverging",
)  # fmt: skip
"""What the peak detector tells the weight updater: ports of the same name on both."""


def pv_channel(tag: str) -> str:
    """The plant read channel of a loop's PV (value and status)."""
    return f"{tag}.pv"


def mv_channel(tag: str) -> str:
    """The plant write channel of a loop's MV."""
    return f"{tag}.mv"


def mv_path_channel(tag: str) -> str:
    """The status-only read channel of the result of a loop's last MV write (live time only)."""
    return f"{tag}.mv_path"


@dataclass(frozen=True)
class LoopRefs:
    """One loop's names resolved in its graph: signals, parameters, pulses and I/O channels."""

    tag: str
    signals: Mapping[str, Ref]
    parameters: Mapping[str, tuple[Ref, ...]]
    pulses: Mapping[str, Ref]

    @classmethod
    def of(cls, tag: str) -> LoopRefs:
        def ref(text: str) -> Ref:
            block, port = parse_ref(text)
            return f"{tag}_{block}", port

        return cls(
            tag,
            MappingProxyType({k: ref(v) for k, v in SIGNALS.items()}),
            MappingProxyType({k: tuple(ref(t) for t in v) for k, v in PARAMETERS.items()}),
            MappingProxyType({k: ref(v) for k, v in PULSES.items()}),
        )

    @property
    def pv_channel(self) -> str:
        return pv_channel(self.tag)

    @property
    def mv_channel(self) -> str:
        return mv_channel(self.tag)

    @property
    def mv_path_channel(self) -> str:
        return mv_path_channel(self.tag)

    def set(self, parameter: str, value: Any) -> list[Command]:
        """The commands that set ``parameter`` to ``value`` at the next scan."""
        return [Command(b, p, value) for b, p in self.parameters[parameter]]

    def pulse(self, name: str) -> Command:
        """The command that raises pulse ``name`` for one scan."""
        b, p = self.pulses[name]
        return Command(b, p, True)


@dataclass(frozen=True)
class LoopGraph:
    """A built loop: the graph spec to compile (or merge) and the loop's resolved names."""

    spec: GraphSpec
    refs: LoopRefs


def default_window_s(step_response: FloatArray, ts_s: float) -> float:
    """Detection window: the model's 99 % settling time (dead time included)."""
    s = np.asarray(step_response, dtype=float)
    final = float(s[-1])
    outside = np.nonzero(np.abs(s - final) > 0.01 * abs(final))[0]
    n = int(outside[-1]) + 2 if outside.size else 1
    return n * ts_s


def _detector(lp: LoopParams) -> PeakDetector:
    awo = lp.awo
    window_s = awo.window_s if awo.window_s is not None else default_window_s(lp.step_response, lp.ts_s)
    return PeakDetector(
        lp.ts_s,
        window_s,
        smooth_n=awo.smooth_n,
        onset_threshold=awo.onset_threshold,
        peak_threshold=awo.peak_threshold,
        prominence=awo.prominence,
        second_peak_min=awo.second_peak_min,
        second_peak_window=awo.second_peak_window,
        noise_factor=awo.noise_factor,
    )


def _check(lp: LoopParams, dmc: Dmc) -> PredictiveCheck | None:
    awo = lp.awo
    if not awo.predictive:
        return None
    window_s = awo.window_s if awo.window_s is not None else default_window_s(lp.step_response, lp.ts_s)
    return PredictiveCheck(
        lp.step_response,
        dmc.gain[0],
        lp.p,
        lp.ts_s,
        window=max(round(window_s / lp.ts_s), 2),
        d_max=max(awo.n_max, int(np.count_nonzero(np.asarray(lp.step_response) == 0.0)) + awo.n_max),
        overshoot_limit=awo.overshoot_limit,
        replay_tol=awo.replay_tol,
    )


def _updater(lp: LoopParams, dmc: Dmc) -> WeightUpdater:
    awo = lp.awo
    return WeightUpdater(
        a_lo=awo.a_lo,
        a_hi=awo.a_hi,
        b_lo=awo.b_lo,
        b_hi=awo.b_hi,
        max_step=awo.max_step,
        b_enable=awo.b_enable,
        n_enable=awo.n_enable,
        n_max=awo.n_max,
        converge_tol=awo.converge_tol,
        overshoot_limit=awo.overshoot_limit,
        guard_overshoot=awo.guard_overshoot,
        guard_iae=awo.guard_iae,
        check=_check(lp, dmc),
        ts_s=lp.ts_s,
        confirm=awo.confirm,
    )


def _blocks(lp: LoopParams, qp_solver: QpSolver | None) -> dict[str, Block[Any]]:
    """The loop's blocks in their configuration order (which orders independent blocks' scans)."""
    dmc = Dmc(
        lp.step_response, lp.ts_s, lp.p, lp.m, lp.move_suppression, lp.output_weight, lp.out_init, qp_solver
    )
    return {
        "ai": AnalogInput(lp.pv_lo, lp.pv_hi),
        "spl": SetpointLimiter(lp.ts_s, lp.sp_init),
        "dmc": dmc,
        "peaks": _detector(lp),
        "weights": _updater(lp, dmc),
        "awo": OutputWeighting(lp.ts_s, lp.out_init),
        "shift": DeadTimeShifter(lp.awo.n_max, lp.out_init),
        "ao": OutputLimiter(lp.ts_s, lp.out_init),
    }


def _initial_parameters(lp: LoopParams) -> dict[str, Any]:
    values: dict[str, Any] = {
        "sp_target": lp.sp_init,
        "sp_hi_lim": lp.sp_hi_lim,
        "sp_lo_lim": lp.sp_lo_lim,
        "sp_rate_up": lp.sp_rate_up,
        "sp_rate_dn": lp.sp_rate_dn,
        "mode_target": lp.mode_target,
        "out_hi_lim": lp.out_hi_lim,
        "out_lo_lim": lp.out_lo_lim,
        "out_rate_up": lp.out_rate_up,
        "out_rate_dn": lp.out_rate_dn,
        "adapt_enable": lp.awo.enable,
    }
    # out_man has no configured value: the weighting's default (track the output) stands.
    return {ref: v for name, v in values.items() for ref in PARAMETERS[name]}


def build_loop(
    tag: str, lp: LoopParams, qp_solver: QpSolver | None = None, *, output_path: bool = False
) -> LoopGraph:
    """The blocks, connections, parameters and I/O of one AWO-DMC loop, names prefixed ``tag_``.

    I/O channels: ``<tag>.pv`` (read: value and status), ``<tag>.mv`` (write) and, with
    ``output_path``, ``<tag>.mv_path`` (read: status only — the result of the last MV write, which
    the live engine supplies; simulated time has no failing writes).
    """
    refs = LoopRefs.of(tag)

    def q(ref: str) -> str:
        return f"{tag}_{ref}"

    wiring = [*_WIRING, *(f"peaks.{p} -> weights.{p}" for p in _DETECTOR_TO_UPDATER)]
    conns = []
    for w in wiring:
        c = Connection.parse(w)
        conns.append(Connection(q(c.src), c.src_port, q(c.dst), c.dst_port))
    io_inputs = {refs.pv_channel: IoInput(q("ai.raw"), q("ai.raw_status"))}
    if output_path:
        # The status of the last MV write: Bad puts the DMC in IMAN (output path broken).
        io_inputs[refs.mv_path_channel] = IoInput(None, q("dmc.out_path_status"))
    spec = GraphSpec(
        blocks={q(n): b for n, b in _blocks(lp, qp_solver).items()},
        connections=conns,
        params={q(k): v for k, v in _initial_parameters(lp).items()},
        io_inputs=io_inputs,
        io_outputs={refs.mv_channel: q(SIGNALS["out"])},
        exposed=set(),
    )
    return LoopGraph(spec, refs)


def merge(specs: list[GraphSpec]) -> GraphSpec:
    """One graph from several loops (their names are already distinct)."""
    out = GraphSpec(blocks={}, connections=[])
    for s in specs:
        out.blocks.update(s.blocks)
        out.connections.extend(s.connections)
        out.params.update(s.params)
        out.io_inputs.update(s.io_inputs)
        out.io_outputs.update(s.io_outputs)
        out.exposed |= s.exposed
    return out


class LoopView:
    """One loop of a running executor, read by the loop's own names, resolved once.

    The executor replaces each block's output dictionary every scan but keeps the list that holds
    them and each block's input dictionary, so a view holds those and indexes them directly.
    """

    def __init__(self, ex: Executor, refs: LoopRefs) -> None:
        self.refs = refs
        self._ex = ex
        self._outputs = ex.outputs
        self._signals = {name: (ex.position(b), p) for name, (b, p) in refs.signals.items()}
        self._params = {name: (ex.inputs[b], p) for name, ((b, p), *_) in refs.parameters.items()}

    def signal(self, name: str) -> Any:
        """The signal's value after the last scan; ``None`` before the first scan."""
        i, port = self._signals[name]
        return self._outputs[i].get(port)

    def param(self, name: str) -> Any:
        """The parameter's current value (what a write set, or the configured value)."""
        inputs, port = self._params[name]
        return inputs[port]

    def param_next(self, name: str) -> Any:
        """The parameter's value when the next scan starts: :meth:`param` with the writes queued since."""
        block, port = self.refs.parameters[name][0]
        return self._ex.param_next(block, port)

    def signal_slot(self, name: str) -> tuple[list[dict[str, Any]], int, str]:
        """``(outputs, index, port)``: ``outputs[index][port]`` is the signal, for hot readers."""
        i, port = self._signals[name]
        return self._outputs, i, port

    def param_slot(self, name: str) -> tuple[dict[str, Any], str]:
        """``(inputs, port)``: ``inputs[port]`` is the parameter, for hot readers."""
        return self._params[name]
