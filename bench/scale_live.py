"""Issue 10's scale of the live engine: 2000 AWO-DMC loops in one engine at a 1 s scan, under the
operator load of the live bench, against 500 loops in the same run.

For each size N (500 first, the baseline; then 2000) the configs come from
:func:`bench.live_run.write_configs` (N copies of sim_a's loop, FIC001…, ≈45 tags a loop), at
``scan_period_s`` 1 in real time (``time_scale`` 1), wired in array mode to an N-unit plant
simulator (``Plant.PV_ARRAY`` read and ``Plant.MV_ARRAY`` written: one item each way per scan, the
plant link a large node would use). Each size gets its own plant process and its own controller
process (``softdcs run``, the gateway its supervised child, NoSecurity with anonymous engineers as in
:mod:`bench.live`), on free loopback ports, stopped by PID at the end.

- **Start-up**: spawn of the controller to its ``first_scan`` and to the gateway's
  ``gateway_ready`` (the first full scan served; Python start-up, config, graph, tag table, the
  gateway process and its address space all included), as :class:`bench.live_run.Controller`
  defines them.
- **Load**: ``python -m bench.load`` as in :mod:`bench.live`: one session browses and subscribes to
  every variable under ``Objects/CTRL1`` (100 ms publishing, queue size 1), another reads them all
  back to back in batched Reads. Set-up is bounded by :data:`LOAD_SETUP_S`, the load's own run by
  ``--seconds`` and ``--max-reads``.
- **Measurement**: the engine's own ``scan_stats`` windows (100 scans = 100 s each) that start at
  least :data:`LOAD_WARMUP_S` after the load is set up: :data:`WINDOWS` of them per size, aggregated
  as :mod:`bench.windows` does (p99 = the worst window's). CPU of the engine, the gateway, the plant
  and the load over those windows from ``/proc/<pid>/stat`` (% of one core); the engine's and the
  gateway's resident memory (``VmRSS``) at the end of them. Per 1000 loops: the figure divided by
  N/1000, and the marginal cost between the two sizes ((F₂₀₀₀ − F₅₀₀) / 1.5), which leaves out what
  a process costs with no loop at all.

Bounded: every wait has a timeout (plant and controller ready :data:`READY_TIMEOUT_S`, load set-up,
the windows); the whole bench takes about 12–15 minutes, most of it the 100-scan windows at 1 s and the
load's set-up of ~90k monitored items.

**Real-time** (``python -m bench.scale_live --real-time``). Then 2000 loops once more with the
engine at SCHED_FIFO :data:`SCAN_PRIORITY` (``--scan-priority``, as docker-compose.yml deploys it;
the gateway it spawns, the plant and the load stay time-shared), one window: on two cores shared
by four busy processes the time-shared scan waits for its turn, and this run shows how much of the
lateness and execution is that.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bench.live_run import EXE, STOP_TIMEOUT_S, Controller, controller, start_plant, stopping, write_configs
from bench.timing import AtLeastGoal, CountGoal, Goal, Section
from bench.windows import CpuMeter, Figures, aggregate, events, wait_windows, warnings_in
from runtime.cli.procs import spawn
from runtime.engine.stats import STATS_EVERY

BASELINE = 500
LOOPS = 2000
SCAN_PERIOD_S = 1.0
TIME_SCALE = 1.0  # real time
WINDOW_S = STATS_EVERY * SCAN_PERIOD_S / TIME_SCALE  # one scan_stats window: 100 s
WINDOWS = {BASELINE: 1, LOOPS: 2}
"""scan_stats windows measured under load per size (the goal run gets two; the real-time run one)."""
SCAN_PRIORITY = 50  # SCHED_FIFO of the engine in the real-time run (as docker-compose.yml asks)

READY_TIMEOUT_S = 180.0  # plant_ready; first_scan and gateway_ready
LOAD_SETUP_S = 300.0  # the load's connect, browse and subscribe of ~90k items (~90 s measured)
LOAD_WARMUP_S = 10.0  # after the load is set up: discarded
LOAD_WATCHDOG_S = 10.0
"""The load's sessions' is-alive probe: asyncua's 1 s default takes the server for lost whenever the
load process itself, decoding publish responses of thousands of values, answers late."""
MAX_READS = 1_000_000  # the reader's bound on Read requests (time is the bound that binds)

GOAL_LATENESS_P99_MS = 5.0
GOAL_OVERRUNS = 0
GOAL_READY_S = 15.0
GOAL_TAGS = 60_000


@dataclasses.dataclass
class SizeRun:
    """One size, measured."""

    loops: int
    tags: int
    plant_ready_s: float
    first_scan_s: float
    gateway_ready_s: float
    engine_ready_s: float
    gateway_startup_s: float
    load: Figures
    cpu: dict[str, float]  # % of one core over the windows
    rss_mb: dict[str, float]
    hwm_mb: dict[str, float]
    traffic: dict[str, Any]
    warnings: dict[str, int]
    overrun_exec_ms: list[float]
    seconds: float
    policy: str = ""


def _status_mb(pid: int, key: str) -> float:
    """A ``/proc/<pid>/status`` memory line (``VmRSS``, ``VmHWM``) in MiB; NaN if unknown."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return float("nan")


def _first(c: Controller, event: str, key: str) -> float:
    rec = events(c.child, event)[:1]
    return float(rec[0].get(key, float("nan"))) if rec else float("nan")


def _measure(c: Controller, plant_pid: int, windows: int) -> tuple[Any, ...]:
    """The load on ``c``, and ``windows`` scan_stats windows under it (every wait bounded)."""
    gateway_pid = c.gateway_pid
    if gateway_pid is None:
        raise RuntimeError("the controller logged no gateway_started")
    load_s = LOAD_SETUP_S + LOAD_WARMUP_S + (windows + 2) * WINDOW_S
    with stopping([]) as children:
        load = spawn(
            "load",
            [EXE, "-m", "bench.load", "--url", c.url, "--seconds", str(load_s), "--max-reads", str(MAX_READS),
             "--setup-s", str(LOAD_SETUP_S), "--watchdog-s", str(LOAD_WATCHDOG_S)],
        )  # fmt: skip
        children.append(load)
        started = load.wait_for("load_started", LOAD_SETUP_S + 10.0)
        after = float(started["time"]) + LOAD_WARMUP_S
        time.sleep(max(0.0, after - time.time()))
        pids = {"engine": c.child.proc.pid, "gateway": gateway_pid, "plant": plant_pid, "load": load.proc.pid}
        meter = CpuMeter(pids)
        ws = wait_windows(c.child, c.t_first, after, windows, (windows + 1) * WINDOW_S + 30.0)
        cpu = meter.stop()
        rss = {k: _status_mb(pids[k], "VmRSS") for k in ("engine", "gateway")}
        hwm = {k: _status_mb(pids[k], "VmHWM") for k in ("engine", "gateway")}
        load.stop(STOP_TIMEOUT_S)  # SIGTERM: the load stops its sessions and prints its counts
        try:
            done = load.wait_for("load_done", 10.0)
        except RuntimeError as exc:
            failed = events(load, "load_failed")[-1:]
            raise RuntimeError(f"the load failed: {failed[0]['error'] if failed else exc}") from exc
    if float(done["time"]) < ws[-1].end:
        raise RuntimeError("the load ended before the measurement window did")
    warnings, overrun_ms = warnings_in(c.child, ws)
    return aggregate(ws, c.windows()), cpu, rss, hwm, done, warnings, overrun_ms


def run_size(loops: int, tmp: Path, priority: int | None = None, windows: int | None = None) -> SizeRun:
    """One plant and one controller of ``loops`` loops (the engine at SCHED_FIFO ``priority`` if
    given), under the load for ``windows`` windows (by default :data:`WINDOWS`)."""
    t0 = time.monotonic()
    plant_cfg, _, array_cfg = write_configs(tmp, loops, TIME_SCALE)
    data = tmp / f"data-{loops}{'' if priority is None else '-rt'}"
    with stopping([]) as children:
        t_plant = time.monotonic()
        plant, plant_url = start_plant(plant_cfg, READY_TIMEOUT_S)
        children.append(plant)
        plant_ready_s = time.monotonic() - t_plant
        with controller("architecture", array_cfg, plant_url, data, priority, READY_TIMEOUT_S) as c:
            measured = _measure(c, plant.proc.pid, windows or WINDOWS[loops])
            load, cpu, rss, hwm, done, warnings, overrun_ms = measured
            return SizeRun(
                loops=loops,
                tags=c.tags,
                plant_ready_s=plant_ready_s,
                first_scan_s=c.t_first - c.t_spawn,
                gateway_ready_s=c.t_ready - c.t_spawn,
                engine_ready_s=_first(c, "engine_ready", "startup_s"),
                gateway_startup_s=_first(c, "gateway_ready", "startup_s"),
                load=load,
                cpu=cpu,
                rss_mb=rss,
                hwm_mb=hwm,
                traffic=done,
                warnings=warnings,
                overrun_exec_ms=overrun_ms,
                seconds=time.monotonic() - t0,
                policy=c.policy(),
            )


def _per_k(value: float, loops: int) -> float:
    return value / (loops / 1000.0)


def _marginal(big: float, small: float, n_big: int, n_small: int) -> float:
    return (big - small) / ((n_big - n_small) / 1000.0)


def _real_time_rows(sec: Section, big: SizeRun, rt: SizeRun) -> None:
    fb = big.load
    sec.add(
        f"  real-time: {rt.loops} loops again, the engine {rt.policy} (plant, gateway and load"
        f" time-shared), {rt.load.windows} window"
    )
    fr = rt.load

    def both(f: Figures, r: SizeRun) -> list[str]:
        return [
            f"{f.lateness_p50:.2f} / {f.lateness_p99:.2f} / {f.lateness_max:.2f}",
            f"{f.overruns}",
            f"{f.exec_p50:.1f} / {f.exec_p99:.1f}",
            f"{r.cpu['engine']:.1f} / {r.cpu['gateway']:.1f}",
            f"{r.gateway_ready_s:.2f}",
        ]

    labels = (
        ("scan lateness p50 / p99 / max", "ms"),
        ("overruns", ""),
        ("scan execution p50 / p99", "ms"),
        ("CPU engine / gateway (% of one core)", "%"),
        ("controller spawn → gateway ready", "s"),
    )
    sec.add(f"  {'':<44} {'time-shared':>24}   {'real-time':>24}")
    for (label, unit), shared, fifo in zip(labels, both(fb, big), both(fr, rt), strict=True):
        sec.add(f"  {label:<44} {shared:>24}   {fifo:>24} {unit}")


def report(base: SizeRun, big: SizeRun, rt: SizeRun | None = None) -> Section:
    sec = Section(
        f"live scale: {big.loops} AWO-DMC loops ({big.tags:,} tags) at a {SCAN_PERIOD_S:g} s scan, real time,"
        f" array plant I/O, under the live load; {base.loops} loops ({base.tags:,} tags) as the baseline"
    )
    sec.add(
        f"windows of {STATS_EVERY} scans ({WINDOW_S:.0f} s) starting ≥ {LOAD_WARMUP_S:g} s after the load"
        f" is set up: {base.load.windows} at {base.loops} loops, {big.load.windows} at {big.loops};"
        " p99 = the worst window's"
    )
    sec.add(f"  {'':<44} {base.loops:>10} {big.loops:>10}")

    def row(label: str, a: float, b: float, unit: str, fmt: str = "{:10.2f}") -> None:
        sec.add(f"  {label:<44} {fmt.format(a)} {fmt.format(b)} {unit}")

    fa, fb = base.load, big.load
    row("scan lateness p50 (median of windows)", fa.lateness_p50, fb.lateness_p50, "ms")
    row("scan lateness p99 (worst window)", fa.lateness_p99, fb.lateness_p99, "ms")
    row("scan lateness max", fa.lateness_max, fb.lateness_max, "ms")
    row("overruns (missed cycles)", fa.overruns, fb.overruns, "", "{:10.0f}")
    row("scan execution p50 (plant I/O included)", fa.exec_p50, fb.exec_p50, "ms")
    row("scan execution p99 (worst window)", fa.exec_p99, fb.exec_p99, "ms")
    row("  per loop, p50", 1e3 * fa.exec_p50 / base.loops, 1e3 * fb.exec_p50 / big.loops, "µs")
    row("plant I/O a scan waits for, p50", fa.io_p50, fb.io_p50, "ms")
    row("plant I/O a scan waits for, p99", fa.io_p99, fb.io_p99, "ms")
    row("plant simulator spawn → plant_ready", base.plant_ready_s, big.plant_ready_s, "s")
    row("controller spawn → first scan", base.first_scan_s, big.first_scan_s, "s")
    row("controller spawn → gateway ready", base.gateway_ready_s, big.gateway_ready_s, "s")
    row("  engine: its start → engine_ready", base.engine_ready_s, big.engine_ready_s, "s")
    row("  gateway: its start → gateway_ready", base.gateway_startup_s, big.gateway_startup_s, "s")
    row("tags served", base.tags, big.tags, "", "{:10,.0f}")
    traffic = (
        ("notifications_per_s", "load: notifications/s"),
        ("values_per_s", "load: values read/s"),
        ("read_p99_ms", "load: Read round trip p99 (ms)"),
        ("items", "load: monitored items"),
    )
    for key, label in traffic:
        row(label, float(base.traffic.get(key, 0.0)), float(big.traffic.get(key, 0.0)), "", "{:10,.1f}")
    for proc in ("engine", "gateway", "plant", "load"):
        row(f"CPU over the windows, {proc} (% of one core)", base.cpu[proc], big.cpu[proc], "%", "{:10.1f}")
    for proc in ("engine", "gateway"):
        row(f"RSS at the end, {proc}", base.rss_mb[proc], big.rss_mb[proc], "MiB", "{:10.0f}")
        row(f"  peak RSS (VmHWM), {proc}", base.hwm_mb[proc], big.hwm_mb[proc], "MiB", "{:10.0f}")
    sec.add(
        f"  per 1000 loops (figure / (N/1000) at each size; marginal: ({big.loops} − {base.loops}) / 1.5)"
    )
    sec.add(f"  {'':<44} {base.loops:>10} {big.loops:>10} {'marginal':>10}")
    for proc in ("engine", "gateway"):
        for label, a, b, unit in (
            (f"CPU, {proc} (% of one core)", base.cpu[proc], big.cpu[proc], "%"),
            (f"RSS, {proc}", base.rss_mb[proc], big.rss_mb[proc], "MiB"),
        ):
            sec.add(
                f"  {label:<44} {_per_k(a, base.loops):10.1f} {_per_k(b, big.loops):10.1f}"
                f" {_marginal(b, a, big.loops, base.loops):10.1f} {unit}"
            )
    if rt is not None:
        _real_time_rows(sec, big, rt)
    for r in (base, big, *((rt,) if rt else ())):
        if r.warnings:
            worst = f", overrun scans took up to {max(r.overrun_exec_ms):.1f} ms" if r.overrun_exec_ms else ""
            sec.add(f"  {r.loops} loops: in the windows {r.warnings}{worst}")
    sec.add(
        f"  runs took {base.seconds:.0f} s and {big.seconds:.0f} s; {os.cpu_count()} cores shared by the"
        " engine, the gateway, the plant and the load (and whatever else the machine runs)"
    )
    sec.goals += [
        Goal(f"live scale: scan lateness p99 under load, {big.loops} loops", fb.lateness_p99,
             GOAL_LATENESS_P99_MS, "ms"),
        CountGoal(f"live scale: overruns under load, {big.loops} loops", fb.overruns, GOAL_OVERRUNS,
                  "overruns"),
        Goal(f"live scale: controller spawn to gateway ready, {big.loops} loops", big.gateway_ready_s,
             GOAL_READY_S, "s"),
        AtLeastGoal(f"live scale: tags served, {big.loops} loops", big.tags, GOAL_TAGS, "tags"),
    ]  # fmt: skip
    if rt is not None:
        sec.goals += [
            Goal(f"live scale: scan lateness p99 under load, {rt.loops} loops, real-time",
                 rt.load.lateness_p99, GOAL_LATENESS_P99_MS, "ms"),
            CountGoal(f"live scale: overruns under load, {rt.loops} loops, real-time", rt.load.overruns,
                      GOAL_OVERRUNS, "overruns"),
        ]  # fmt: skip
    return sec


def run(real_time: bool = False) -> Section:
    """The baseline size and the goal size, each with its own plant and controller; with
    ``real_time`` the goal size once more with a real-time engine."""
    with tempfile.TemporaryDirectory(prefix="softdcs-bench-scale-live-") as tmp:
        base = run_size(BASELINE, Path(tmp))
        big = run_size(LOOPS, Path(tmp))
        rt = run_size(LOOPS, Path(tmp), priority=SCAN_PRIORITY, windows=1) if real_time else None
    return report(base, big, rt)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.scale_live", description=__doc__.splitlines()[0])
    p.add_argument("--real-time", action="store_true", help="also 2000 loops with the engine at SCHED_FIFO")
    sec = run(p.parse_args(argv).real_time)
    print(f"== {sec.title}", *sec.lines, *(g.line() for g in sec.goals), sep="\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
