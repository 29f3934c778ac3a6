"""Output position and rate limiting shared by the DMC (MAN moves) and the output limiter."""

from __future__ import annotations

EPS = 1e-9
"""What counts as a limit having changed a value (against rounding in the move arithmetic)."""


def limit_move(target: float, last: float, hi: float, lo: float, up: float, dn: float) -> tuple[float, bool]:
    """Move from ``last`` toward ``target`` by at most ``up``/``dn``, then clamp into [lo, hi].

    Position limits win over the rate limit: a value outside freshly moved limits lands on them in
    one step. Returns the value and whether a limit changed it.
    """
    u = target
    if u > last + up:
        u = last + up
    elif u < last - dn:
        u = last - dn
    u = min(u, hi)
    u = max(u, lo)
    return u, abs(u - target) > EPS
