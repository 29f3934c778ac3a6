"""The gateway: an asyncua server in front of one engine (see :mod:`runtime.gateway` for the picture).

A Bad status always comes with a null value on the wire: asyncua enforces Part 4 §7.7.1 ("if the
StatusCode indicates an error then the value is to be ignored and the Server shall set it to
null"). The last value from the engine is kept here (it is the ``old`` value in the audit) but is
not served while the link is down.

**The audit.** The gateway is the one place that sees every write attempt — refused here for its
type, refused by the engine for its range or mode, accepted — and the session it came from, so it
writes exactly one ``operator_write`` event per item of a Write request (user, path, old and new
value, status) and one ``operator_call`` per method call, once the final status is known. The
engine logs none.
"""

from __future__ import annotations

import asyncio
import contextvars
import os
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any

import structlog
from asyncua import Server, ua
from asyncua.crypto.permission_rules import User, UserRole

from blocks import status
from edge.audit import AUDIT_FILE, AuditTrail
from edge.memory import long_lived
from edge.opcua.endpoints import application_uri
from edge.opcua.rights import Rights
from edge.opcua.values import ValueType
from edge.opcua.writes import WriteHook, WriteItem, plain
from edge.security.accounts import check_role
from edge.security.serving import Access, hear_every_login, let_clients_in
from edge.security.users import LoginEvent
from runtime.gateway import address_space
from runtime.gateway.address_space import AddressSpace
from runtime.gateway.engine_link import EngineLink
from runtime.gateway.history_read import GatewayHistory, Historised
from runtime.gateway.history_recorder import OFF, HistoryRecorder, HistorySettings, historised
from runtime.gateway.history_store import HISTORY_FILE
from runtime.gateway.sessions import carry_call_user
from runtime.link.codec import gateway_codec
from runtime.link.messages import CallResult, GatewayHello, Hello, Role, Scan, TagInfo, WriteResult

DEFAULT_NAMESPACE_URI = "urn:softdcs:controller"
REQUEST_TIMEOUT_S = 2.0
LINGER_S = 1.0
"""How long a gateway whose engine link closed keeps serving BadNoCommunication before it exits."""

HISTORY_TAGS = (
    TagInfo(-1, "Diagnostics/HISTORY_STATUS", "status",
            doc="status of the history: Good, BadResourceUnavailable (failing), BadOutOfService (off)"),
    TagInfo(-2, "Diagnostics/HISTORY_MESSAGE", "string", doc="what the history is doing, or why not"),
    TagInfo(-3, "Diagnostics/HISTORY_LOST", "int", doc="samples never stored (full queue, failed writes)"),
)  # fmt: skip
"""The gateway's own tags: the engine knows nothing of the history."""

log = structlog.get_logger()


def _name(code: int) -> str:
    """asyncua's name of a status code (it knows every one; the log says the name, not a number)."""
    return str(ua.StatusCode(ua.UInt32(code)).name)


def _attribute(attribute_id: int) -> str:
    """An attribute's name, or its number for an id no attribute has (a client may send any UInt32)."""
    try:
        return ua.AttributeIds(attribute_id).name
    except ValueError:
        return str(attribute_id)


@dataclass(frozen=True)
class GatewayOptions:
    """How the gateway lets clients in (``gateway.security``, as the engine passes it on), its files,
    and its history (``gateway.history``; None, or no data directory: no history)."""

    access: Access = field(default_factory=Access)
    data_dir: Path | None = None
    name: str = "softdcs"
    history: HistorySettings | None = field(default_factory=HistorySettings)


class Gateway:
    """The OPC UA server in front of one engine. ``async with Gateway(...) as gw: await gw.run()``.

    The constructor does no work; entering starts the OPC UA server (address space empty until the
    engine's Hello); :meth:`run` serves the engine's link until it closes; leaving stops the
    server. :attr:`ready` is set once the first full scan has been applied. ``engine`` is this
    gateway's end of the private link its engine made (an inherited socket, see
    :mod:`runtime.engine.link`): one engine, one link, for the life of the process.
    """

    def __init__(
        self,
        engine: socket.socket,
        endpoint: str,
        namespace_uri: str = DEFAULT_NAMESPACE_URI,
        request_timeout_s: float = REQUEST_TIMEOUT_S,
        *,
        options: GatewayOptions | None = None,
    ) -> None:
        self.engine = engine
        self.endpoint = endpoint
        self.namespace_uri = namespace_uri
        self.request_timeout_s = request_timeout_s
        self.options = options if options is not None else GatewayOptions(Access(insecure=True))
        data = self.options.data_dir
        self.audit = AuditTrail(data / AUDIT_FILE if data is not None else None)
        self.rights = Rights(self.options.access.anonymous)
        self.ready = asyncio.Event()
        self._server = Server()
        self._codec = gateway_codec()
        self._ns = 0
        self._space: AddressSpace | None = None
        self._link: EngineLink | None = None
        self._call_user = contextvars.ContextVar[User | None]("call_user", default=None)
        self._writes = WriteHook(self._server, self._decide_writes, self._audit_foreign)
        self._started = 0.0
        settings = self.options.history
        self.history = HistoryRecorder(data / HISTORY_FILE, settings) if data and settings else None
        self._historised: dict[ua.NodeId, Historised] = {}
        self._history_paths: dict[int, str] = {}
        self._history_shown: tuple[int, str, int] | None = None
        iserver = self._server.iserver
        read = self.history.read if self.history is not None else None
        iserver.history_manager = GatewayHistory(iserver, read, self._historised)

    # lifecycle

    async def __aenter__(self) -> Gateway:
        self._started = time.monotonic()
        server = self._server
        await server.init()
        server.set_endpoint(self.endpoint)
        server.set_server_name(f"softdcs gateway ({self.namespace_uri})")
        await self._secure(server)
        self._ns = await server.register_namespace(self.namespace_uri)
        carry_call_user(server.iserver, self._call_user)
        self.rights.install(server)
        self.audit.open()
        if self.history is not None:
            await asyncio.to_thread(self.history.open)  # may move a bad file aside: not on the loop
        else:
            log.info(
                "history_off", reason="no data directory" if self.options.data_dir is None else "disabled"
            )
        await server.start()
        hear_every_login(server)
        return self

    async def _secure(self, server: Server) -> None:
        """Endpoints, certificates, users and session limits as the options say (ARCHITECTURE.md §4)."""
        opts = self.options
        await let_clients_in(
            server, opts.access, component="gateway", endpoint=self.endpoint,
            app_uri=application_uri(opts.name, "gateway"), data_dir=opts.data_dir, on_login=self._login,
        )  # fmt: skip

    def _login(self, event: LoginEvent) -> None:
        """One audit record per session activation, accepted or refused (never a password)."""
        self.audit.record("session_login", **event.fields())

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._link is not None:
            self._link.close()
            self._link = None
        await self._server.stop()
        self.audit.close()
        if self.history is not None:
            await asyncio.to_thread(self.history.close)

    # the engine link

    async def run(self) -> None:
        """Serve the engine's link until it closes (the engine stopped, died, or replaced us).

        Every tag is then BadNoCommunication; the server stays up :data:`LINGER_S` longer so that
        subscribers get that status in a publish cycle before the connection goes.
        """
        reader, writer = await asyncio.open_connection(sock=self.engine)
        await self._serve_engine(reader, writer)
        await asyncio.sleep(LINGER_S)

    async def _serve_engine(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """The engine session: Hello, then scans and replies until the link closes."""
        reason = "closed by engine"
        link: EngineLink | None = None
        try:
            writer.write(self._codec.frame(GatewayHello(os.getpid())))
            await writer.drain()
            hello = await self._codec.read(reader)
            if not isinstance(hello, Hello):
                raise ValueError(f"expected hello, got {type(hello).__name__}")
            # The address space lives as long as the gateway (edge/memory.py).
            with long_lived():
                address_space.check_hello(hello, reserved={t.path for t in HISTORY_TAGS})
                await address_space.build(
                    self._server, self._ns, hello, self._method_handler, self._known,
                    historised=self._historises, own=HISTORY_TAGS,
                )  # fmt: skip
            await self._show_history()
            link = self._link = EngineLink(writer, self._codec)
            log.info(
                "engine_link_up",
                controller=hello.controller,
                engine_pid=hello.engine_pid,
                tags=len(hello.tags),
                methods=len(hello.methods),
            )
            await self._follow(reader, link, hello)
        except asyncio.CancelledError:
            reason = "gateway stopping"
            raise
        except (OSError, EOFError, asyncio.IncompleteReadError) as e:
            reason = f"{type(e).__name__}: {e}"
        except (ValueError, KeyError, TypeError, IndexError) as e:
            # A malformed message is a protocol error: drop the link; the engine resyncs on reconnect.
            reason = f"protocol error: {type(e).__name__}: {e}"
            log.error("engine_protocol_error", error=reason, exc_info=True)
        finally:
            self._link = None
            if link is not None:
                link.close()
            else:
                writer.close()
            if self._space is not None:
                await self._mark_no_communication()
                log.warning("engine_link_lost", reason=reason, tags=len(self._space.by_id))

    async def _follow(self, reader: asyncio.StreamReader, link: EngineLink, hello: Hello) -> None:
        """Apply the engine's scans and hand its replies to the requests waiting for them."""
        while (msg := await self._codec.read(reader)) is not None:
            if isinstance(msg, Scan):
                await self._apply_scan(msg)
                if msg.full and not self.ready.is_set():
                    self.ready.set()
                    log.info(
                        "gateway_ready",
                        endpoint=self.endpoint,
                        namespace_uri=self.namespace_uri,
                        controller=hello.controller,
                        tags=len(hello.tags),
                        startup_s=round(time.monotonic() - self._started, 3),
                    )
            elif isinstance(msg, WriteResult | CallResult):
                link.resolve(msg)
            else:
                log.warning("engine_message_unknown", type=type(msg).__name__)

    # address space and values

    def _historises(self, tag: TagInfo) -> bool:
        return self.history is not None and historised(tag.path)

    def _known(self, space: AddressSpace) -> None:
        # The write path knows the tags before any client can see them: with no engine link yet, a
        # write is BadNoCommunication, never a direct write to the node.
        self._space = space
        rules: dict[ua.NodeId, ValueType | None] = {
            n.nodeid: n.kind.type if n.info.writable else None for n in space.by_id.values()
        }
        rules.update((n.nodeid, None) for n in space.own.values())  # read-only: BadNotWritable, audited
        # check_hello let only known roles through; check_role says so to the type checker.
        by_id = space.by_id.values()
        self.rights.writes = {n.nodeid: check_role(n.info.role) for n in by_id if n.info.writable}
        self.rights.calls = {nodeid: check_role(m.role) for nodeid, m in space.methods.items()}
        self._writes.rules = rules
        # Filled in place: the history manager holds this very dict.
        for node in space.by_id.values():
            if self._historises(node.info):
                self._historised[node.nodeid] = Historised(node.info.path, node.kind)
                self._history_paths[node.info.id] = node.info.path

    async def _apply_scan(self, msg: Scan) -> None:
        if self._space is None:
            return
        ts = datetime.fromtimestamp(msg.time, UTC)
        now = datetime.now(UTC)
        by_id = self._space.by_id
        write = self._server.write_attribute_value
        unknown = 0
        paths = self._history_paths
        samples: list[tuple[str, Any, int]] = []
        for tag_id, value, code in msg.values:
            node = by_id.get(tag_id)
            if node is None:
                unknown += 1
                continue
            node.value = value
            node.status = code
            node.source_ts = ts
            await write(node.nodeid, node.data_value(now))
            path = paths.get(tag_id)
            if path is not None:
                samples.append((path, value, code))
        if unknown:
            log.warning("engine_scan_unknown_tags", scan=msg.scan, count=unknown)
        if self.history is not None:
            self.history.record(round(msg.time * 1e6), samples)
            await self._show_history()

    async def _show_history(self) -> None:
        """The Diagnostics/HISTORY_* tags, written when what they show changed."""
        space = self._space
        if space is None:
            return
        rec = self.history
        if rec is None:
            reason = "no data directory" if self.options.data_dir is None else "disabled in the configuration"
            shown = (OFF, f"off: {reason}", 0)
        else:
            shown = (rec.health.code, rec.health.message, rec.lost)
        if shown == self._history_shown:
            return
        self._history_shown = shown
        now = datetime.now(UTC)
        for tag, value in zip(HISTORY_TAGS, shown, strict=True):
            node = space.own[tag.path]
            node.value, node.status, node.source_ts = value, status.GOOD, now
            await self._server.write_attribute_value(node.nodeid, node.data_value(now))

    async def _mark_no_communication(self) -> None:
        """Every tag BadNoCommunication, stamped with its last scan time; the last value is kept here."""
        if self._space is None:
            return
        now = datetime.now(UTC)
        for node in self._space.by_id.values():
            node.status = status.BAD_NO_COMMUNICATION
            node.warned = False
            await self._server.write_attribute_value(node.nodeid, node.data_value(now))
        if self.history is not None:
            # A trend shows the gap from here, not the last value held until the next gateway's scan.
            lost = [(path, None, status.BAD_NO_COMMUNICATION) for path in self._history_paths.values()]
            self.history.record(round(now.timestamp() * 1e6), lost)

    # writes

    async def _decide_writes(self, items: list[WriteItem], user: User | None) -> None:
        """Our tags' items: role checked per item, the rest in ONE engine request; one audit record each."""
        space = self._space
        role = self.rights.role_of(user)
        self.rights.refuse(items, user)
        if space is None:
            for item in items:
                item.status = status.BAD_NO_COMMUNICATION if item.status == status.GOOD else item.status
            return
        who = self.rights.who(user)
        forward = [it for it in items if it.status == status.GOOD]
        codes = await self._forward_writes(
            who["user"], role, [(space.by_nodeid[it.nodeid].info.id, it.value) for it in forward]
        )
        for item, code in zip(forward, codes, strict=True):
            item.status = code
        own = {n.nodeid: n for n in space.own.values()}
        for item in items:
            node = space.by_nodeid.get(item.nodeid) or own[item.nodeid]
            self.audit.record(
                "operator_write", **who, path=node.info.path, old=node.value, new=item.value,
                status=_name(item.status),
            )  # fmt: skip

    def _audit_foreign(
        self, items: Sequence[ua.WriteValue], results: Sequence[ua.StatusCode], user: User | None
    ) -> None:
        if user is None or user.role == UserRole.Admin:  # asyncua's own session: not an operator
            return
        who = self.rights.who(user)
        for wv, st in zip(items, results, strict=True):
            self.audit.record(
                "operator_write", **who, node=wv.NodeId.to_string(),
                attribute=_attribute(wv.AttributeId), new=plain(wv.Value), status=st.name,
            )  # fmt: skip

    async def _forward_writes(self, user: str, role: Role | None, items: list[tuple[int, Any]]) -> list[int]:
        """One Write to the engine; one status per item."""
        if not items or role is None:
            return [status.BAD_USER_ACCESS_DENIED] * len(items)
        link = self._link
        if link is None:
            return [status.BAD_NO_COMMUNICATION] * len(items)
        try:
            reply = await link.write(user, role, items, self.request_timeout_s)
        except TimeoutError:
            return [status.BAD_TIMEOUT] * len(items)
        if reply is None:
            return [status.BAD_NO_COMMUNICATION] * len(items)
        if len(reply.status) != len(items):
            log.error("engine_write_result_invalid", rid=reply.rid, status=reply.status, items=len(items))
            return [status.BAD_UNEXPECTED_ERROR] * len(items)
        return list(reply.status)

    # methods

    def _method_handler(self, path: str) -> Callable[..., Any]:
        async def handler(parent: ua.NodeId, *args: Any) -> ua.StatusCode | None:
            # async on purpose: sync handlers run in asyncua's thread pool (OPCUA_NOTES §5)
            user = self._call_user.get()
            role = self.rights.role_of(user)
            method = self._method_nodeid(path)
            who = self.rights.who(user)
            if args:
                code = status.BAD_TOO_MANY_ARGUMENTS
            elif role is None or method is None or not self.rights.may_call(user, method):
                code = status.BAD_USER_ACCESS_DENIED
            else:
                code = await self._call_engine(path, who["user"], role)
            self.audit.record("operator_call", **who, path=path, status=_name(code))
            return None if code == status.GOOD else ua.StatusCode(ua.UInt32(code))

        return handler

    def _method_nodeid(self, path: str) -> ua.NodeId | None:
        space = self._space
        if space is None:
            return None
        return next((nid for nid, m in space.methods.items() if m.path == path), None)

    async def _call_engine(self, path: str, user: str, role: Role) -> int:
        link = self._link
        if link is None:
            return status.BAD_NO_COMMUNICATION
        try:
            reply = await link.call(user, role, path, self.request_timeout_s)
        except TimeoutError:
            return status.BAD_TIMEOUT
        return status.BAD_NO_COMMUNICATION if reply is None else reply.status
