"""The live benchmarks' node: 50 loops in a controller process against a 50-unit plant, under a load.

What :mod:`bench.live` and :mod:`bench.secure` share: the generated configs (50 loops
FIC001…FIC050, ≈1570 tags, 100 ms wall-clock scan period: scan_period_s 1 at time_scale 10,
against a 50-unit plant simulator sampling every 100 ms), the plant process, one controller process
on free loopback ports (:func:`controller`: ``softdcs run`` or the in-loop baseline, its node files
in a given data directory), and one measurement under the operator load (:func:`under_load`):
after ``idle_windows`` windows without clients, ``python -m bench.load`` in its own process, then
the next :data:`MEASURE_WINDOWS` ``scan_stats`` windows that start at least :data:`LOAD_WARMUP_S`
after the load is set up, with the CPU of every process over them (:mod:`bench.windows`). Start-up
is the time from spawning the controller to its ``first_scan`` log line. Everything is stopped by
PID.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import yaml

from bench.windows import (
    CpuMeter,
    Figures,
    Window,
    aggregate,
    events,
    ts,
    wait_all,
    wait_windows,
    warnings_in,
)
from bench.windows import windows as all_windows
from plant_sim.server import MV_ARRAY, PV_ARRAY
from runtime.cli.procs import ROOT, Child, free_port, spawn
from runtime.engine.stats import STATS_EVERY

LIVE = ROOT / "configs" / "live"
EXE = sys.executable

LOOPS = 50
SCAN_PERIOD_S = 1.0  # process time
TIME_SCALE = 10.0  # → 100 ms wall-clock scan period, one plant sample per scan
WALL_PERIOD_S = SCAN_PERIOD_S / TIME_SCALE
WINDOW_S = STATS_EVERY * WALL_PERIOD_S  # one scan_stats window: 100 scans = 10 s

READY_TIMEOUT_S = 60.0  # plant_ready, first_scan, gateway_ready, load_started: each bounded
IDLE_WINDOWS = 1  # scan_stats windows measured with no client connected, before the load
LOAD_WARMUP_S = 3.0  # after the load is set up (browsed, subscribed): discarded
MEASURE_WINDOWS = 2  # scan_stats windows measured under load (20 s; 2 not 3 pays for the array run)
LOAD_MAX_S = LOAD_WARMUP_S + (MEASURE_WINDOWS + 2) * WINDOW_S  # the load process's own time bound
MAX_READS = 200_000  # the reader's bound on Read requests (time is the bound that binds)
STOP_TIMEOUT_S = 10.0

PLANT_PRIORITY = 40  # the field device's own isolation, modelled on this one machine


def tag(i: int) -> str:
    return f"FIC{i:03d}"


def write_configs(tmp: Path, loops: int = LOOPS, time_scale: float = TIME_SCALE) -> tuple[Path, Path, Path]:
    """A ``loops``-unit plant (sim_a's unit without its disturbance) and the matching loops, wired to
    its scalar nodes and (a second controller config) to its process-image arrays, at
    ``SCAN_PERIOD_S`` of process time run ``time_scale`` times faster than the wall clock. The
    controller configs' gateway is NoSecurity with an engineer's rights for anonymous sessions (the
    load clients log in with nothing): this bench measures the architecture; ``bench.secure`` the
    security."""
    plant = yaml.safe_load((LIVE / "plant_sim_a.yaml").read_text())
    unit = plant["units"][0]
    unit["plant"]["disturbances"] = []
    plant.update(sample_time_s=SCAN_PERIOD_S, time_scale=time_scale, mode="realtime")
    plant["units"] = [{**unit, "tag": tag(i)} for i in range(1, loops + 1)]
    ctrl = yaml.safe_load((LIVE / "controller_sim_a.yaml").read_text())
    loop = ctrl["loops"][0]
    ctrl.update(scan_period_s=SCAN_PERIOD_S, time_scale=time_scale)
    ctrl["gateway"]["security"] = {"insecure": True, "anonymous": "engineer"}
    ctrl["loops"] = [
        {
            **loop,
            "tag": tag(i),
            "io": {**loop["io"], "pv_node": f"s={tag(i)}.PV", "mv_node": f"s={tag(i)}.MV"},
        }
        for i in range(1, loops + 1)
    ]
    array = {
        **ctrl,
        "loops": [
            {**lp, "io": {"index": i, "mv_range": lp["io"]["mv_range"]}} for i, lp in enumerate(ctrl["loops"])
        ],
        "plant": {**ctrl["plant"], "pv_array_node": f"s={PV_ARRAY}", "mv_array_node": f"s={MV_ARRAY}"},
    }
    plant_path, ctrl_path = tmp / f"plant_{loops}.yaml", tmp / f"controller_{loops}.yaml"
    array_path = tmp / f"controller_{loops}_array.yaml"
    for path, data in ((plant_path, plant), (ctrl_path, ctrl), (array_path, array)):
        path.write_text(yaml.safe_dump(data, sort_keys=False))
    return plant_path, ctrl_path, array_path


def controller_argv(
    kind: str, cfg: Path, plant_url: str, gateway_url: str, data_dir: Path, priority: int | None = None
) -> list[str]:
    common = ["--plant-endpoint", plant_url, "--gateway-endpoint", gateway_url, "--data-dir", str(data_dir)]
    if kind == "architecture":
        rt = [] if priority is None else ["--scan-priority", str(priority)]
        return [EXE, "-m", "runtime.cli", "run", str(cfg), *common, *rt, "--json-logs"]
    return [EXE, "-m", "bench.inloop", str(cfg), *common]


@contextlib.contextmanager
def stopping(children: list[Child]) -> Iterator[list[Child]]:
    """Stop every child by PID on the way out (newest first), and any gateway the engine left."""
    try:
        yield children
    finally:
        for c in reversed(children):
            c.stop(STOP_TIMEOUT_S)
        for c in children:
            for rec in events(c, "gateway_started"):
                _reap(int(rec.get("pid", 0)))


@contextlib.contextmanager
def plant_priority(pid: int, on: bool) -> Iterator[list[str]]:
    """The plant process at SCHED_FIFO for the duration (if ``on``), then time-shared.

    Yields a one-item list: the plant's scheduling as obtained, for the report to print.
    """
    got = ["SCHED_OTHER"]
    if on:
        try:
            os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(PLANT_PRIORITY))
            got[0] = f"SCHED_FIFO {PLANT_PRIORITY}"
        except (OSError, AttributeError) as exc:
            got[0] = f"SCHED_OTHER (real-time refused: {exc})"
    try:
        yield got
    finally:
        if on:
            with contextlib.suppress(OSError, AttributeError):
                os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))


def _reap(pid: int) -> None:
    """The supervised gateway normally exits with its engine; if not, stop it by PID."""
    if pid <= 0:
        return
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            return
        time.sleep(1.0)


def start_plant(plant_cfg: Path, timeout_s: float = READY_TIMEOUT_S) -> tuple[Child, str]:
    """The plant simulator on a free loopback port (ready within ``timeout_s``), its log drained."""
    plant_url = f"opc.tcp://127.0.0.1:{free_port()}/plant/"
    plant = spawn("plant", [EXE, "-m", "runtime.cli", "plant", str(plant_cfg), "--endpoint", plant_url])
    try:
        plant.wait_for("plant_ready", timeout_s)
    except BaseException:
        plant.stop(STOP_TIMEOUT_S)
        raise
    plant.drain()
    return plant, plant_url


# --- one controller -----------------------------------------------------------------------------


@dataclasses.dataclass
class Controller:
    """A running controller process: its log, gateway URL and start-up times (Unix seconds)."""

    kind: str
    child: Child
    url: str
    t_spawn: float
    t_first: float
    t_ready: float
    tags: int

    @property
    def gateway_pid(self) -> int | None:
        """The supervised gateway process (None for the in-loop baseline)."""
        started = events(self.child, "gateway_started")[-1:]
        return int(started[0]["pid"]) if started else None

    def windows(self) -> list[Window]:
        return all_windows(self.child, self.t_first)

    def policy(self) -> str:
        """The engine's scheduling, from its ``scan_priority`` log line."""
        sched = events(self.child, "scan_priority")[-1:]
        if not sched:
            return "?"
        rec = sched[0]
        policy = f"{rec.get('policy')} {rec.get('priority')}"
        return policy + (f" (real-time refused: {rec['error']})" if rec.get("error") else "")


@contextlib.contextmanager
def controller(
    kind: str,
    cfg: Path,
    plant_url: str,
    data_dir: Path,
    priority: int | None = None,
    timeout_s: float = READY_TIMEOUT_S,
) -> Iterator[Controller]:
    """``kind`` (architecture or in-loop baseline) on a free loopback port until its gateway is
    ready (within ``timeout_s``); stopped by PID, with any gateway it left, on the way out."""
    gateway_url = f"opc.tcp://127.0.0.1:{free_port()}/softdcs/"
    with stopping([]) as children:
        t_spawn = time.time()
        child = spawn(kind, controller_argv(kind, cfg, plant_url, gateway_url, data_dir, priority))
        children.append(child)
        got = wait_all(child, ("first_scan", "gateway_ready"), timeout_s)
        yield Controller(
            kind, child, gateway_url, t_spawn, ts(got["first_scan"]), ts(got["gateway_ready"]),
            int(got["gateway_ready"].get("tags", 0)),
        )  # fmt: skip


@dataclasses.dataclass
class Measured:
    """The engine's windows over one phase, aggregated, with the CPU of the processes over them."""

    figures: Figures
    windows: list[Window]
    cpu: dict[str, float]  # % of one core
    warnings: dict[str, int]
    overrun_exec_ms: list[float]


def measure(c: Controller, after: float, count: int, pids: dict[str, int]) -> Measured:
    """The next ``count`` windows that start at or after ``after`` (Unix time; waited for, bounded)."""
    time.sleep(max(0.0, after - time.time()))
    if c.gateway_pid is not None:
        pids = {**pids, "gateway": c.gateway_pid}
    meter = CpuMeter({"engine": c.child.proc.pid, **pids})
    ws = wait_windows(c.child, c.t_first, after, count, (count + 2) * WINDOW_S + 10.0)
    cpu = meter.stop()
    warnings, overrun_ms = warnings_in(c.child, ws)
    return Measured(aggregate(ws, c.windows()), ws, cpu, warnings, overrun_ms)


@dataclasses.dataclass
class RunResult:
    name: str
    startup_s: float
    gateway_ready_s: float
    tags: int
    idle: Figures | None
    idle_windows: list[Window]
    load: Figures
    load_windows: list[Window]
    traffic: dict[str, Any]
    cpu: dict[str, float]  # % of one core over the load window
    warnings: dict[str, int]
    overrun_exec_ms: list[float]
    seconds: float
    policy: str = ""  # the engine's scheduling, from its scan_priority log line
    plant_policy: str = ""  # the plant process's scheduling during the run


def under_load(
    c: Controller,
    plant: Child,
    *,
    name: str,
    idle_windows: int = IDLE_WINDOWS,
    load_args: Sequence[str] = (),
    plant_policy: str = "",
) -> RunResult:
    """``idle_windows`` quiet windows, then the load (``python -m bench.load``, with ``load_args``
    for a secure session) and :data:`MEASURE_WINDOWS` windows under it."""
    t_run = time.monotonic()
    idle: Measured | None = None
    if idle_windows:
        idle = measure(c, c.t_ready, idle_windows, {})
    with stopping([]) as children:
        load = spawn(
            "load",
            [EXE, "-m", "bench.load", "--url", c.url, "--seconds", str(LOAD_MAX_S),
             "--max-reads", str(MAX_READS), *load_args],
        )  # fmt: skip
        children.append(load)
        started = load.wait_for("load_started", READY_TIMEOUT_S)
        measure_from = float(started["time"]) + LOAD_WARMUP_S
        m = measure(c, measure_from, MEASURE_WINDOWS, {"plant": plant.proc.pid, "load": load.proc.pid})
        load.stop(STOP_TIMEOUT_S)  # SIGTERM: the load stops its sessions and prints its counts
        try:
            done = load.wait_for("load_done", 5.0)
        except RuntimeError as exc:  # it exited: say why, as the load said it
            failed = events(load, "load_failed")[-1:]
            raise RuntimeError(f"the load failed: {failed[0]['error'] if failed else exc}") from exc
    if float(done["time"]) < m.windows[-1].end:
        raise RuntimeError("the load ended before the measurement window did")
    return RunResult(
        name=name,
        startup_s=c.t_first - c.t_spawn,
        gateway_ready_s=c.t_ready - c.t_spawn,
        tags=c.tags,
        idle=idle.figures if idle else None,
        idle_windows=idle.windows if idle else [],
        load=m.figures,
        load_windows=m.windows,
        traffic=done,
        cpu=m.cpu,
        warnings=m.warnings,
        overrun_exec_ms=m.overrun_exec_ms,
        seconds=time.monotonic() - t_run,
        policy=c.policy(),
        plant_policy=plant_policy,
    )


def run_once(
    kind: str,
    ctrl_cfg: Path,
    plant: Child,
    plant_url: str,
    data_dir: Path,
    *,
    name: str = "",
    idle_windows: int = IDLE_WINDOWS,
    priority: int | None = None,
) -> RunResult:
    """One controller process (``kind``: architecture or in-loop baseline) under the load.

    ``priority``: the engine's SCHED_FIFO priority (architecture only), and the plant process at
    :data:`PLANT_PRIORITY` for the run, as a field device on its own hardware would be.
    """
    t_run = time.monotonic()
    with (
        plant_priority(plant.proc.pid, priority is not None) as plant_sched,
        controller(kind, ctrl_cfg, plant_url, data_dir, priority) as c,
    ):
        result = under_load(
            c, plant, name=name or kind, idle_windows=idle_windows, plant_policy=plant_sched[0]
        )
    result.seconds = time.monotonic() - t_run
    return result
