"""The engine's end of the gateway link: a private socket pair per gateway it starts.

No port, no path, nothing another local process can open: for every gateway it starts, the engine
makes a socket pair (:meth:`GatewayLink.attach`), serves one end and hands the other to the
gateway process as an inherited file descriptor (ARCHITECTURE.md §4). Whoever holds the other end
was started by this engine, so the user a Write carries is the gateway's authenticated session's,
and no other process can command the engine.

The engine publishes each scan's changed tags to the connected gateway (never blocking: a gateway
that reads too slowly misses scans and then gets a full one) and answers its requests: a
:class:`~runtime.link.messages.Write` is validated item by item against the state of the scan
that just ran (:meth:`~runtime.loop.tags.TagTable.validate`) and accepted items become commands
for the next scan; a :class:`~runtime.link.messages.Call` raises a method's pulse. The engine logs
no event per write: the gateway, which alone sees every attempt and the session it came from,
writes the one audit event per attempt.
"""

from __future__ import annotations

import asyncio
import math
import socket
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import structlog

from blocks import status
from runtime.graph.executor import Executor
from runtime.link.codec import engine_codec
from runtime.link.messages import (
    Call,
    CallResult,
    EngineMessage,
    GatewayHello,
    GatewayMessage,
    Hello,
    Scan,
    Write,
    WriteResult,
)
from runtime.loop.tags import Effect, FenceChange, TagTable

Row = tuple[str, str, Any]

log = structlog.get_logger()

HIGH_WATER = 1 << 20
"""Bytes queued to a slow gateway beyond which scans are skipped for it."""


@dataclass
class LinkState:
    """What the Diagnostics tags show of the link; created before the link that updates it."""

    connected: bool = False
    gateway_pid: int = 0
    skipped: int = 0


class Durable(Protocol):
    """Where an accepted write is made durable before it is answered (:mod:`runtime.engine.retain`)."""

    async def commit(self, rows: list[Row]) -> bool: ...


@dataclass(frozen=True)
class Retention:
    """The retain store and how a write's effects become its rows."""

    store: Durable
    rows: Callable[[list[Effect]], list[Row]]


NOT_DURABLE = status.BAD_RESOURCE_UNAVAILABLE
"""A valid write that could not be made durable: refused, nothing changed (the store's disk is
read-only, full or failing). "An operating system resource is not available" is what happened, and
a client may retry once it is back; acknowledging it and losing it at the next restart would not do."""


class GatewayLink:
    """The engine's end of :mod:`runtime.link`: :meth:`attach` a gateway, :meth:`publish` a scan."""

    def __init__(
        self,
        table: TagTable,
        executor: Executor,
        hello: Hello,
        state: LinkState,
        retention: Retention | None = None,
    ) -> None:
        self.table = table
        self.retention = retention
        self.executor = executor
        self.hello = hello
        self.state = state
        self._codec = engine_codec()
        self._task: asyncio.Task[None] | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._sent: list[tuple[int, Any, int]] = []
        """The rows of the last scan sent, in table order."""
        self._need_full = True
        self._greeted = False

    async def __aenter__(self) -> GatewayLink:
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._writer is not None:
            self._writer.close()
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)

    async def attach(self) -> socket.socket:
        """A new private link: this end is served here, the returned end is the gateway's to inherit.

        The previous gateway's link, if any, is closed: one gateway at a time.
        """
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        reader, writer = await asyncio.open_connection(sock=ours)
        if self._task is not None:
            self._task.cancel()
        self._task = asyncio.create_task(self._on_client(reader, writer), name="gateway-link")
        return theirs

    def publish(self, scan: int, t_unix: float) -> None:
        """Send this scan's changed tags (all of them to a new gateway); never blocks.

        Nothing is sent before the gateway has said who it is: it is still starting its server,
        and a backlog of stale scans would only delay the current one.
        """
        w = self._writer
        if w is None or not self._greeted:
            return
        if w.transport.get_write_buffer_size() > HIGH_WATER:
            self.state.skipped += 1
            self._need_full = True
            return
        rows = self.table.snapshot()
        full = self._need_full
        sent = self._sent
        if full or len(sent) != len(rows):
            values = rows
        else:
            # The table's rows come in the same order every scan: row i against what row i was.
            values = [r for r, last in zip(rows, sent, strict=True) if r != last and not _both_nan(last, r)]
        self._sent = rows
        self._need_full = False
        w.write(self._codec.frame(Scan(scan, t_unix, full, values)))

    def handle(self, msg: GatewayMessage) -> EngineMessage | None:
        """The reply to one gateway message (None if it needs none); commands queued for the next scan."""
        if isinstance(msg, GatewayHello):
            self.state.gateway_pid = msg.pid
            self._greeted = True
            self._need_full = True
            return None
        if isinstance(msg, Write):
            codes = []
            for tag_id, value in msg.items:
                # Item by item: a later item is judged with an earlier one's new fence in place.
                code, effects = self.table.validate(tag_id, value, msg.role)
                self.table.accept(effects, self.executor.submit)
                codes.append(code)
            return WriteResult(msg.rid, codes)
        if isinstance(msg, Call):
            code, commands = self.table.call(msg.path, msg.role)
            for cmd in commands:
                self.executor.submit(cmd)
            return CallResult(msg.rid, code)
        return None

    async def answer(self, msg: GatewayMessage) -> EngineMessage | None:
        """:meth:`handle`, with a Write made durable before it is answered when a store is given.

        The request's items are validated one by one as in :meth:`handle`, their commands staged
        (the next checks see them, no scan applies them) and its engineer's limits set; then all
        its retained rows are committed in one transaction, off the scan's thread. Committed: the
        commands go to the next scan and the answer is what validation said. Not committed: the
        commands are dropped, the limits put back, and every item that was Good is
        :data:`NOT_DURABLE`. Messages are answered one at a time, in order, so the next request is
        judged only once this one has taken effect or been undone.
        """
        if self.retention is None or not isinstance(msg, Write):
            return self.handle(msg)
        table, ex = self.table, self.executor
        codes: list[int] = []
        effects: list[Effect] = []
        undo: list[tuple[Any, str, float]] = []
        for tag_id, value in msg.items:
            code, item_effects = table.validate(tag_id, value, msg.role)
            undo += [(e.hard, e.name, e.hard.get(e.name)) for e in item_effects if isinstance(e, FenceChange)]
            table.accept(item_effects, ex.stage)
            effects += item_effects
            codes.append(code)
        if effects and not await self.retention.store.commit(self.retention.rows(effects)):
            ex.drop_staged()
            for hard, name, old in reversed(undo):
                hard.set(name, old)
            codes = [NOT_DURABLE if c == status.GOOD else c for c in codes]
        else:
            ex.release_staged()
        return WriteResult(msg.rid, codes)

    async def _on_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self._writer is not None:
            self._writer.close()
        self._writer = writer
        self._need_full = True
        self._greeted = False
        self.state.connected = True
        writer.write(self._codec.frame(self.hello))
        log.info("gateway_connected")
        try:
            while (msg := await self._codec.read(reader)) is not None:
                reply = await self.answer(msg)
                if reply is not None:
                    writer.write(self._codec.frame(reply))
        except (ConnectionError, ValueError, asyncio.IncompleteReadError) as exc:
            log.warning("gateway_link_error", error=f"{type(exc).__name__}: {exc}")
        finally:
            if self._writer is writer:
                self._writer = None
                self.state.connected = False
                log.warning("gateway_disconnected")
            writer.close()


def _both_nan(prev: tuple[int, Any, int], row: tuple[int, Any, int]) -> bool:
    return (
        prev[2] == row[2]
        and isinstance(prev[1], float)
        and isinstance(row[1], float)
        and math.isnan(prev[1])
        and math.isnan(row[1])
    )
