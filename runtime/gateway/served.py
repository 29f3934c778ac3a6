"""How each tag kind is served: its OPC UA value type, and the check of what the engine sends.

========  ==========  ==========================================  ================================
kind      DataType    a client may write (widened without loss)   an engine value is served if
========  ==========  ==========================================  ================================
real      Double      Double, Float                               a float (an int is widened)
int       Int32       Int32, Int16, UInt16, SByte, Byte           an int in Int32 range (3.0 is 3)
bool      Boolean     Boolean                                     a bool (0/1 as False/True)
string    String      String                                      a str
status    UInt32      (read-only: an OPC UA StatusCode)           an int in UInt32 range
========  ==========  ==========================================  ================================

A Float written to a Double is accepted: widening is exact (every float32 is a float64) and some
HMIs write Float. An engine value that does not fit is served Bad (BadTypeMismatch, or
BadOutOfRange for an int beyond its type) and logged once per session: a bug to report, not a value
to show.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any, cast

import structlog
from asyncua import ua
from asyncua.server.monitored_item_service import MonitoredItemValues

from blocks import status
from edge.opcua import values
from edge.opcua.values import ValueType
from runtime.link.messages import Kind, TagInfo

log = structlog.get_logger()

_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1
_UINT32_MAX = 2**32 - 1


def _real(v: Any) -> float:
    if type(v) is float:
        return v
    if type(v) is int:
        return float(v)
    raise TypeError(v)


def _int32(v: Any) -> int:
    if type(v) is float and v.is_integer():
        v = int(v)  # lossless: 3.0 is 3
    if type(v) is int and _INT32_MIN <= v <= _INT32_MAX:
        return v
    raise TypeError(v)


def _bool(v: Any) -> bool:
    if type(v) is bool:
        return v
    if type(v) is int and v in (0, 1):
        return bool(v)  # lossless: 0/1
    raise TypeError(v)


def _uint32(v: Any) -> int:
    if type(v) is int and 0 <= v <= _UINT32_MAX:
        return v
    raise TypeError(v)


def _str(v: Any) -> str:
    if type(v) is str:
        return v
    raise TypeError(v)


@dataclass(frozen=True)
class Served:
    """A kind as served: its value type and the check of an engine value (raises TypeError)."""

    type: ValueType
    check: Callable[[Any], Any]


KINDS: Mapping[Kind, Served] = {
    "real": Served(values.REAL, _real),
    "int": Served(values.INT32, _int32),
    "bool": Served(values.BOOLEAN, _bool),
    "string": Served(values.STRING, _str),
    "status": Served(values.UINT32, _uint32),
}


ASYNCUA_SET_CURRENT = MonitoredItemValues.set_current_datavalue
"""asyncua's own, as imported (before :func:`share_monitored_values`): the test reads its source."""


def share_monitored_values() -> None:
    """Monitored items keep the value they were last given as it is, not a deep copy of it.

    asyncua 2.1.0's ``MonitoredItemValues.set_current_datavalue`` deep-copies every value written
    to a node once per monitored item on it, "to prevent referencing the inner value": a writer
    that changed the ``DataValue`` after writing it would otherwise change the item's last value
    too. Nothing in the gateway does: it writes a new ``DataValue`` for every value, and asyncua's
    own writes replace the stored one, never change it (OPCUA_NOTES §3). The copy was a fifth of
    the gateway's time with one subscriber on every tag of 500 loops. What an item compares and
    sends is the same value either way; ``tests/test_monitored_values.py`` pins the original (it
    must still be the deep copy this replaces), and the gateway's subscription tests still hold.
    """
    MonitoredItemValues.set_current_datavalue = _keep_current  # type: ignore[method-assign]


def _keep_current(self: MonitoredItemValues, cur_val: ua.DataValue) -> None:
    self.old_dvalue = self.current_dvalue
    self.current_dvalue = cur_val


@dataclass(slots=True)
class TagNode:
    """One published tag: its node and the last value the engine sent."""

    info: TagInfo
    nodeid: ua.NodeId
    kind: Served
    source_ts: datetime
    value: Any = None
    status: int = status.BAD_WAITING_FOR_INITIAL_DATA
    warned: bool = False  # an unpublishable engine value was logged once this session

    def data_value(self, now: datetime) -> ua.DataValue:
        """What a client reads: the value with its status, stamped with the scan time."""
        code = self.status
        value = self.value
        vtype = self.kind.type
        if status.is_bad(code) or value is None:
            if not status.is_bad(code):
                code = status.BAD_WAITING_FOR_INITIAL_DATA
            value = vtype.default  # asyncua serves null with a Bad status anyway
        else:
            try:
                value = self.kind.check(value)
            except TypeError:
                if not self.warned:
                    self.warned = True
                    log.warning("engine_value_invalid", path=self.info.path, kind=self.info.kind, value=value)
                code = status.BAD_TYPE_MISMATCH if type(value) is not int else status.BAD_OUT_OF_RANGE
                value = vtype.default
        return ua.DataValue(
            Value=ua.Variant(value, vtype.vtype, is_array=False),
            StatusCode=ua.StatusCode(ua.UInt32(code)),
            SourceTimestamp=cast(ua.DateTime, self.source_ts),
            ServerTimestamp=cast(ua.DateTime, now),
        )
