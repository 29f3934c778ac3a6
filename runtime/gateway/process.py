"""``python -m runtime.gateway --engine-fd N --endpoint opc.tcp://…``: the gateway process.

The engine starts it (:mod:`runtime.engine.supervisor`) with its end of a private link as the
inherited descriptor N, and restarts it when it exits. Exit status: 0 on SIGINT/SIGTERM,
1 if it cannot serve (e.g. its endpoint's port is taken), 3 when the engine's link closed.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import socket
from collections.abc import Sequence
from pathlib import Path

import structlog

from edge import logs
from edge.security.endpoints import DEFAULT_POLICIES
from edge.security.serving import Access
from runtime.gateway.history_recorder import HistorySettings
from runtime.gateway.served import share_monitored_values
from runtime.gateway.server import DEFAULT_NAMESPACE_URI, Gateway, GatewayOptions
from runtime.link.messages import ROLES

log = structlog.get_logger()

EXIT_FAILED = 1
EXIT_LINK_CLOSED = 3


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m runtime.gateway", description=__doc__.splitlines()[0])
    p.add_argument(
        "--engine-fd", required=True, type=int, help="inherited descriptor of the engine's private link"
    )
    p.add_argument(
        "--endpoint", required=True, help="OPC UA endpoint, e.g. opc.tcp://127.0.0.1:4840/softdcs/"
    )
    p.add_argument("--namespace-uri", default=DEFAULT_NAMESPACE_URI, help="namespace of the tag nodes")
    p.add_argument("--data-dir", type=Path, help="the node's files: pki/, users.json, audit/, history/")
    p.add_argument("--name", default="softdcs", help="the node's name (application URI, certificate)")
    p.add_argument("--insecure", action="store_true", help="a NoSecurity endpoint (development only)")
    p.add_argument(
        "--anonymous", choices=("none", *ROLES), default="none", help="the role of anonymous sessions"
    )
    p.add_argument("--policy", action="append", default=[], help="a SignAndEncrypt policy to offer (repeat)")
    p.add_argument("--hostname", action="append", default=[], help="a name for the certificate (repeat)")
    p.add_argument("--max-sessions", type=int, default=20)
    p.add_argument("--max-subscriptions", type=int, default=10, help="per session")
    p.add_argument("--no-history", action="store_true", help="keep no history (HistoryRead unsupported)")
    p.add_argument("--history-max-age-h", type=_positive, default=168.0, help="keep samples this long")
    p.add_argument("--history-max-mb", type=_positive, default=256.0, help="the history file's budget")
    return p


def _positive(text: str) -> float:
    value = float(text)
    if not 0.0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


async def _serve(args: argparse.Namespace) -> int:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        engine = socket.socket(fileno=args.engine_fd)
    except OSError as e:
        log.error("gateway_failed", endpoint=args.endpoint, error=f"engine link: {type(e).__name__}: {e}")
        return EXIT_FAILED
    try:
        access = Access(
            insecure=args.insecure,
            anonymous=None if args.anonymous == "none" else args.anonymous,
            policies=tuple(args.policy) or DEFAULT_POLICIES,
            hostnames=tuple(args.hostname),
            max_sessions=args.max_sessions,
            max_subscriptions=args.max_subscriptions,
        )
        history = (
            None
            if args.no_history
            else HistorySettings(
                max_age_s=args.history_max_age_h * 3600.0, max_bytes=int(args.history_max_mb * 2**20)
            )
        )
        options = GatewayOptions(access, data_dir=args.data_dir, name=args.name, history=history)
        async with Gateway(engine, args.endpoint, args.namespace_uri, options=options) as gateway:
            runner = asyncio.create_task(gateway.run())
            stopper = asyncio.create_task(stop.wait())
            await asyncio.wait({runner, stopper}, return_when=asyncio.FIRST_COMPLETED)
            link_closed = runner.done() and not stop.is_set()
            for task in (runner, stopper):
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
    except OSError as e:  # e.g. the endpoint's port is taken: the supervisor restarts us
        log.error("gateway_failed", endpoint=args.endpoint, error=f"{type(e).__name__}: {e}")
        return EXIT_FAILED
    reason = "engine link closed" if link_closed else "signal"
    log.info("gateway_stopped", endpoint=args.endpoint, reason=reason)
    return EXIT_LINK_CLOSED if link_closed else 0


def main(argv: Sequence[str] | None = None) -> int:
    """The gateway process; 0 on SIGINT/SIGTERM."""
    args = _parser().parse_args(argv)
    logs.configure()
    # A patch of asyncua's class, so the process's decision (as logging is), not the Gateway's:
    # a gateway run inside another process leaves that process's asyncua as it found it.
    share_monitored_values()
    return asyncio.run(_serve(args))
