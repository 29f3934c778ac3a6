"""Operator load on a gateway: ``python -m bench.load --url URL --seconds S --max-reads N``.

Two OPC UA sessions, as two HMIs would open them:

1. the *subscriber* browses every variable under ``Objects/<controller>`` (HasComponent references,
   so the static EURange / EngineeringUnits properties are left out) and subscribes to all of them,
   100 ms publishing interval, 100 ms sampling, queue size 1; it counts the notifications delivered;
2. the *reader* reads the same variables back to back with batched Read requests
   (``read_attributes`` on ``--batch`` nodes each), until ``--max-reads`` requests or ``--seconds``.

Both log in as :mod:`bench.session` options say: NoSecurity and anonymous by default, or
SignAndEncrypt with a provisioned client identity and a user (``--client-pki DIR --user NAME
--password-file FILE``). Both stop at ``--seconds`` or on SIGTERM/SIGINT, whichever comes first.
stdout carries two JSON lines:
``load_started`` (wall time, item count, once both sessions are busy) and ``load_done`` (counts and
rates). Loopback only; every loop is bounded in count and time.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from asyncua import Client, Node, ua
from asyncua.observer import Observer

from bench import session
from bench.session import Login
from configs.live import CONTROLLER_NAMESPACE

PUBLISH_MS = 100.0
BATCH = 500
MAX_OBJECTS = 10_000  # browse bound: objects visited
QUEUE_MAX = 200_000  # subscriber's client-side event queue (DROP_OLDEST beyond)
CONNECT_TIMEOUT_S = 10.0
SETUP_S = CONNECT_TIMEOUT_S * 3
"""The default bound on set-up (connect, browse, subscribe); ``--setup-s`` for a large node."""
WATCHDOG_S = 1.0
"""How long a session waits for the server's answer to its is-alive probe before it takes the
server for lost (asyncua's default); ``--watchdog-s`` for a large node, whose publish responses
this one process takes longer than that to decode."""


class _Counter(Observer):
    """Counts notifications as the client's publish loop receives them (before any client queue)."""

    def __init__(self) -> None:
        self.notifications = 0
        self.publishes = 0

    def on_notification(self, subscription_id: int | None, event_count: int) -> None:
        self.notifications += event_count
        self.publishes += 1


async def browse_variables(client: Client, controller: str) -> list[Node]:
    """Every Variable under Objects/<controller>, found by browsing (HasComponent, forward), one
    level of objects at a time in Browse requests of :data:`BATCH` nodes (a node of 2000 loops has
    over 4000 objects: one request each would be the load's set-up)."""
    ns = await client.get_namespace_index(CONTROLLER_NAMESPACE)
    level = [ua.NodeId(ua.String(controller), ua.Int16(ns))]
    found: list[Node] = []
    visited = 0
    while level and visited < MAX_OBJECTS:
        level = level[: MAX_OBJECTS - visited]
        visited += len(level)
        below: list[ua.NodeId] = []
        for i in range(0, len(level), BATCH):
            for result in await client.uaclient.browse(_browse(level[i : i + BATCH])):
                result.StatusCode.check()
                for ref in result.References:
                    if not ref.IsForward:
                        continue
                    if ref.NodeClass == ua.NodeClass.Variable:
                        found.append(client.get_node(ref.NodeId))
                    elif ref.NodeClass == ua.NodeClass.Object:
                        below.append(ref.NodeId)
        level = below
    return found


def _browse(nodes: list[ua.NodeId]) -> ua.BrowseParameters:
    """HasComponent and its subtypes, forward, every node class, all result fields, no limit."""
    params = ua.BrowseParameters()
    params.View = ua.ViewDescription()
    params.RequestedMaxReferencesPerNode = 0
    for nodeid in nodes:
        desc = ua.BrowseDescription()
        desc.NodeId = nodeid
        desc.BrowseDirection = ua.BrowseDirection.Forward
        desc.ReferenceTypeId = ua.NodeId(ua.Int32(ua.ObjectIds.HasComponent))
        desc.IncludeSubtypes = True
        desc.NodeClassMask = 0
        desc.ResultMask = ua.BrowseResultMask.All
        params.NodesToBrowse.append(desc)
    return params


async def subscriber(
    url: str,
    login: Login,
    controller: str,
    stop: asyncio.Event,
    ready: asyncio.Future[int],
    watchdog_s: float = WATCHDOG_S,
) -> dict[str, Any]:
    client = await login.client(url, CONNECT_TIMEOUT_S, watchdog_s)
    counter = _Counter()
    client.uaclient.observer = counter
    await asyncio.wait_for(client.connect(), CONNECT_TIMEOUT_S)
    handled = 0
    try:
        nodes = await browse_variables(client, controller)
        sub = await client.create_subscription(PUBLISH_MS, None, queue_maxsize=QUEUE_MAX)
        async with sub:
            results = []
            for i in range(0, len(nodes), BATCH):
                results += await sub.subscribe_data_change(
                    nodes[i : i + BATCH], queuesize=1, sampling_interval=ua.Double(PUBLISH_MS)
                )
            bad = sum(1 for r in results if isinstance(r, ua.StatusCode))
            if not ready.done():
                ready.set_result(len(nodes))
            t0, n0 = time.monotonic(), counter.notifications

            async def consume() -> None:
                nonlocal handled
                async for _ in sub:
                    handled += 1

            consumer = asyncio.create_task(consume())
            await stop.wait()
            consumer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await consumer
            seconds = time.monotonic() - t0
        return {
            "items": len(nodes),
            "items_failed": bad,
            "notifications": counter.notifications,  # since subscribing (handled counts the same)
            "notifications_handled": handled,
            "publishes": counter.publishes,
            "notifications_per_s": round((counter.notifications - n0) / seconds, 1),
            "subscribe_seconds": round(seconds, 3),
        }
    finally:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(client.disconnect(), 2.0)


async def reader(
    url: str,
    login: Login,
    controller: str,
    stop: asyncio.Event,
    ready: asyncio.Future[int],
    max_reads: int,
    watchdog_s: float = WATCHDOG_S,
) -> dict[str, Any]:
    client = await login.client(url, CONNECT_TIMEOUT_S, watchdog_s)
    await asyncio.wait_for(client.connect(), CONNECT_TIMEOUT_S)
    try:
        nodes = [n.nodeid for n in await browse_variables(client, controller)]
        batches = [nodes[i : i + BATCH] for i in range(0, len(nodes), BATCH)]
        await ready  # start with the subscriber, so the two loads overlap
        requests = values = bad = 0
        lat: list[float] = []
        t0 = time.monotonic()
        while not stop.is_set() and requests < max_reads:
            batch = batches[requests % len(batches)]
            t = time.perf_counter()
            dvs = await client.uaclient.read_attributes(batch, ua.AttributeIds.Value)
            lat.append(time.perf_counter() - t)
            requests += 1
            values += len(dvs)
            bad += sum(1 for dv in dvs if dv.StatusCode is not None and not dv.StatusCode.is_good())
        seconds = time.monotonic() - t0
        a = np.asarray(lat) * 1e3 if lat else np.zeros(1)
        return {
            "read_requests": requests,
            "values_read": values,
            "values_not_good": bad,
            "batch": BATCH,
            "reads_per_s": round(requests / seconds, 1),
            "values_per_s": round(values / seconds, 1),
            "read_p50_ms": round(float(np.percentile(a, 50)), 3),
            "read_p99_ms": round(float(np.percentile(a, 99)), 3),
            "read_seconds": round(seconds, 3),
            "hit_max_reads": requests >= max_reads,
        }
    finally:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(client.disconnect(), 2.0)


def _emit(event: str, **fields: Any) -> None:
    sys.stdout.write(json.dumps({"event": event, **fields}) + "\n")
    sys.stdout.flush()


async def main_async(
    url: str,
    login: Login,
    controller: str,
    seconds: float,
    max_reads: int,
    setup_s: float = SETUP_S,
    watchdog_s: float = WATCHDOG_S,
) -> int:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    ready: asyncio.Future[int] = loop.create_future()
    t_start = time.monotonic()
    sub_task = asyncio.create_task(subscriber(url, login, controller, stop, ready, watchdog_s))
    read_task = asyncio.create_task(reader(url, login, controller, stop, ready, max_reads, watchdog_s))
    # Set-up (connect, browse, subscribe) is bounded too, and a failing session ends it early.
    stopper = asyncio.create_task(stop.wait())
    watched: set[asyncio.Future[Any]] = {ready, sub_task, read_task, stopper}
    await asyncio.wait(
        watched,
        timeout=setup_s,
        return_when=asyncio.FIRST_COMPLETED,
    )
    stopper.cancel()
    if not ready.done() or sub_task.done() or read_task.done():
        stop.set()
        for task in (sub_task, read_task):
            task.cancel()
        errors = await asyncio.gather(sub_task, read_task, return_exceptions=True)
        _emit("load_failed", error=[repr(e) for e in errors if isinstance(e, BaseException)] or "timeout")
        return 1
    items = ready.result()
    _emit(
        "load_started", time=time.time(), items=items, seconds=seconds, max_reads=max_reads,
        setup_s=round(time.monotonic() - t_start, 3),
    )  # fmt: skip
    remaining = seconds - (time.monotonic() - t_start)
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(stop.wait(), max(0.0, remaining))
    stop.set()
    results: tuple[dict[str, Any] | BaseException, ...] = await asyncio.gather(
        sub_task, read_task, return_exceptions=True
    )
    failed = [repr(r) for r in results if isinstance(r, BaseException)]
    if failed:
        _emit("load_failed", time=time.time(), error=failed)
        return 1
    done: dict[str, Any] = {}
    for r in results:
        if not isinstance(r, BaseException):
            done.update(r)
    _emit("load_done", time=time.time(), **done)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.load", description=__doc__.splitlines()[0])
    p.add_argument("--url", required=True, help="gateway endpoint, opc.tcp://127.0.0.1:PORT/softdcs/")
    p.add_argument("--controller", default="CTRL1")
    p.add_argument("--seconds", type=float, required=True, help="upper bound on the load's duration")
    p.add_argument("--max-reads", type=int, required=True, help="upper bound on Read requests")
    p.add_argument("--setup-s", type=float, default=SETUP_S, help="upper bound on connect, browse, subscribe")
    p.add_argument("--watchdog-s", type=float, default=WATCHDOG_S, help="the sessions' is-alive probe period")
    session.add_arguments(p)
    a = p.parse_args(argv)
    if not a.url.startswith("opc.tcp://127.0.0.1:"):
        p.error("loopback endpoints only (opc.tcp://127.0.0.1:PORT/...)")
    return asyncio.run(
        main_async(a.url, session.from_args(a), a.controller, a.seconds, a.max_reads, a.setup_s, a.watchdog_s)
    )


if __name__ == "__main__":
    sys.exit(main())
