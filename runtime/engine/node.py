"""One controller node, composed: plant link, block graph, tag table, gateway link, gateway, scans.

::

    ┌──────────────────────── engine process ─────────────────────────┐
    │ OpcUaPlantIO ◄─► ScanEngine ─► GatewayLink ◄──► gateway process │
    │  (plant_io)      (scan: Executor + LoopViews)  (link: TagTable) │
    │                  ScanStats, LinkState ─► Diagnostics tags        │
    │ GatewaySupervisor: runs the gateway process, restarts it         │
    └─────────────────────────────────────────────────────────────────┘

Everything is built in :func:`serve` under one ``AsyncExitStack``, parts first, then what uses
them: the figures and the link state exist before the tag table that reads them, the table before
the link that serves it, the link before the engine that publishes through it.
"""

from __future__ import annotations

import asyncio
import dataclasses
import os
import socket
import sqlite3
import time
from collections.abc import Callable, Mapping
from contextlib import AbstractAsyncContextManager, AsyncExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import structlog

from configs.live import ControllerConfig
from edge.errors import ConfigError
from edge.logs import digest
from edge.memory import long_lived
from edge.security.pki import Pki
from runtime.engine.diagnostics import diagnostics
from runtime.engine.link import GatewayLink, LinkState, Retention
from runtime.engine.opcua_plant import OpcUaPlantIO, PlantClientIdentity
from runtime.engine.retain import (
    Opened,
    RetainStore,
    StoreInUseError,
    move_aside,
    read_store,
    retain_path,
    write_rows,
)
from runtime.engine.rt import apply_scan_priority
from runtime.engine.scan import Publisher, ScanEngine
from runtime.engine.stats import ScanStats
from runtime.engine.supervisor import supervised_gateway
from runtime.graph.executor import Executor
from runtime.graph.spec import compile_graph
from runtime.link.messages import Hello
from runtime.loop.qp import daqp_solver
from runtime.loop.retained import RetainMap, StateWatch, out_fallback, restore
from runtime.loop.tags import TagTable
from runtime.loop.template import LoopRefs, LoopView, build_loop, merge

log = structlog.get_logger()


@dataclass(frozen=True)
class ControllerGraph:
    """Every loop of a controller in one executor, with each loop's resolved names."""

    executor: Executor
    refs: tuple[LoopRefs, ...]

    def views(self) -> list[LoopView]:
        return [LoopView(self.executor, r) for r in self.refs]


def build_graph(
    cfg: ControllerConfig,
    base_dir: Path,
    mv0: Mapping[str, float],
    retained: Mapping[str, Mapping[str, Any]] | None = None,
) -> ControllerGraph:
    """The controller's graph, each loop starting from the plant's MV if it could be read, else
    from its retained manual OUT if it has one."""
    loops = []
    for lp in cfg.loops:
        params = lp.to_params(cfg.scan_period_s, base_dir)
        out0 = mv0.get(lp.tag)
        if out0 is None and retained is not None:
            out0 = out_fallback(retained.get(lp.tag, {}))
        if out0 is not None:
            params = dataclasses.replace(params, out_init=out0)
        loops.append(build_loop(lp.tag, params, daqp_solver, output_path=True))
    ex = Executor(compile_graph(merge([lg.spec for lg in loops])))
    return ControllerGraph(ex, tuple(lg.refs for lg in loops))


PLANT_CLIENT_PKI = "plant-client-pki"
"""The engine's client PKI folder in the node's data directory: its certificate, the plants it trusts."""


def plant_client_identity(cfg: ControllerConfig, data_dir: Path) -> PlantClientIdentity | None:
    """Who the engine is to its plant: the client PKI in ``data_dir``, ``urn:softdcs:<controller>:engine``
    and the user's password (read now, once); None for ``plant.security.policy: none``.

    Raises :class:`ConfigError` naming the password file if it may not be used (see
    :meth:`configs.live.PlantClientSecurity.password`).
    """
    sec = cfg.plant.security
    if sec.policy == "none":
        return None
    return PlantClientIdentity(
        pki=Pki(data_dir / PLANT_CLIENT_PKI),
        app_uri=f"urn:softdcs:{cfg.controller}:engine",
        hostnames=(socket.gethostname(),),
        password=sec.password(data_dir),
    )


def _open_retained(path: Path, controller: str) -> Opened:
    """The retain file's sound rows; a file that cannot be used at all is moved aside (never fatal)."""
    try:
        found = read_store(path, controller)
    except StoreInUseError:
        raise ConfigError(
            f"{path}: held by another running engine; each node needs a data directory of its own"
        ) from None
    if found.unusable is not None:
        aside = _aside(path)
        log.error(
            "retain_unusable", path=str(path), reason=found.unusable, moved_to=aside, action="config values"
        )
        return Opened(problems=[found.unusable])
    return found


def _aside(path: Path) -> str | None:
    try:
        return str(move_aside(path))
    except OSError as e:
        log.error("retain_move_aside_failed", path=str(path), error=str(e))
        return None


def _restore(table: TagTable, graph: ControllerGraph, found: Opened, path: Path, controller: str) -> None:
    """Put the retained state back; a file that did not fully match is kept aside, its good rows rewritten."""
    done, problems = restore(table, graph.executor, graph.refs, found.values)
    problems = found.problems + problems
    log.info(
        "retain_restored", path=str(path), first_start=found.first_start, restored=len(done),
        items=done if len(done) <= MAX_LOGGED else done[:MAX_LOGGED],
    )  # fmt: skip
    if not problems or not path.exists():
        return
    aside = _aside(path)
    kept: dict[str, dict[str, Any]] = {loop: {} for loop in found.values}
    for item in done:
        loop, name = item.split("/", 1)
        kept[loop][name] = found.values[loop][name]
    try:
        write_rows(path, controller, {loop: named for loop, named in kept.items() if named})
    except (OSError, sqlite3.Error) as e:
        log.error("retain_rewrite_failed", path=str(path), error=str(e))
    log.warning("retain_mismatch", path=str(path), problems=problems, moved_to=aside, kept=len(done))


def _retaining(publish: Publisher, store: RetainStore, graph: ControllerGraph) -> Publisher:
    """``publish``, then the working setpoints and weights that moved in the scan are offered to
    the store (committed by its thread when it is free, never waited for here)."""
    watch = StateWatch(graph.executor, graph.refs)
    watch.prime()

    def publish_and_retain(scan: int, t_unix: float) -> None:
        publish(scan, t_unix)
        if rows := watch.changed():
            store.offer(rows)

    return publish_and_retain


MAX_LOGGED = 100
"""Restored items named in the start-up event (the count is always there)."""

GatewayRunner = Callable[[ControllerConfig, GatewayLink, Path], "AbstractAsyncContextManager[Any]"]
"""Starts the OPC UA gateway on a link it attaches (:meth:`GatewayLink.attach`) for as long as it runs."""


async def serve(
    cfg: ControllerConfig,
    base_dir: Path,
    stop: asyncio.Event,
    gateway: GatewayRunner = supervised_gateway,
    data_dir: str | None = None,
) -> None:
    """Run one controller node until ``stop``.

    ``gateway`` starts the OPC UA gateway on the engine's link; the benchmark passes one that runs it
    inside this event loop, the configuration ARCHITECTURE.md §1 measured and rejected.
    """
    t0 = time.monotonic()
    data = cfg.data_path(base_dir, data_dir)
    log.info(
        "startup",
        data_dir=str(data),
        controller=cfg.controller,
        config_digest=digest(cfg),
        loops=[lp.tag for lp in cfg.loops],
        scan_period_s=cfg.scan_period_s,
        time_scale=cfg.time_scale,
        pid=os.getpid(),
    )
    identity = plant_client_identity(cfg, data)
    async with AsyncExitStack() as stack:
        io = await stack.enter_async_context(
            OpcUaPlantIO(cfg.plant, cfg.loops, cfg.plant_timeout_s, identity=identity)
        )
        mv0: dict[str, float] = {}
        if await io.wait_connected(1.0):
            mv0 = await io.read_mv()
        # What is built from here lives as long as the engine: built with the collector paused,
        # then frozen out of its full passes (edge/memory.py) — collections stay short.
        with long_lived():
            path = retain_path(data)
            found = _open_retained(path, cfg.controller) if cfg.retain else Opened(first_start=True)
            graph = build_graph(cfg, base_dir, mv0, found.values)
            stats, link_state = ScanStats(), LinkState()
            store = RetainStore(path, cfg.controller)
            table = TagTable(
                graph.executor,
                list(zip(cfg.loops, graph.refs, strict=True)),
                diagnostics(stats, io, link_state, cfg, store.health if cfg.retain else None),
            )
            retention: Retention | None = None
            if cfg.retain:
                _restore(table, graph, found, path, cfg.controller)
                await stack.enter_async_context(store)
                retention = Retention(store, RetainMap(graph.refs).rows)
            else:
                log.warning("retain_off", reason="retain: false in the configuration", path=str(path))
            hello = Hello(
                cfg.controller,
                table.infos,
                tuple(m.info for m in table.methods),
                cfg.scan_period_s,
                os.getpid(),
            )
            link = await stack.enter_async_context(
                GatewayLink(table, graph.executor, hello, link_state, retention)
            )
            publish = link.publish if retention is None else _retaining(link.publish, store, graph)
            engine = ScanEngine(cfg, graph.executor, graph.views(), io, stats=stats, publish=publish)
            if cfg.gateway.enable:
                await stack.enter_async_context(gateway(cfg, link, data))
            # After the gateway is spawned, and reset on fork: only the scan runs at real-time priority.
            sched = apply_scan_priority(cfg.scan_priority)
            (log.warning if sched.error else log.info)(
                "scan_priority", policy=sched.policy, priority=sched.priority, error=sched.error or None
            )
        log.info(
            "engine_ready",
            startup_s=round(time.monotonic() - t0, 3),
            plant_link=io.link_up,
            mv_readback=mv0,
            scan_policy=sched.policy,
        )
        await engine.run(stop)
    log.info("engine_stopped", scans=engine.stats.scans, overruns=engine.stats.overruns)
