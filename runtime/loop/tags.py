"""The controller's tags: what operators see over OPC UA, where each value comes from, what a write
sets and how it is validated — one table (:data:`LOOP_TAGS`) applied to every loop.

A tag's path is ``<loop tag>/<PARAM>`` (``FIC101/SP``, ``FIC101/MODE_BLK/TARGET``) or
``Diagnostics/<NAME>``; the gateway places it under ``Objects/<controller>/``. A tag shows a loop
signal or parameter (:mod:`runtime.loop.template` names them) and a writable tag sets a parameter.

Validation happens in the engine, against the state the next scan will start from: the loop's
parameters as the scan that just ran left them, with every write accepted since (an earlier item
of the same request included), the engineer's range, and the loop's actual mode after that scan.
Two writes between the same two scans are so judged together: an SP_LO_LIM cannot cross an
SP_HI_LIM accepted a moment before, and an engineer's narrowed range pulls the operator's limits
as they will be, not as they were. It returns one OPC UA status per item:

- ``BadNodeIdUnknown``: no tag with that id;
- ``BadNotWritable``: a read-only tag;
- ``BadTypeMismatch``: a value of the wrong type (the gateway has already mapped OPC UA types to
  the tag's kind, so this is a second line);
- ``BadOutOfRange``: NaN, ±inf, or outside the tag's limits — which are other parameters
  (SP inside [SP_LO_LIM, SP_HI_LIM]) or the engineering range (SP_HI_LIM ≤ the PV's EU high);
- ``BadInvalidState``: not allowed in the current mode (OUT written while not in MAN).

An accepted write becomes executor commands for the next scan.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from blocks import modes, status
from configs.live import LiveLoop
from runtime.graph.executor import Command, Executor
from runtime.link.messages import Kind, MethodInfo, Role, TagInfo, allows
from runtime.loop.limits import FENCES, HardLimits, pulled_inside
from runtime.loop.rules import Flag, InMan, LoopContext, OneOf, Rate, Rule, Within
from runtime.loop.template import LoopRefs, LoopView

PERMITTED_MODES = (modes.OOS, modes.MAN, modes.AUTO)
NORMAL_MODE = modes.AUTO

Reader = Callable[[], tuple[Any, int]]
Unit = Literal["pv", "out", "pv/s", "out/s", "pv/out", "s", ""]
EuRange = Literal["pv", "mv", "a", "b"]


# --- the table ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LoopTag:
    """One loop parameter as operators see it.

    Exactly one of ``signal`` (a loop signal), ``param`` (a loop parameter's current value),
    ``hard`` (one of the engineer's limits) or ``constant`` says what it shows; ``status`` names the
    signal carrying its OPC UA status. A tag with ``sets`` is writable by ``role`` and up: an
    accepted write sets that parameter (or the engineer's limit), checked by ``rule``.
    """

    name: str
    kind: Kind
    signal: str | None = None
    status: str | None = None
    param: str | None = None
    hard: str | None = None
    constant: int | None = None
    sets: str | None = None
    rule: Rule | None = None
    role: Role | None = None
    unit: Unit = ""
    eu: EuRange | None = None
    doc: str = ""


_STATES = "0 idle 1 waiting 2 updated 3 converged 4 frozen 5 rolled back 6 off 7 declined"
OPR: Role = "operator"
ENG: Role = "engineer"

LOOP_TAGS: tuple[LoopTag, ...] = (
    LoopTag("PV", "real", "pv", "pv_status", unit="pv", eu="pv", doc="process value"),
    LoopTag("SP", "real", "sp", "sp_status", sets="sp_target", rule=Within(("sp_lo_lim",), ("sp_hi_lim",)),
            role=OPR, unit="pv", eu="pv", doc="working setpoint; a write sets the target"),
    LoopTag("SP_TARGET", "real", "sp_target", unit="pv", eu="pv", doc="setpoint target"),
    LoopTag("OUT", "real", "out", "out_status", sets="out_man",
            rule=InMan(Within(("out_lo_lim",), ("out_hi_lim",))), role=OPR, unit="out", eu="mv",
            doc="output to the plant; writable in MAN"),
    LoopTag("MODE_BLK/TARGET", "int", param="mode_target", sets="mode_target",
            rule=OneOf(PERMITTED_MODES), role=OPR, doc="target mode: OOS 128, MAN 16, AUTO 8"),
    LoopTag("MODE_BLK/ACTUAL", "int", "mode_actual", doc="actual mode"),
    LoopTag("MODE_BLK/PERMITTED", "int", constant=sum(PERMITTED_MODES), doc="permitted modes (bits)"),
    LoopTag("MODE_BLK/NORMAL", "int", constant=NORMAL_MODE, doc="normal mode"),
    # the operator's limits in effect, inside the engineer's range (runtime/loop/limits.py)
    LoopTag("SP_HI_LIM", "real", param="sp_hi_lim", sets="sp_hi_lim",
            rule=Within(("sp_lo_lim",), ("sp_hi_eng", "eu_hi")), role=OPR, unit="pv", eu="pv",
            doc="setpoint high limit, ≤ SP_HI_ENG"),
    LoopTag("SP_LO_LIM", "real", param="sp_lo_lim", sets="sp_lo_lim",
            rule=Within(("sp_lo_eng", "eu_lo"), ("sp_hi_lim",)), role=OPR, unit="pv", eu="pv",
            doc="setpoint low limit, ≥ SP_LO_ENG"),
    LoopTag("SP_RATE_UP", "real", param="sp_rate_up", sets="sp_rate_up", rule=Rate("sp_rate_up_max"),
            role=OPR, unit="pv/s", doc="setpoint ramp up per second, ≤ SP_RATE_UP_MAX; 0 = no ramp"),
    LoopTag("SP_RATE_DN", "real", param="sp_rate_dn", sets="sp_rate_dn", rule=Rate("sp_rate_dn_max"),
            role=OPR, unit="pv/s", doc="setpoint ramp down per second, ≤ SP_RATE_DN_MAX; 0 = no ramp"),
    LoopTag("OUT_HI_LIM", "real", param="out_hi_lim", sets="out_hi_lim",
            rule=Within(("out_lo_lim",), ("out_hi_eng", "eu_hi")), role=OPR, unit="out", eu="mv",
            doc="output high limit, ≤ OUT_HI_ENG"),
    LoopTag("OUT_LO_LIM", "real", param="out_lo_lim", sets="out_lo_lim",
            rule=Within(("out_lo_eng", "eu_lo"), ("out_hi_lim",)), role=OPR, unit="out", eu="mv",
            doc="output low limit, ≥ OUT_LO_ENG"),
    LoopTag("OUT_RATE_UP", "real", param="out_rate_up", sets="out_rate_up", rule=Rate("out_rate_up_max"),
            role=OPR, unit="out/s", doc="output rate up per second, ≤ OUT_RATE_UP_MAX; 0 = none"),
    LoopTag("OUT_RATE_DN", "real", param="out_rate_dn", sets="out_rate_dn", rule=Rate("out_rate_dn_max"),
            role=OPR, unit="out/s", doc="output rate down per second, ≤ OUT_RATE_DN_MAX; 0 = none"),
    # the engineer's range (a write also pulls the operator's limits inside it)
    LoopTag("SP_HI_ENG", "real", hard="sp_hi_eng", sets="sp_hi_eng", rule=Within(("sp_lo_eng",), ("eu_hi",)),
            role=ENG, unit="pv", eu="pv", doc="hard setpoint high limit (engineer)"),
    LoopTag("SP_LO_ENG", "real", hard="sp_lo_eng", sets="sp_lo_eng", rule=Within(("eu_lo",), ("sp_hi_eng",)),
            role=ENG, unit="pv", eu="pv", doc="hard setpoint low limit (engineer)"),
    LoopTag("OUT_HI_ENG", "real", hard="out_hi_eng", sets="out_hi_eng",
            rule=Within(("out_lo_eng",), ("eu_hi",)), role=ENG, unit="out", eu="mv",
            doc="hard output high limit (engineer)"),
    LoopTag("OUT_LO_ENG", "real", hard="out_lo_eng", sets="out_lo_eng",
            rule=Within(("eu_lo",), ("out_hi_eng",)), role=ENG, unit="out", eu="mv",
            doc="hard output low limit (engineer)"),
    LoopTag("SP_RATE_UP_MAX", "real", hard="sp_rate_up_max", sets="sp_rate_up_max", rule=Rate(), role=ENG,
            unit="pv/s", doc="largest SP_RATE_UP an operator may set; 0 = unlimited allowed"),
    LoopTag("SP_RATE_DN_MAX", "real", hard="sp_rate_dn_max", sets="sp_rate_dn_max", rule=Rate(), role=ENG,
            unit="pv/s", doc="largest SP_RATE_DN an operator may set; 0 = unlimited allowed"),
    LoopTag("OUT_RATE_UP_MAX", "real", hard="out_rate_up_max", sets="out_rate_up_max", rule=Rate(),
            role=ENG, unit="out/s", doc="largest OUT_RATE_UP an operator may set; 0 = unlimited allowed"),
    LoopTag("OUT_RATE_DN_MAX", "real", hard="out_rate_dn_max", sets="out_rate_dn_max", rule=Rate(),
            role=ENG, unit="out/s", doc="largest OUT_RATE_DN an operator may set; 0 = unlimited allowed"),
    LoopTag("ADAPT_ENABLE", "bool", param="adapt_enable", sets="adapt_enable", rule=Flag(), role=ENG),
    LoopTag("YHAT", "real", "yhat", unit="pv", eu="pv", doc="nominal model output ŷ"),
    LoopTag("U", "real", "u", unit="out", doc="DMC output before weighting"),
    LoopTag("A", "real", "a", eu="a", doc="gain weight a"),
    LoopTag("B", "real", "b", eu="b", doc="exponent weight b"),
    LoopTag("N", "int", "n", doc="dead-time shift, samples"),
    LoopTag("ADAPT_STATE", "int", "adapt_state", doc=_STATES),
    LoopTag("ADAPT_REASON", "int", "reason", doc="reason code of ADAPT_STATE"),
    LoopTag("UPDATE_COUNT", "int", "update_count"),
    LoopTag("A_RATIO", "real", "a_ratio", doc="last ŷ′/y′ at the first peak"),
    LoopTag("DEAD_TIME_HINT", "int", "dead_time_hint", doc="samples to add to the model dead time"),
    LoopTag("DECLINED_COUNT", "int", "declined_count", doc="AWO updates declined before they were applied"),
    LoopTag("FORECAST_RATIO", "real", "forecast_ratio",
            doc="forecast IAE with the last candidate weights / without them (< 1: the candidate helps)"),
    LoopTag("MODEL_K", "real", "model_k", unit="pv/out", doc="plant gain identified from the last transient"),
    LoopTag("MODEL_TAU", "real", "model_tau_s", unit="s", doc="plant time constant identified, s"),
    LoopTag("MODEL_THETA", "real", "model_theta_s", unit="s", doc="plant dead time identified, s"),
    LoopTag("MODEL_NRMSE", "real", "model_nrmse",
            doc="RMS error of that fit over the PV's spread in the transient"),
    LoopTag("YP", "real", "yp", unit="pv/s", doc="y′"),
    LoopTag("YHATP", "real", "yhatp", unit="pv/s", doc="ŷ′"),
    LoopTag("BIAS", "real", "bias", unit="pv", doc="y − ŷ"),
    LoopTag("BLOCK_ERR", "status", "block_err", doc="OPC UA status of OUT"),
)  # fmt: skip
"""Every loop's tags, in address-space order."""

LOOP_METHODS: tuple[tuple[str, str, Role, str], ...] = (
    ("ResetWeights", "reset_weights", ENG, "a = b = 1, n = 0"),
    ("FreezeAdaptation", "freeze", ENG, "stop adapting until re-armed"),
    ("RearmAdaptation", "rearm", ENG, "adapt again after converged/frozen/rolled back"),
)
"""``(method name, pulse, role, doc)`` of every loop object."""


# --- the table bound to an executor -------------------------------------------------------------


@dataclass
class Tag:
    """A tag with its engine-side binding: how to read it and, if writable, how to set it."""

    info: TagInfo
    read: Reader
    validate: Callable[[Any], int] | None = None
    apply: Callable[[Any], list[Effect]] | None = None
    role: Role | None = None
    """The least role that may write it."""


@dataclass(frozen=True)
class Method:
    """A method with the command it raises."""

    info: MethodInfo
    command: Command
    role: Role


Diagnostic = tuple[str, Kind, str, str, Callable[[], Any]]
"""``(name, kind, unit, doc, getter)`` of one ``Diagnostics/<name>`` tag."""


def _signal_reader(view: LoopView, name: str, status_name: str | None) -> Reader:
    outputs, i, port = view.signal_slot(name)
    sport = view.signal_slot(status_name)[2] if status_name else None

    def read() -> tuple[Any, int]:
        out = outputs[i]
        if port not in out:
            return None, status.BAD_WAITING_FOR_INITIAL_DATA
        return out[port], int(out[sport]) if sport else status.GOOD

    return read


def _param_reader(view: LoopView, name: str) -> Reader:
    inputs, port = view.param_slot(name)

    def read() -> tuple[Any, int]:
        return inputs[port], status.GOOD

    return read


def _constant_reader(value: Any) -> Reader:
    def read() -> tuple[Any, int]:
        return value, status.GOOD

    return read


def _getter_reader(getter: Callable[[], Any]) -> Reader:
    def read() -> tuple[Any, int]:
        return getter(), status.GOOD

    return read


_CONVERT: Mapping[Kind, Callable[[Any], Any]] = {
    "real": float,
    "int": int,
    "bool": bool,
    "string": str,
    "status": int,
}


def _type_ok(kind: Kind, value: Any) -> bool:
    if kind == "real":
        return isinstance(value, float | int) and not isinstance(value, bool)
    if kind in ("int", "status"):
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "bool":
        return isinstance(value, bool)
    return isinstance(value, str)


def _ranges(loop: LiveLoop) -> dict[EuRange, tuple[float, float] | None]:
    return {
        "pv": loop.pv_range,
        "mv": loop.io.mv_range,
        "a": (loop.awo.a_lo, loop.awo.a_hi),
        "b": (loop.awo.b_lo, loop.awo.b_hi),
    }


def _units(loop: LiveLoop) -> dict[Unit, str]:
    return {
        "pv": loop.pv_unit,
        "out": loop.out_unit,
        "pv/s": f"{loop.pv_unit}/s",
        "out/s": f"{loop.out_unit}/s",
        "pv/out": f"{loop.pv_unit}/{loop.out_unit}",
        "s": "s",
        "": "",
    }


def _hard_limits(loop: LiveLoop) -> HardLimits:
    """The engineer's range at start: the configured limits and rates (runtime/loop/limits.py)."""
    lim = loop.limits
    return HardLimits(
        lim.sp_hi_lim,
        lim.sp_lo_lim,
        lim.out_hi_lim,
        lim.out_lo_lim,
        lim.sp_rate_up,
        lim.sp_rate_dn,
        lim.out_rate_up,
        lim.out_rate_dn,
    )


def _reader(spec: LoopTag, ctx: LoopContext) -> Reader:
    if spec.signal is not None:
        return _signal_reader(ctx.view, spec.signal, spec.status)
    if spec.param is not None:
        return _param_reader(ctx.view, spec.param)
    if spec.hard is not None:
        hard, name = ctx.hard, spec.hard
        return lambda: (hard.get(name), status.GOOD)
    return _constant_reader(spec.constant)


@dataclass(frozen=True)
class FenceChange:
    """A new engineer's limit, for :meth:`TagTable.accept` to set (it is not a block input)."""

    hard: HardLimits
    name: str
    value: float
    loop: str


Effect = Command | FenceChange
"""What an accepted write does: an executor command (next scan) or a new engineer's limit (at once)."""


def _applier(spec: LoopTag, ctx: LoopContext, parameter: str) -> Callable[[Any], list[Effect]]:
    refs, convert = ctx.view.refs, _CONVERT[spec.kind]
    if parameter not in FENCES:
        return lambda v: list(refs.set(parameter, convert(v)))
    fenced, side = FENCES[parameter]

    def apply_fence(v: Any) -> list[Effect]:
        # The engineer's limit holds once accepted; the operator's limits it pulls inside follow
        # at the next scan, like every command. What is pulled is the limit as that scan would
        # take it: one accepted since the last scan counts (it would otherwise stand, outside).
        value = convert(v)
        effects: list[Effect] = [FenceChange(ctx.hard, parameter, value, ctx.view.refs.tag)]
        for name in fenced:
            pulled = pulled_inside(side, float(ctx.view.param_next(name)), value)
            if pulled is not None:
                effects += refs.set(name, pulled)
        return effects

    return apply_fence


def _bind(spec: LoopTag, loop: LiveLoop, ctx: LoopContext, tag_id: int) -> Tag:
    eu = _ranges(loop)[spec.eu] if spec.eu is not None else None
    info = TagInfo(
        tag_id,
        f"{loop.tag}/{spec.name}",
        spec.kind,
        spec.sets is not None,
        _units(loop)[spec.unit],
        eu,
        spec.doc,
        spec.role or "",
    )
    read = _reader(spec, ctx)
    if spec.sets is None or spec.rule is None or spec.role is None:
        return Tag(info, read)
    check = spec.rule.bind(eu)

    def validate(v: Any) -> int:
        return check(ctx, v)

    return Tag(info, read, validate, _applier(spec, ctx, spec.sets), spec.role)


class TagTable:
    """All tags and methods of one controller, bound to its executor, with ids in table order."""

    def __init__(
        self,
        ex: Executor,
        loops: Sequence[tuple[LiveLoop, LoopRefs]],
        diagnostics: Sequence[Diagnostic] = (),
    ) -> None:
        self.tags: list[Tag] = []
        self.methods: list[Method] = []
        self.hard: dict[str, HardLimits] = {}
        for loop, refs in loops:
            ctx = LoopContext(LoopView(ex, refs), _hard_limits(loop))
            self.hard[loop.tag] = ctx.hard
            for spec in LOOP_TAGS:
                self.tags.append(_bind(spec, loop, ctx, len(self.tags)))
            for name, pulse, role, doc in LOOP_METHODS:
                method = MethodInfo(f"{loop.tag}/{name}", doc, role)
                self.methods.append(Method(method, refs.pulse(pulse), role))
        for name, kind, unit, doc, getter in diagnostics:
            info = TagInfo(len(self.tags), f"Diagnostics/{name}", kind, False, unit, None, doc)
            self.tags.append(Tag(info, _getter_reader(getter)))
        self.by_path = {t.info.path: t for t in self.tags}
        self.methods_by_path = {m.info.path: m for m in self.methods}
        # What snapshot() walks every scan, decided once: a tag's id, its reader, whether it is real.
        self._readers = [(t.info.id, t.read, t.info.kind == "real") for t in self.tags]

    @property
    def infos(self) -> tuple[TagInfo, ...]:
        return tuple(t.info for t in self.tags)

    def snapshot(self) -> list[tuple[int, Any, int]]:
        """(id, value, status) of every tag after the last scan; a non-finite Good real is Uncertain."""
        good, uncertain, isfinite = status.GOOD, status.UNCERTAIN_LAST_USABLE_VALUE, math.isfinite
        rows: list[tuple[int, Any, int]] = []
        append = rows.append
        for tag_id, read, real in self._readers:
            value, code = read()
            if real and code == good and isinstance(value, float) and not isfinite(value):
                code = uncertain
            append((tag_id, value, code))
        return rows

    def validate(self, tag_id: int, value: Any, role: Role = "engineer") -> tuple[int, list[Effect]]:
        """The status of writing ``value`` as ``role`` and, if Good, what applies it; changes nothing.

        Give the effects to :meth:`accept`: an engineer's limit takes effect then (the operator's
        limits it pulls inside follow as commands); everything else changes only by the commands,
        at the next scan.
        """
        if not 0 <= tag_id < len(self.tags):
            return status.BAD_NODE_ID_UNKNOWN, []
        tag = self.tags[tag_id]
        if tag.validate is None or tag.apply is None or tag.role is None:
            return status.BAD_NOT_WRITABLE, []
        if not allows(role, tag.role):
            return status.BAD_USER_ACCESS_DENIED, []
        if not _type_ok(tag.info.kind, value):
            return status.BAD_TYPE_MISMATCH, []
        code = tag.validate(value)
        if code != status.GOOD:
            return code, []
        return status.GOOD, tag.apply(value)

    def accept(self, effects: list[Effect], submit: Callable[[Command], None]) -> None:
        """Carry out what :meth:`validate` answered Good: commands to ``submit``, fences set now."""
        for effect in effects:
            if isinstance(effect, FenceChange):
                effect.hard.set(effect.name, effect.value)
            else:
                submit(effect)

    def call(self, path: str, role: Role = "engineer") -> tuple[int, list[Command]]:
        """The status of calling method ``path`` as ``role`` and, if Good, its command."""
        method = self.methods_by_path.get(path)
        if method is None:
            return status.BAD_NODE_ID_UNKNOWN, []
        if not allows(role, method.role):
            return status.BAD_USER_ACCESS_DENIED, []
        return status.GOOD, [method.command]
