"""Block modes with the Foundation Fieldbus MODE_BLK bit values.

Actual mode follows FF precedence: OOS > IMAN > MAN (forced, e.g. by a bad PV) > target.
Only one bit is set in a target or actual mode; PERMITTED is the OR of the allowed bits.
"""

from __future__ import annotations

OOS = 0x80
IMAN = 0x40
LO = 0x20
MAN = 0x10
AUTO = 0x08

NAMES: dict[int, str] = {OOS: "OOS", IMAN: "IMAN", LO: "LO", MAN: "MAN", AUTO: "AUTO"}
BY_NAME: dict[str, int] = {v: k for k, v in NAMES.items()}


def name(mode: int) -> str:
    """Name of a single-bit mode, or hex for anything else."""
    return NAMES.get(mode, f"0x{mode:02X}")
