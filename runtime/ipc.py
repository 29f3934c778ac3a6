"""The engine ↔ gateway link: newline-delimited JSON over a loopback TCP connection.

The engine listens; the gateway (its own process) connects. The engine owns the truth; the gateway
is a view with a validated write path, and the engine never waits for it.

Engine → gateway::

    {"type": "hello", "controller": str, "scan_period_s": float, "engine_pid": int,
     "tags": [TagInfo.to_json()...], "methods": [{"path": str, "doc": str}...]}
    {"type": "scan", "scan": int, "time": float (Unix seconds, the scan's time stamp),
     "full": bool, "values": [[tag_id, value, status], ...]}      # changed tags; all when full
    {"type": "write_result", "rid": int, "status": [int, ...]}     # one OPC UA status per item
    {"type": "call_result", "rid": int, "status": int}

Gateway → engine::

    {"type": "gateway", "pid": int}
    {"type": "write", "rid": int, "user": str, "items": [[tag_id, value], ...]}
    {"type": "call", "rid": int, "user": str, "path": str}

The first ``scan`` after ``hello`` is full, so a (re)started gateway resynchronises at once. If the
gateway reads too slowly the engine skips scans for it (it never blocks) and sends the next one
full. Values are JSON numbers, booleans or strings; NaN and ±inf are written as the JSON
extensions ``NaN`` / ``Infinity`` that Python's json reads back.
"""

from __future__ import annotations

import asyncio
import json
from typing import Any

MAX_LINE = 16 * 1024 * 1024


def encode(msg: dict[str, Any]) -> bytes:
    """One message as one line."""
    return json.dumps(msg, separators=(",", ":")).encode() + b"\n"


async def read_message(reader: asyncio.StreamReader) -> dict[str, Any] | None:
    """The next message, or None at end of stream."""
    line = await reader.readline()
    if not line:
        return None
    msg: dict[str, Any] = json.loads(line)
    return msg
