"""The scan engine: the block graph of ``softdcs sim`` executed live, at a fixed period.

::

    every period, on absolute monotonic deadlines:
      settle last write ─► read PVs ─► Executor.scan ─► send MV write ─► publish tags ─► sleep

One batched read of every PV and one batched write of every MV per scan (:class:`PlantIO`); the
write is sent as the scan ends and answered while the engine sleeps, and it is awaited before the
next read, so the plant always sees write k before read k+1. Its statuses reach the loops at the
next scan as the output path's health (a Bad one puts the loop in IMAN, OUT held); a read while the
plant link is down does the same at once.

Missed cycles are skipped and counted, never caught up in a burst. After ``watchdog_overruns``
consecutive overruns every loop is put in MAN (OUT held): a defined safe state an operator leaves
deliberately.

The clock, the plant I/O and the publisher are injected (:mod:`runtime.engine.clock`,
:mod:`runtime.engine.plant_io`), so a test runs the engine against in-memory twins without sockets
or sleeping.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Sequence
from typing import Any, Protocol

import structlog

from blocks import modes, status
from blocks.weight_updater import REASONS, STATES
from configs.live import ControllerConfig
from runtime.engine.clock import Clock, MonotonicClock
from runtime.engine.plant_io import PlantIO
from runtime.engine.stats import STATS_EVERY, ScanStats
from runtime.graph.executor import Executor
from runtime.loop.template import LoopView

log = structlog.get_logger()

FIRST_SCAN_LOGGED = 100
"""Loops whose first output the ``first_scan`` event shows."""


class Publisher(Protocol):
    """Takes the values of a scan that just ran (the gateway link sends them on)."""

    def __call__(self, scan: int, t_unix: float) -> None: ...


def _no_publisher(scan: int, t_unix: float) -> None:
    return None


class ScanEngine:
    """Runs the executor at a fixed period against a plant and hands each scan to a publisher."""

    def __init__(
        self,
        cfg: ControllerConfig,
        executor: Executor,
        loops: Sequence[LoopView],
        io: PlantIO,
        *,
        stats: ScanStats | None = None,
        publish: Publisher = _no_publisher,
        clock: Clock | None = None,
    ) -> None:
        self.cfg = cfg
        self.executor = executor
        self.loops = tuple(loops)
        self.io = io
        self.stats = stats if stats is not None else ScanStats()
        self.publish = publish
        self.clock: Clock = clock or MonotonicClock()
        waiting = (math.nan, status.BAD_WAITING_FOR_INITIAL_DATA)
        self._path = {v.refs.mv_path_channel: waiting for v in self.loops}
        self._link_down = {
            v.refs.mv_path_channel: (math.nan, status.BAD_NO_COMMUNICATION) for v in self.loops
        }
        self._last: list[tuple[Any, tuple[Any, ...], tuple[Any, ...]] | None] = [None] * len(self.loops)
        self._write: asyncio.Task[dict[str, int]] | None = None

    async def run(self, stop: asyncio.Event, max_scans: int | None = None) -> None:
        """Scan until ``stop`` is set (or ``max_scans`` scans)."""
        period = self.cfg.wall_period_s
        clock, stats = self.clock, self.stats
        deadline = clock.now()
        while not stop.is_set() and (max_scans is None or stats.scans < max_scans):
            start = clock.now()
            stats.lateness.append(max(0.0, start - deadline))
            stats.last_scan_unix = time.time()
            await self._scan(start)
            deadline = self._next_deadline(deadline, period, start)
            await clock.sleep_until(deadline)
        await self._settle_write()

    async def _scan(self, start: float) -> None:
        clock, stats = self.clock, self.stats
        # The previous scan's MV write has normally been answered during the sleep; waiting for it
        # here (bounded by its own timeout) keeps write-then-read order for any plant.
        await self._settle_write()
        reads = await self.io.read()
        reads.update(self._path if self.io.link_up else self._link_down)
        t_io = clock.now() - start
        writes = self.executor.scan(reads)
        t_sent = clock.now()
        self._write = asyncio.create_task(self._timed_write(writes), name="plant-write")
        stats.io_time.append(t_io + (clock.now() - t_sent))
        stats.scans += 1
        if stats.scans == 1:
            # What the plant got first: after a restart, its distance from the MV read back at
            # start is the bump (none, within one rate step).
            out = {v.refs.tag: v.signal("out") for v in self.loops[:FIRST_SCAN_LOGGED]}
            log.info("first_scan", lateness_ms=round(stats.lateness[-1] * 1e3, 3), out=out)
        elif stats.scans % STATS_EVERY == 0:
            stats.log_recent()
        self._log_changes()
        self.publish(stats.scans, stats.last_scan_unix)
        stats.exec_time.append(clock.now() - start)

    def _next_deadline(self, deadline: float, period: float, start: float) -> float:
        """The next deadline on the grid; missed cycles are skipped and counted."""
        stats = self.stats
        deadline += period
        now = self.clock.now()
        if now <= deadline:
            stats.consecutive_overruns = 0
            return deadline
        missed = math.floor((now - deadline) / period) + 1
        stats.overruns += missed
        stats.consecutive_overruns += 1
        log.warning("overrun", scan=stats.scans, missed=missed, exec_ms=round((now - start) * 1e3, 3))
        if stats.consecutive_overruns == self.cfg.watchdog_overruns:
            self._trip_watchdog()
        return deadline + missed * period

    async def _timed_write(self, writes: dict[str, float]) -> dict[str, int]:
        t0 = self.clock.now()
        try:
            return await self.io.write(writes)
        finally:
            self.stats.write_time.append(self.clock.now() - t0)

    async def _settle_write(self) -> None:
        """Take the statuses of the MV write in flight (if any) into the loops' output path."""
        task, self._write = self._write, None
        if task is not None:
            for ch, code in (await task).items():
                self._path[ch + "_path"] = (math.nan, code)

    def _trip_watchdog(self) -> None:
        self.stats.watchdog_trips += 1
        log.error(
            "watchdog_tripped", consecutive_overruns=self.stats.consecutive_overruns, action="MAN, OUT held"
        )
        for view in self.loops:
            for cmd in view.refs.set("mode_target", modes.MAN):
                self.executor.submit(cmd)

    def _log_changes(self) -> None:
        """``mode_change``, ``weight_update``, ``adapt_declined`` and ``model_identified`` events,
        one per loop and change."""
        for i, view in enumerate(self.loops):
            mode = view.signal("mode_actual")
            weights = (view.signal("a"), view.signal("b"), view.signal("n"))
            # What the gate decided and what it identified change only at a transient's update points.
            tau = view.signal("model_tau_s")
            gate = (view.signal("declined_count"), tau if math.isfinite(tau) else None)  # NaN: none yet
            last = self._last[i]
            tag = view.refs.tag
            if last is None or last[0] != mode:
                before = modes.name(int(last[0])) if last is not None else None
                log.info("mode_change", loop=tag, actual=modes.name(int(mode)), before=before)
            if last is not None and last[1] != weights:
                state = STATES.get(int(view.signal("adapt_state")), "?")
                log.info(
                    "weight_update", loop=tag, a=weights[0], b=weights[1], n=weights[2], adapt_state=state
                )
            if last is not None and last[2] != gate:
                self._log_gate(view, last[2], gate)
            self._last[i] = (mode, weights, gate)

    @staticmethod
    def _log_gate(view: LoopView, before: tuple[Any, ...], now: tuple[Any, ...]) -> None:
        tag = view.refs.tag
        if now[0] != before[0]:
            log.warning(
                "adapt_declined",
                loop=tag,
                reason=REASONS.get(int(view.signal("reason")), "?"),
                declined_count=int(now[0]),
                forecast_ratio=float(view.signal("forecast_ratio")),
                a=float(view.signal("a")),
                n=int(view.signal("n")),
            )
        if now[1] is not None and now[1] != before[1]:
            log.info(
                "model_identified",
                loop=tag,
                k=float(view.signal("model_k")),
                tau_s=float(now[1]),
                theta_s=float(view.signal("model_theta_s")),
                nrmse=float(view.signal("model_nrmse")),
            )
