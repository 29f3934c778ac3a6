"""The robustness map's axes as text: ``LO:HI:N`` ranges and comma-separated fractions.

The same parser reads the ``softdcs map`` flags and a scenario's ``map:`` section, so one grid
can be named either way; a bad value raises ``ValueError`` saying what was expected and what was
got, which the caller turns into an error naming the flag or the field.
"""

from __future__ import annotations

import math

import numpy as np


def parse_axis(
    text: str, *, integer: bool = False, positive: bool = True
) -> tuple[float, ...] | tuple[int, ...]:
    """``LO:HI:N``: N values from LO to HI (geometric for positive factors, linear otherwise, rounded
    to whole samples with ``integer``), or one value."""
    want = "LO:HI:N with LO ≤ HI, N ≥ 1" + (" and LO > 0" if positive else "") + " (or one value)"
    parts = str(text).split(":")
    try:
        if len(parts) == 1:
            lo = hi = float(parts[0])
            n = 1
        elif len(parts) == 3:
            lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
        else:
            raise ValueError(text)
    except ValueError:
        raise ValueError(f"expected {want}, got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi or n < 1 or (positive and lo <= 0.0):
        raise ValueError(f"expected {want}, got {text!r}")
    if n == 1 and lo != hi:
        raise ValueError(f"expected one value or N > 1, got N = 1 with LO ≠ HI in {text!r}")
    values = np.geomspace(lo, hi, n) if positive and n > 1 else np.linspace(lo, hi, n)
    if integer:
        return tuple(dict.fromkeys(round(float(v)) for v in values))
    return tuple(round(float(v), 9) for v in values)


def parse_fractions(text: str) -> tuple[float, ...]:
    """``0,0.25,0.5``: second-lag fractions of the time constant, each in [0, 1]."""
    try:
        values = tuple(float(x) for x in str(text).split(","))
    except ValueError:
        raise ValueError(f"expected comma-separated fractions in [0, 1], got {text!r}") from None
    if not values or any(not 0.0 <= v <= 1.0 for v in values):
        raise ValueError(f"expected comma-separated fractions in [0, 1], got {text!r}")
    return values
