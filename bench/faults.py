"""``python -m bench --only faults``: the fault suite, each fault :data:`RUNS` times, real processes.

One plant simulator (sim_a's unit, no disturbance) and one controller (``softdcs run``, insecure
with an engineer's rights for anonymous sessions: this suite is about faults, not security) on free
loopback ports, 1 s process scans at 10× (100 ms wall clock), the loop's output rate limited to
:data:`RATE_PER_S` so that a bump is measurable against one rate step. Every process is stopped by
PID; every wait is on a condition and bounded.

- **engine kill -9** at a random point of a setpoint transient, then a restart on the same data
  directory: are the writes answered Good before the kill there, are a, b, n what they were, is
  the first output within one rate step of the MV the plant held, how long to the first scan;
- **plant kill -9** in a transient, then a restart at the held MV: time to a Bad PV, OUT held,
  adaptation frozen and nothing learned from the gapped transient, recovery without a bump;
- **gateway kill -9**: the engine's scan counter goes on with no overrun, the gateway is back
  within its restart back-off, and a subscribing asyncua client reconnects and gets values again;
- **retain disk failing** (``chattr +i`` on the store, where the machine allows it): writes are
  BadResourceUnavailable and change nothing, RETAIN_OK shows it, control goes on, then recovers.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import random
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from asyncua import Client, ua

from bench.timing import Goal, Section
from bench.windows import ts
from blocks import modes
from blocks.adapt_state import REASONS, STATES, UPDATED, WAITING
from configs.live import CONTROLLER_NAMESPACE
from runtime.cli.procs import ROOT, Child, free_port, spawn, wait_until
from runtime.engine.retain import retain_path
from runtime.engine.supervisor import HEALTHY_RUN_S

RUNS = 10
TIME_SCALE = 10.0
WALL_SCAN_S = 1.0 / TIME_SCALE
RATE_PER_S = 0.5
SEED = 8
WAIT_S = 60.0
EXE = [sys.executable, "-m", "runtime.cli"]
LIVE = ROOT / "configs" / "live"
LOOP = "FIC101"


until = wait_until


def _double(x: float) -> ua.Variant:
    return ua.Variant(x, ua.VariantType.Double)


@dataclass
class Rig:
    """The plant and controller processes and a client on the controller's gateway."""

    tmp: Path
    plant_url: str = field(default_factory=lambda: f"opc.tcp://127.0.0.1:{free_port()}/plant/")
    gateway_url: str = field(default_factory=lambda: f"opc.tcp://127.0.0.1:{free_port()}/softdcs/")
    plant: Child | None = None
    ctrl: Child | None = None
    client: Client | None = None
    ns: int = 0

    def start_plant(self, u0: float = 0.0) -> None:
        data = yaml.safe_load((LIVE / "plant_sim_a.yaml").read_text())
        data["units"][0]["u0"] = u0
        data["units"][0]["plant"]["disturbances"] = []
        cfg = self.tmp / "plant.yaml"
        cfg.write_text(yaml.safe_dump(data))
        self.plant = spawn("plant", [*EXE, "plant", str(cfg), "--endpoint", self.plant_url,
                                     "--time-scale", str(TIME_SCALE)])  # fmt: skip
        self.plant.wait_for("plant_ready", WAIT_S)

    def start_controller(self) -> float:
        """Spawn the controller; the seconds from spawning to its first scan."""
        data = yaml.safe_load((LIVE / "controller_sim_a.yaml").read_text())
        data["loops"][0]["limits"].update(out_rate_up=RATE_PER_S, out_rate_dn=RATE_PER_S)
        cfg = self.tmp / "controller.yaml"
        cfg.write_text(yaml.safe_dump(data))
        t0 = time.monotonic()
        self.ctrl = spawn("controller", [
            *EXE, "run", str(cfg), "--plant-endpoint", self.plant_url, "--gateway-endpoint", self.gateway_url,
            "--time-scale", str(TIME_SCALE), "--json-logs", "--insecure", "--anonymous", "engineer",
            "--data-dir", str(self.tmp / "data"),
        ])  # fmt: skip
        self.ctrl.wait_for("first_scan", WAIT_S)
        first_s = time.monotonic() - t0
        self.ctrl.wait_for("gateway_ready", WAIT_S)
        return first_s

    async def connect(self) -> None:
        async def attempt() -> bool:
            try:
                client = Client(self.gateway_url, timeout=5.0)
                await client.connect()
            except (OSError, TimeoutError, ua.UaError):
                return False
            self.client, self.ns = client, await client.get_namespace_index(CONTROLLER_NAMESPACE)
            return True

        await until(attempt, WAIT_S, "a gateway session")

    async def disconnect(self) -> None:
        if self.client is not None:
            with contextlib.suppress(OSError, TimeoutError, ua.UaError, ConnectionError):
                await self.client.disconnect()
            self.client = None

    def node(self, path: str) -> ua.NodeId:
        return ua.NodeId.from_string(f"ns={self.ns};s=CTRL1.{path.replace('/', '.')}")

    async def read(self, path: str) -> ua.DataValue:
        assert self.client is not None
        return await self.client.get_node(self.node(path)).read_data_value(raise_on_bad_status=False)

    async def value(self, path: str) -> Any:
        v = (await self.read(path)).Value
        return None if v is None else v.Value

    async def write(self, path: str, value: ua.Variant) -> str:
        assert self.client is not None
        wv = ua.WriteValue()
        wv.NodeId, wv.AttributeId, wv.Value = self.node(path), ua.AttributeIds.Value, ua.DataValue(value)
        params = ua.WriteParameters()
        params.NodesToWrite.append(wv)
        return str((await self.client.uaclient.write(params))[0].name)

    async def state(self) -> str:
        """What the loop shows, for an error message."""
        pv = await self.read(f"{LOOP}/PV")
        mode = await self.value(f"{LOOP}/MODE_BLK/ACTUAL")
        return f"PV {pv.Value.Value if pv.Value else None} ({pv.StatusCode}), mode {mode}"

    async def live(self) -> bool:
        code = (await self.read(f"{LOOP}/PV")).StatusCode
        return bool(
            code is not None and code.is_good() and await self.value(f"{LOOP}/MODE_BLK/ACTUAL") == modes.AUTO
        )

    def stop(self) -> None:
        for c in (self.ctrl, self.plant):
            if c is not None:
                c.stop()


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


async def _wait_gone(pid: int) -> None:
    async def gone() -> bool:
        return _gone(pid)

    await until(gone, 15.0, f"process {pid} to exit")


# --- engine kill -9 ------------------------------------------------------------------------------


@dataclass
class EngineKill:
    writes_present: bool
    weights_exact: bool
    updated_in_flight: bool
    bump: float
    first_scan_s: float


async def _live(rig: Rig) -> None:
    try:
        await until(rig.live, WAIT_S, "a live loop")
    except TimeoutError as e:
        raise TimeoutError(f"{e}: {await rig.state()}") from None


async def _scans(rig: Rig, n: int) -> None:
    """Wait for ``n`` more scans of the engine."""
    (start,) = await until(lambda: _count(rig, "Diagnostics/SCAN_COUNT"), 10.0, "a scan count")

    async def past() -> bool:
        got = await _count(rig, "Diagnostics/SCAN_COUNT")
        return got is not None and got[0] >= start + n

    await until(past, 10.0 + n * WALL_SCAN_S, f"{n} scans")


async def _adapted(rig: Rig) -> None:
    """A first transient, learned from: sim_a's plain DMC is unstable (its oscillation grows until
    the PV leaves its range), and what the kills below test is that a restart keeps what AWO learned."""
    await _live(rig)
    # A live transient may be declined (the plant samples on its own clock, and that jitter can
    # make the first slopes contradict the overshoot): then the next setpoint change, three at most.
    for sp in (0.5, 0.0, 0.5):
        declined = await rig.value(f"{LOOP}/DECLINED_COUNT")
        await rig.write(f"{LOOP}/SP", _double(sp))

        async def decided(declined: int = declined) -> tuple[int, int] | None:
            got = (await rig.value(f"{LOOP}/UPDATE_COUNT"), await rig.value(f"{LOOP}/DECLINED_COUNT"))
            return got if got[0] >= 1 or got[1] > declined else None

        updates, _ = await until(decided, 90.0, "the first weight update (or a decline)")
        if updates >= 1:
            return
    raise RuntimeError("three transients in a row declined on sim_a's mismatch")


async def engine_kill(rig: Rig, rng: random.Random, i: int) -> EngineKill:
    await _live(rig)
    # Steps small enough that sim_a's first, unadapted transients (100 %+ overshoot) keep the PV
    # inside its range [-5, 5]: a PV beyond it is Bad, and the loop sheds to MAN until it is back.
    sp = (1.0 if i % 2 == 0 else -1.0) * (0.5 + 0.05 * i)
    limit = 4.0 - 0.05 * (i + 1)
    acked = {}
    for path, value in ((f"{LOOP}/SP_HI_LIM", limit), (f"{LOOP}/SP", sp)):
        if await rig.write(path, _double(value)) == "Good":
            acked[path] = value
    await _scans(rig, rng.randint(0, 30))  # the kill point: a random scan of the transient
    names = ("A", "B", "N", "UPDATE_COUNT")
    before = {n: await rig.value(f"{LOOP}/{n}") for n in names}
    gateway = await rig.value("Diagnostics/GATEWAY_PID")
    assert rig.ctrl is not None and isinstance(gateway, int) and gateway > 1
    os.kill(rig.ctrl.proc.pid, signal.SIGKILL)
    rig.ctrl.proc.wait(10)
    await rig.disconnect()
    await _wait_gone(gateway)
    first_s = rig.start_controller()
    await rig.connect()
    got = {
        f"{LOOP}/SP_HI_LIM": await rig.value(f"{LOOP}/SP_HI_LIM"),
        f"{LOOP}/SP": await rig.value(f"{LOOP}/SP_TARGET"),
    }
    after = {n: await rig.value(f"{LOOP}/{n}") for n in names}
    assert rig.ctrl is not None
    ready = next(r for r in rig.ctrl.lines if r.get("event") == "engine_ready")
    first = next(r for r in rig.ctrl.lines if r.get("event") == "first_scan")
    bump = abs(first["out"][LOOP] - ready["mv_readback"][LOOP])
    in_flight = after["UPDATE_COUNT"] != before["UPDATE_COUNT"]
    return EngineKill(
        all(got[p] == v for p, v in acked.items()) and len(acked) == 2,
        after == before,
        in_flight,
        bump,
        first_s,
    )


# --- plant kill -9 -------------------------------------------------------------------------------


@dataclass
class PlantKill:
    to_bad_ms: float
    out_held: bool
    frozen: bool
    state: str
    learned_from_gap: bool
    bump: float


async def plant_kill(rig: Rig, rng: random.Random, i: int) -> PlantKill:
    await _live(rig)
    # A small step: the simulator restarts at rest at the held MV, and its PV there must stay
    # inside the loop's PV range (a real plant would not jump at all).
    await rig.write(f"{LOOP}/SP", _double(0.3 if i % 2 == 0 else -0.3))
    await _scans(rig, rng.randint(3, 15))
    count = await rig.value(f"{LOOP}/UPDATE_COUNT")
    assert rig.plant is not None
    t_kill = time.monotonic()
    os.kill(rig.plant.proc.pid, signal.SIGKILL)
    rig.plant.proc.wait(10)

    async def pv_bad() -> bool:
        code = (await rig.read(f"{LOOP}/PV")).StatusCode
        return bool(code is not None and code.is_bad())

    await until(pv_bad, 10.0, "a Bad PV")
    to_bad_ms = (time.monotonic() - t_kill) * 1e3
    await until(lambda: _equals(rig, "Diagnostics/PLANT_LINK", False), 10.0, "the plant link down")
    held = await rig.value(f"{LOOP}/OUT")
    scans = await rig.value("Diagnostics/SCAN_COUNT")
    await until(lambda: _at_least(rig, "Diagnostics/SCAN_COUNT", scans + 10), 10.0, "ten scans")
    out_held = await rig.value(f"{LOOP}/OUT") == held
    # Not learning: FROZEN by the outage, or a state that learns from no transient anyway.
    adapt, reason = await rig.value(f"{LOOP}/ADAPT_STATE"), await rig.value(f"{LOOP}/ADAPT_REASON")
    # Learning means WAITING for a peak or UPDATED within this transient; IDLE (no transient
    # being learned, e.g. while the guard's check of the last update is pending), FROZEN and the
    # latched states learn nothing.
    frozen = adapt not in (WAITING, UPDATED)
    state = f"{STATES.get(adapt, adapt)} ({REASONS.get(reason, reason) or '-'})"
    rig.start_plant(u0=held)
    await until(rig.live, WAIT_S, "AUTO after the plant came back")
    out_back = await rig.value(f"{LOOP}/OUT")
    # What the rest of the gapped transient would have taught: nothing (no update from it).
    scans = await rig.value("Diagnostics/SCAN_COUNT")
    await until(lambda: _at_least(rig, "Diagnostics/SCAN_COUNT", scans + 40), 20.0, "40 scans")
    learned = await rig.value(f"{LOOP}/UPDATE_COUNT") != count
    return PlantKill(to_bad_ms, out_held, frozen, state, learned, abs(out_back - held))


async def _equals(rig: Rig, path: str, expected: Any) -> bool:
    return bool(await rig.value(path) == expected)


async def _at_least(rig: Rig, path: str, n: int) -> bool:
    v = await rig.value(path)
    return isinstance(v, int) and v >= n


# --- gateway kill -9 -----------------------------------------------------------------------------


@dataclass
class GatewayKill:
    scans_continuous: bool
    new_overruns: int
    back_s: float
    resumed_s: float
    backoff_s: float


class _Seen:
    def __init__(self) -> None:
        self.values: list[tuple[float, Any]] = []

    def datachange_notification(self, node: Any, val: Any, data: Any) -> None:
        self.values.append((time.monotonic(), val))


async def gateway_kill(rig: Rig, rng: random.Random, i: int) -> GatewayKill:
    await _live(rig)
    seen = _Seen()
    assert rig.client is not None
    sub = await rig.client.create_subscription(50, seen)
    await sub.subscribe_data_change(rig.client.get_node(rig.node("Diagnostics/SCAN_COUNT")))
    await until(_has(seen), 10.0, "a first notification")
    pid = await rig.value("Diagnostics/GATEWAY_PID")
    overruns = await rig.value("Diagnostics/OVERRUNS")
    scans0, t0 = await rig.value("Diagnostics/SCAN_COUNT"), time.monotonic()
    await _scans(rig, rng.randint(0, 5))
    assert isinstance(pid, int) and pid > 1
    t_kill = time.monotonic()
    os.kill(pid, signal.SIGKILL)
    await rig.disconnect()
    # The client's side of a reconnect: a new session and the subscription made again.
    await rig.connect()
    back_s = time.monotonic() - t_kill
    seen2 = _Seen()
    assert rig.client is not None
    sub = await rig.client.create_subscription(50, seen2)
    await sub.subscribe_data_change(rig.client.get_node(rig.node("Diagnostics/SCAN_COUNT")))
    await until(_has(seen2), 10.0, "notifications after the reconnect")
    resumed_s = seen2.values[0][0] - t_kill
    # A new gateway serves Bad (null) until the engine's first scan reaches it.
    (scans1,) = await until(lambda: _count(rig, "Diagnostics/SCAN_COUNT"), 10.0, "a scan count")
    t1 = time.monotonic()
    expected = (t1 - t0) / WALL_SCAN_S
    await sub.delete()
    # The supervisor's back-off for this restart: from the gateway's exit to the next start.
    assert rig.ctrl is not None
    exited = [ts(r) for r in rig.ctrl.lines if r.get("event") == "gateway_exited"]
    started = [ts(r) for r in rig.ctrl.lines if r.get("event") == "gateway_started"]
    backoff_s = started[-1] - exited[-1] if exited and started else math.nan
    return GatewayKill(
        abs((scans1 - scans0) - expected) <= 0.05 * expected + 3,
        (await until(lambda: _count(rig, "Diagnostics/OVERRUNS"), 10.0, "overruns"))[0] - int(overruns),
        back_s,
        resumed_s,
        backoff_s,
    )


async def _count(rig: Rig, path: str) -> list[int] | None:
    """``[value]`` once the tag serves an integer (a list, so that a count of 0 is still found)."""
    v = await rig.value(path)
    return [v] if isinstance(v, int) else None


def _has(seen: _Seen) -> Callable[[], Awaitable[bool]]:
    async def check() -> bool:
        return bool(seen.values)

    return check


# --- the retain disk failing ---------------------------------------------------------------------


def _chattr(flag: str, *paths: Path) -> bool:
    tool = shutil.which("chattr")
    if tool is None:
        return False
    return subprocess.run([tool, flag, *map(str, paths)], capture_output=True, check=False).returncode == 0


@dataclass
class DiskFail:
    refused: str
    unchanged: bool
    shown: bool
    scanning: bool
    recovered: bool


async def disk_fail(rig: Rig, rng: random.Random, i: int) -> DiskFail | None:
    await _live(rig)
    path = retain_path(rig.tmp / "data")
    files = [path, path.with_name(path.name + "-wal")]
    sp = round(rng.uniform(-1.0, 1.0), 3)
    await rig.write(f"{LOOP}/SP", _double(sp))
    await until(lambda: _equals(rig, f"{LOOP}/SP_TARGET", sp), 5.0, "the SP write applied")
    if not _chattr("+i", *files):
        return None
    try:
        refused = await rig.write(f"{LOOP}/SP", _double(sp + 0.5))
        shown = bool(
            await until(lambda: _equals(rig, "Diagnostics/RETAIN_OK", False), 5.0, "RETAIN_OK false")
        )
        scans = await rig.value("Diagnostics/SCAN_COUNT")
        await until(lambda: _at_least(rig, "Diagnostics/SCAN_COUNT", scans + 10), 10.0, "ten scans")
        unchanged = await rig.value(f"{LOOP}/SP_TARGET") == sp
    finally:
        _chattr("-i", *files)
    recovered = await rig.write(f"{LOOP}/SP", _double(sp)) == "Good"
    return DiskFail(refused, unchanged, shown, True, recovered)


# --- the report ----------------------------------------------------------------------------------


def _fmt(xs: list[float], unit: str, scale: float = 1.0) -> str:
    return f"median {statistics.median(xs) * scale:.2f} {unit}, max {max(xs) * scale:.2f} {unit}"


async def _suite(tmp: Path) -> Section:
    sec = Section(f"fault suite: each fault {RUNS}×, plant + controller processes on loopback, 100 ms scans")
    rng = random.Random(SEED)
    rig = Rig(tmp)
    try:
        rig.start_plant()
        rig.start_controller()
        await rig.connect()
        await _adapted(rig)
        engine = [await engine_kill(rig, rng, i) for i in range(RUNS)]
        plant = [await plant_kill(rig, rng, i) for i in range(RUNS)]
        gateway = [await gateway_kill(rig, rng, i) for i in range(RUNS)]
        disk = [await disk_fail(rig, rng, i) for i in range(RUNS)]
    finally:
        await rig.disconnect()
        rig.stop()
    _report(sec, engine, plant, gateway, disk)
    return sec


def _report(
    sec: Section,
    engine: list[EngineKill],
    plant: list[PlantKill],
    gateway: list[GatewayKill],
    disk: list[DiskFail | None],
) -> None:
    rate_step = RATE_PER_S * 1.0
    n = f"/{RUNS}"
    add = sec.add
    add("engine kill -9 mid-transient, restart on the same data directory:")
    add(f"  writes answered Good before the kill, present after: {sum(e.writes_present for e in engine)}{n}")
    flight = sum(e.updated_in_flight for e in engine)
    exact = sum(e.weights_exact for e in engine)
    add(f"  a, b, n, update count as read just before the kill: {exact}{n} ({flight} updated in between)")
    add(f"  first OUT vs the held MV: {_fmt([e.bump for e in engine], '')} (one rate step: {rate_step})")
    add(f"  spawn to first scan: {_fmt([e.first_scan_s for e in engine], 's')}")
    add("plant kill -9 mid-transient, restart at the held MV:")
    add(f"  kill to a Bad PV at the client: {_fmt([p.to_bad_ms for p in plant], 'ms')}")
    add(f"    (bound: one scan {WALL_SCAN_S * 1e3:.0f} ms + the plant timeout + a gateway publish)")
    add(f"  OUT held over ten scans: {sum(p.out_held for p in plant)}{n}")
    idle = sum(p.frozen for p in plant)
    add(f"  adaptation not learning in the outage (neither waiting for a peak nor updated): {idle}{n}")
    states = Counter(p.state for p in plant)
    add(f"  ADAPT_STATE in the outage: {', '.join(f'{k} {v}×' for k, v in states.most_common())}")
    add(f"  updates learned from the gapped transient: {sum(p.learned_from_gap for p in plant)}{n}")
    add(f"  OUT after recovery vs held: {_fmt([p.bump for p in plant], '')}")
    add("gateway kill -9:")
    add(f"  engine scan count continuous: {sum(g.scans_continuous for g in gateway)}{n}")
    add(f"  overruns caused: {sum(g.new_overruns for g in gateway)}")
    add(f"  kill to a new client session: {_fmt([g.back_s for g in gateway], 's')}")
    add(f"    of which the supervisor's back-off: {_fmt([g.backoff_s for g in gateway], 's')}")
    add(f"    (doubled after each gateway that ran under {HEALTHY_RUN_S:g} s, up to restart_max_s)")
    add(f"  kill to a new subscription's first value: {_fmt([g.resumed_s for g in gateway], 's')}")
    done = [d for d in disk if d is not None]
    if done:
        add(f"retain disk failing (chattr +i on the store), {len(done)}{n}:")
        add(f"  write answered: {', '.join(sorted({d.refused for d in done}))}")
        add(f"  nothing changed: {sum(d.unchanged for d in done)}")
        add(f"  RETAIN_OK false: {sum(d.shown for d in done)}")
        add(f"  control went on: {sum(d.scanning for d in done)}")
        add(f"  Good again once fixed: {sum(d.recovered for d in done)}")
    else:
        add("retain disk failing: not run (chattr +i is not available here)")
    worst = max(e.bump for e in engine) / rate_step
    lost = RUNS - sum(e.writes_present for e in engine)
    sec.goals.append(Goal("engine kill: worst first-output bump", worst, 1.0, "rate steps"))
    sec.goals.append(Goal("engine kill: runs with an acknowledged write lost", lost, 0, "runs"))
    sec.goals.append(Goal("gateway kill: overruns caused", sum(g.new_overruns for g in gateway), 0, ""))


def run() -> Section:
    with tempfile.TemporaryDirectory(prefix="softdcs-bench-faults-") as tmp:
        return asyncio.run(_suite(Path(tmp)))


if __name__ == "__main__":
    for line in run().lines:
        print(line)
