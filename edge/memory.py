"""The garbage collector around a process's start: paused while the long-lived state is built,
that state frozen out of its reach once built.

A node's start makes millions of objects that live as long as the process (the block graph and
tag table in the engine, the address space in the gateway). With the collector on, every 700
allocations may start a collection, and each full one walks everything made so far: measured with
2000 loops, two thirds of the gateway's address-space build (14 s against 4.8 s) and most of the
engine's tag table (2.0 s against 0.3 s). Paused, nothing is collected until the build ends; then
one full collection frees what the build threw away, and :func:`gc.freeze` moves what is left
to the permanent generation, so no later collection walks it again (a full pass over ~134k
objects was measured at 56–109 ms in the engine: a sure overrun).
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def long_lived() -> Iterator[None]:
    """Collector paused for the block; on the way out one collection, then what survives frozen.

    The collector is re-enabled only if it was on before (a caller that turned it off keeps it off).
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        gc.collect()
        gc.freeze()
        if was_enabled:
            gc.enable()
