"""Signal quality as OPC UA StatusCode numbers, so a status travels unchanged from a block to a tag.

Only the severity bits matter to the blocks: ``is_bad`` and ``is_uncertain``. The numbers are those
of OPC UA Part 4 / Part 6 (they are plain integers; no OPC UA library is imported here).
"""

from __future__ import annotations

import math

GOOD = 0x00000000
GOOD_CLAMPED = 0x00300000
UNCERTAIN_LAST_USABLE_VALUE = 0x40900000
BAD = 0x80000000
BAD_NO_COMMUNICATION = 0x80310000
BAD_WAITING_FOR_INITIAL_DATA = 0x80320000
BAD_OUT_OF_SERVICE = 0x808D0000
BAD_SENSOR_FAILURE = 0x808C0000
BAD_OUT_OF_RANGE = 0x803C0000

_SEVERITY_MASK = 0xC0000000

NAMES: dict[int, str] = {
    GOOD: "Good",
    GOOD_CLAMPED: "GoodClamped",
    UNCERTAIN_LAST_USABLE_VALUE: "UncertainLastUsableValue",
    BAD: "Bad",
    BAD_NO_COMMUNICATION: "BadNoCommunication",
    BAD_WAITING_FOR_INITIAL_DATA: "BadWaitingForInitialData",
    BAD_OUT_OF_SERVICE: "BadOutOfService",
    BAD_SENSOR_FAILURE: "BadSensorFailure",
    BAD_OUT_OF_RANGE: "BadOutOfRange",
}


def is_bad(status: int) -> bool:
    """True for any Bad severity (top bit set)."""
    return (status & _SEVERITY_MASK) == 0x80000000


def is_uncertain(status: int) -> bool:
    """True for Uncertain severity."""
    return (status & _SEVERITY_MASK) == 0x40000000


def is_good(status: int) -> bool:
    """True for Good severity (sub-codes such as GoodClamped included)."""
    return (status & _SEVERITY_MASK) == 0


def usable(value: float, status: int) -> bool:
    """A value a controller may act on: finite and not Bad."""
    return not is_bad(status) and math.isfinite(value)


def name(status: int) -> str:
    """Human-readable name; unknown codes as hex."""
    return NAMES.get(status, f"0x{status:08X}")
