"""Faults, live: the plant simulator and the controller as real processes, killed with SIGKILL.

- the engine, in the middle of a transient, started again on the same data directory;
- the retain store's disk made to fail under a running node;
- the plant, in a transient: adaptation frozen, nothing learned from the gap;
- the gateway: a subscribing client reconnects and its values resume.

The harness (processes, free ports, bounded waits) is tests/test_live.py's.
"""

from __future__ import annotations

import contextlib
import os
import random
import shutil
import signal
import subprocess
import time
from typing import Any

import pytest
from asyncua import ua
from test_live import Node, Operator, connect, double, node, operator, until

from blocks.adapt_state import FROZEN
from configs.live import CONTROLLER_NAMESPACE
from runtime.engine.retain import retain_path

__all__ = ["node", "operator"]  # the live harness's fixtures, used here by name

RATE_PER_S = 0.5
"""The loop's output rate limits here: a bump is at most one step of it (1 s process scans)."""

SEED = 20261215


async def _write_all_good(op: Operator, items: list[tuple[str, ua.Variant]]) -> None:
    codes = await op.write(items)
    assert [c.name for c in codes] == ["Good"] * len(items), list(
        zip([p for p, _ in items], codes, strict=True)
    )


async def _wait_gone(pid: int, timeout_s: float) -> None:
    async def gone() -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        return False

    await until(gone, timeout_s, f"process {pid} to exit")


async def _reconnect(node: Node, op: Operator) -> None:
    async def attempt() -> bool:
        try:
            op.client, op.ns = await connect(node.gateway_url, CONTROLLER_NAMESPACE)
        except (OSError, TimeoutError, ua.UaError):
            return False
        return True

    await until(attempt, 30.0, "the restarted controller's gateway")


def _event(node: Node, name: str) -> dict[str, Any]:
    assert node.ctrl is not None
    return next(r for r in node.ctrl.lines if r.get("event") == name)


@pytest.mark.controller_limits(out_rate_up=RATE_PER_S, out_rate_dn=RATE_PER_S)
async def _first_update(operator: Operator) -> None:
    """Until AWO has made an update on sim_a's mismatch. A live transient can also be declined: the
    plant samples on its own clock, not in lockstep with the scan, and on a loaded machine that
    jitter can make y′'s first peak read "too slow" while the loop overshoots — contradictory
    evidence, rightly refused. Then the next setpoint change is learned from (three at most)."""
    for attempt, sp in enumerate((None, 0.0, 1.0)):
        if sp is not None:
            await _write_all_good(operator, [("FIC101/SP", double(sp))])
        declined = await operator.value("FIC101/DECLINED_COUNT")

        async def decided(declined: int = declined) -> tuple[int, int] | None:
            got = (await operator.value("FIC101/UPDATE_COUNT"), await operator.value("FIC101/DECLINED_COUNT"))
            return got if got[0] >= 1 or got[1] > declined else None

        updates, _ = await until(
            decided, 90.0, f"a weight update or a decline (setpoint change {attempt + 1})"
        )
        if updates >= 1:
            return
    raise AssertionError("three transients in a row declined on sim_a's mismatch")


async def test_engine_killed_mid_transient_comes_back_as_it_was(node: Node, operator: Operator) -> None:
    """Every write answered Good before the kill is there after the restart; a, b, n, the frozen
    state and the update count are exactly what they were; the first output is within one rate
    step of the MV the plant held."""
    retained = [
        ("FIC101/SP_HI_ENG", double(4.5)),
        ("FIC101/SP_HI_LIM", double(4.2)),
        ("FIC101/OUT_HI_LIM", double(15.0)),
        ("FIC101/OUT_RATE_UP", double(0.25)),
        ("FIC101/SP", double(1.0)),
    ]
    await _write_all_good(operator, retained)
    await _first_update(operator)
    # Frozen, so that no update can land between reading the weights and the kill (and the latch
    # itself is part of what must survive).
    loop = operator.client.get_node(ua.NodeId.from_string(f"ns={operator.ns};s=CTRL1.FIC101"))
    await loop.call_method(ua.NodeId.from_string(f"ns={operator.ns};s=CTRL1.FIC101.FreezeAdaptation"))

    async def frozen() -> bool:
        return bool(await operator.value("FIC101/ADAPT_STATE") == FROZEN)

    await until(frozen, 10.0, "ADAPT_STATE frozen")
    last = [("FIC101/SP", double(2.0))]
    await _write_all_good(operator, last)
    paths = ["A", "B", "N", "UPDATE_COUNT", "ADAPT_STATE", "ADAPT_REASON"]
    before = {p: await operator.value(f"FIC101/{p}") for p in paths}
    # A random point in the transient's first 20 scans.
    scans = await operator.value("Diagnostics/SCAN_COUNT")
    kill_at = scans + random.Random(SEED).randint(0, 20)
    await until(lambda: _scans_past(operator, kill_at), 10.0, f"scan {kill_at}")
    gateway_pid = await operator.value("Diagnostics/GATEWAY_PID")
    assert node.ctrl is not None and isinstance(gateway_pid, int) and gateway_pid > 1
    os.kill(node.ctrl.proc.pid, signal.SIGKILL)
    node.ctrl.proc.wait(10)
    await operator.client.disconnect()
    await _wait_gone(gateway_pid, 10.0)  # it exits once its engine link is gone

    t0 = time.monotonic()
    node.start_controller({"out_rate_up": RATE_PER_S, "out_rate_dn": RATE_PER_S})
    to_ready_s = time.monotonic() - t0
    await _reconnect(node, operator)
    expected = {p: v.Value for p, v in retained} | {p: v.Value for p, v in last}
    got = {p: await operator.value(p if p != "FIC101/SP" else "FIC101/SP_TARGET") for p in expected}
    assert got == expected
    assert {p: await operator.value(f"FIC101/{p}") for p in paths} == before
    ready, first = _event(node, "engine_ready"), _event(node, "first_scan")
    held = ready["mv_readback"]["FIC101"]
    assert abs(first["out"]["FIC101"] - held) <= RATE_PER_S + 1e-9, (held, first["out"])
    restored = _event(node, "retain_restored")
    assert not restored["first_start"] and restored["restored"] >= len(expected) + 2
    print(f"restart to gateway ready: {to_ready_s:.2f} s; first OUT {first['out']} vs held {held}")


def _chattr(flag: str, *paths: Any) -> bool:
    tool = shutil.which("chattr")
    if tool is None:
        return False
    return subprocess.run([tool, flag, *map(str, paths)], capture_output=True, check=False).returncode == 0


async def test_a_failing_retain_disk_refuses_writes_and_control_goes_on(
    node: Node, operator: Operator
) -> None:
    """The retain file made immutable under the running engine: a write is BadResourceUnavailable
    and changes nothing, RETAIN_OK shows it, the scan goes on; fixed, writes are Good again."""
    path = retain_path(node.tmp / "data")
    files = [path, path.with_name(path.name + "-wal")]
    await _write_all_good(operator, [("FIC101/SP", double(0.5))])

    async def target_at(value: float) -> bool:
        return bool(await operator.value("FIC101/SP_TARGET") == value)

    await until(lambda: target_at(0.5), 5.0, "the first write to take effect")
    if not _chattr("+i", *files):
        pytest.skip("chattr +i is not available here (needs root on ext2/3/4 or similar)")
    try:
        codes = await operator.write([("FIC101/SP", double(1.5))])
        assert [c.name for c in codes] == ["BadResourceUnavailable"]

        async def shown() -> bool:
            return await operator.value("Diagnostics/RETAIN_OK") is False

        await until(shown, 5.0, "RETAIN_OK false")
        assert "Error" in await operator.value("Diagnostics/RETAIN_ERROR")
        scans = await operator.value("Diagnostics/SCAN_COUNT")

        async def scanning() -> bool:
            return bool(await operator.value("Diagnostics/SCAN_COUNT") >= scans + 10)

        await until(scanning, 10.0, "ten more scans with the store failing")
        assert await operator.value("FIC101/SP_TARGET") == 0.5, "the refused write changed nothing"
    finally:
        _chattr("-i", *files)
    await _write_all_good(operator, [("FIC101/SP", double(1.5))])
    await until(lambda: _retain_ok(operator), 5.0, "RETAIN_OK true again")
    await until(lambda: target_at(1.5), 5.0, "the write after the fix to take effect")
    assert node.ctrl is not None
    assert any(r.get("event") == "retain_write_failed" for r in node.ctrl.lines)


async def _retain_ok(op: Operator) -> bool:
    return await op.value("Diagnostics/RETAIN_OK") is True


@pytest.mark.steady_plant
async def test_plant_killed_mid_transient_freezes_and_learns_nothing_from_the_gap(
    node: Node, operator: Operator
) -> None:
    """The plant dies in a transient: adaptation is FROZEN while the PV is Bad, and the transient
    with the gap in it never yields an update, even after the plant is back."""
    count = await operator.value("FIC101/UPDATE_COUNT")
    await _write_all_good(operator, [("FIC101/SP", double(0.3))])
    scans = await operator.value("Diagnostics/SCAN_COUNT")
    await until(lambda: _scans_past(operator, scans + 5), 10.0, "five scans into the transient")
    assert node.plant is not None
    os.kill(node.plant.proc.pid, signal.SIGKILL)
    node.plant.proc.wait(10)

    async def frozen() -> bool:
        return bool(await operator.value("FIC101/ADAPT_STATE") == FROZEN)

    await until(frozen, 5.0, "ADAPT_STATE frozen in the outage")
    held = await operator.value("FIC101/OUT")
    node.start_plant(u0=held)

    async def auto_again() -> bool:
        pv = await operator.read("FIC101/PV")
        return bool(pv.StatusCode.is_good() and await operator.value("FIC101/MODE_BLK/ACTUAL") == 8)

    await until(auto_again, 30.0, "AUTO with a good PV after the plant came back")
    # As long again as sim_a's first update takes after a step (about 20 scans): none comes.
    scans = await operator.value("Diagnostics/SCAN_COUNT")
    await until(lambda: _scans_past(operator, scans + 60), 20.0, "sixty scans after the recovery")
    assert await operator.value("FIC101/UPDATE_COUNT") == count


async def _scans_past(op: Operator, n: int) -> bool:
    v = await op.value("Diagnostics/SCAN_COUNT")
    return isinstance(v, int) and v >= n


class _Values:
    def __init__(self) -> None:
        self.seen: list[Any] = []

    def datachange_notification(self, node: Any, val: Any, data: Any) -> None:
        self.seen.append(val)


async def test_gateway_killed_a_subscriber_reconnects_and_values_resume(
    node: Node, operator: Operator
) -> None:
    """The gateway dies: the engine's scan count goes on with no overrun; a client that reconnects
    and subscribes again gets values that carry on from the engine's count."""
    pid = await operator.value("Diagnostics/GATEWAY_PID")
    overruns = await operator.value("Diagnostics/OVERRUNS")
    assert node.ctrl is not None
    started = [r["pid"] for r in node.ctrl.lines if r.get("event") == "gateway_started"]
    assert isinstance(pid, int) and pid > 1 and pid == started[-1], (pid, started)
    before = _Values()
    sub = await operator.client.create_subscription(50, before)
    count_node = operator.client.get_node(
        ua.NodeId.from_string(f"ns={operator.ns};s=CTRL1.Diagnostics.SCAN_COUNT")
    )
    await sub.subscribe_data_change(count_node)
    await until(lambda: _has(before), 5.0, "a first notification")
    os.kill(pid, signal.SIGKILL)
    with contextlib.suppress(OSError, TimeoutError, ua.UaError, ConnectionError):
        await operator.client.disconnect()
    await _reconnect(node, operator)
    after = _Values()
    sub = await operator.client.create_subscription(50, after)
    count_node = operator.client.get_node(
        ua.NodeId.from_string(f"ns={operator.ns};s=CTRL1.Diagnostics.SCAN_COUNT")
    )
    await sub.subscribe_data_change(count_node)
    # A new gateway may serve the count as Bad (null) until its first scan from the engine.
    await until(lambda: _has(after, 5, counts_only=True), 10.0, "five counts after the reconnect")
    last_before = max(v for v in before.seen if isinstance(v, int))
    counts = [v for v in after.seen if isinstance(v, int)][:5]
    assert counts == sorted(counts) and counts[0] > last_before, (last_before, after.seen)
    assert await operator.value("Diagnostics/OVERRUNS") == overruns


async def _has(values: _Values, n: int = 1, counts_only: bool = False) -> bool:
    seen = [v for v in values.seen if isinstance(v, int)] if counts_only else values.seen
    return len(seen) >= n


@pytest.mark.controller_limits(out_rate_up=RATE_PER_S, out_rate_dn=RATE_PER_S)
async def test_engine_killed_in_man_comes_back_in_man_with_the_operators_out(
    node: Node, operator: Operator
) -> None:
    """MODE_BLK.TARGET = MAN and an OUT written in MAN, both answered Good, then kill -9: the
    restarted loop is in MAN and its output goes to that OUT (rate-limited from the held MV)."""
    await _write_all_good(operator, [("FIC101/MODE_BLK/TARGET", ua.Variant(16, ua.VariantType.Int32))])

    async def in_man() -> bool:
        return bool(await operator.value("FIC101/MODE_BLK/ACTUAL") == 16)

    await until(in_man, 5.0, "MAN")
    out = round(await operator.value("FIC101/OUT") + 1.0, 3)
    await _write_all_good(operator, [("FIC101/OUT", double(out))])
    gateway_pid = await operator.value("Diagnostics/GATEWAY_PID")
    assert node.ctrl is not None and isinstance(gateway_pid, int) and gateway_pid > 1
    os.kill(node.ctrl.proc.pid, signal.SIGKILL)
    node.ctrl.proc.wait(10)
    await operator.client.disconnect()
    await _wait_gone(gateway_pid, 10.0)
    node.start_controller({"out_rate_up": RATE_PER_S, "out_rate_dn": RATE_PER_S})
    await _reconnect(node, operator)
    assert await operator.value("FIC101/MODE_BLK/TARGET") == 16

    async def at_out() -> bool:
        v = await operator.value("FIC101/OUT")
        return isinstance(v, float) and abs(v - out) < 1e-9

    await until(at_out, 10.0, f"OUT back at the operator's {out}")
    assert await operator.value("FIC101/MODE_BLK/ACTUAL") == 16
    ready, first = _event(node, "engine_ready"), _event(node, "first_scan")
    assert abs(first["out"]["FIC101"] - ready["mv_readback"]["FIC101"]) <= RATE_PER_S + 1e-9
