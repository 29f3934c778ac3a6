"""The scan engine against in-memory twins of the clock and the plant: no sockets, no sleeping."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import pytest
from structlog.testing import capture_logs

from blocks import modes, status
from blocks.weight_updater import DECLINED, FROZEN, R_CONTRADICTORY
from plant_sim import Fopdt, PlantSimulator, Sopdt
from runtime.engine.clock import ManualClock
from runtime.engine.plant_io import MemoryPlantIO

if TYPE_CHECKING:
    from conftest import Controller

Setup = Callable[..., "Controller"]


class SlowPlant(MemoryPlantIO):
    """The shipped in-memory twin, plus scans that take longer than they should on purpose."""

    def __init__(self, clock: ManualClock) -> None:
        # The model's own dynamics: a stable loop, so any movement after a fault is the fault's.
        super().__init__({"FIC101": PlantSimulator(Fopdt(2.0, 60.0, 10.0), 1.0)})
        self.clock = clock
        self.work: dict[int, float] = {}  # scan index → extra seconds that scan's read takes

    async def read(self) -> dict[str, tuple[float, int]]:
        self.clock.advance(self.work.get(self.reads, 0.0))
        return await super().read()


@pytest.fixture
def setup(make_controller: Setup) -> Setup:
    """The controller of controller_sim_a.yaml (with overrides) against a :class:`SlowPlant`."""
    return lambda **cfg_overrides: make_controller(SlowPlant, **cfg_overrides)


def test_scans_at_the_period_on_absolute_deadlines(setup: Setup) -> None:
    """Every scan sleeps to the next deadline: n scans of a 1 s period take n s, no overruns."""
    rig = setup()
    start = rig.clock.t
    scans = 20
    rig.run(scans)
    assert rig.engine.stats.scans == scans
    assert rig.published == list(range(1, scans + 1))
    assert rig.engine.stats.overruns == 0
    # After the last scan it sleeps to the next deadline.
    assert rig.clock.t - start == pytest.approx(scans * rig.cfg.scan_period_s)
    assert len(rig.plant.written) == scans


def test_missed_cycles_are_skipped_not_caught_up(setup: Setup) -> None:
    """A scan that takes 2.5 periods misses cycles: they are counted and the next scan is on the grid."""
    rig = setup()
    start = rig.clock.t
    rig.plant.work[3] = 2.5
    rig.run(6)
    # The 4th scan starts at start+3 and ends at start+5.5: deadlines start+4 and start+5 are missed.
    assert rig.engine.stats.overruns == 2
    # No burst: the next scans run at start+6 and start+7, on the original grid.
    assert rig.clock.t == pytest.approx(start + 8.0)
    assert rig.engine.stats.scans == 6
    assert max(rig.engine.stats.lateness) == pytest.approx(0.0)


def test_watchdog_puts_loops_in_man_after_consecutive_overruns(setup: Setup) -> None:
    """After watchdog_overruns consecutive overruns the target mode is MAN and OUT is held."""
    trip = 3
    rig = setup(watchdog_overruns=trip)
    rig.run(40)
    assert rig.loop.signal("mode_actual") == modes.AUTO
    for k in range(40, 40 + trip):
        rig.plant.work[k] = 1.5 * rig.cfg.scan_period_s  # each of these scans overruns
    rig.run(trip)
    assert rig.engine.stats.watchdog_trips == 1
    rig.run(1)
    assert rig.loop.param("mode_target") == modes.MAN
    assert rig.loop.signal("mode_actual") == modes.MAN
    held = rig.loop.signal("out")
    rig.run(5)
    assert rig.loop.signal("out") == held


def test_lost_plant_link_shows_bad_pv_and_iman_with_out_held_within_one_scan(setup: Setup) -> None:
    """Link down: the next scan has PV BadNoCommunication, the loop in IMAN (output path broken,
    not merely a bad PV), OUT held and adaptation frozen."""
    rig = setup()
    rig.run(5)
    rig.submit("sp_target", 1.0)
    rig.run(60)
    before = rig.loop.signal("out")
    rig.plant.link_up = False
    rig.run(1)
    assert rig.loop.signal("pv_status") == status.BAD_NO_COMMUNICATION
    assert rig.loop.signal("mode_actual") == modes.IMAN
    assert rig.loop.signal("out") == before
    assert rig.loop.signal("adapt_state") == FROZEN
    rig.run(10)
    assert rig.loop.signal("mode_actual") == modes.IMAN
    assert rig.loop.signal("out") == before


def test_recovery_is_bumpless_and_returns_to_the_target_mode(setup: Setup) -> None:
    """Link back: the loop returns to AUTO and OUT moves on from the held value by at most one
    rate step (OUT_RATE_UP/DN × the scan period)."""
    rate = 0.05
    rig = setup(**{"loops.0.limits.out_rate_up": rate, "loops.0.limits.out_rate_dn": rate})
    rig.submit("sp_target", 1.0)
    rig.run(300)
    held = rig.loop.signal("out")
    rig.plant.link_up = False
    rig.run(20)
    assert rig.loop.signal("out") == held
    rig.plant.link_up = True
    rig.run(1)  # the read is back, but the last write failed: still IMAN, OUT held
    assert rig.loop.signal("mode_actual") == modes.IMAN
    assert rig.loop.signal("out") == held
    rig.run(1)  # the write went through: AUTO, and OUT moves on from where it was held
    assert rig.loop.signal("mode_actual") == modes.AUTO
    step = rate * rig.cfg.scan_period_s
    assert abs(rig.loop.signal("out") - held) <= step + 1e-12


def test_failed_writes_put_the_loop_in_iman(setup: Setup) -> None:
    """The MV write failing (output path broken) gives IMAN with OUT held; PV still Good."""
    rig = setup()
    rig.run(5)
    rig.plant.write_ok = False
    rig.run(1)  # the failed write's status reaches the loop at the next scan
    held = rig.loop.signal("out")
    rig.run(1)
    assert rig.loop.signal("mode_actual") == modes.IMAN
    assert rig.loop.signal("pv_status") == status.GOOD
    assert rig.loop.signal("out") == held


def test_diagnostics_tags_read_the_engine(setup: Setup) -> None:
    """The Diagnostics tags show the engine's counters and the gateway link's state."""
    rig = setup()
    scans = 7
    rig.run(scans)

    def rows() -> dict[str, Any]:
        return {rig.table.tags[i].info.path: v for i, v, _ in rig.table.snapshot()}

    first = rows()
    assert first["Diagnostics/SCAN_COUNT"] == scans
    assert first["Diagnostics/OVERRUNS"] == 0
    assert first["Diagnostics/SCAN_PERIOD_S"] == rig.cfg.scan_period_s
    assert first["Diagnostics/PLANT_LINK"] is True
    assert first["Diagnostics/LATENESS_MAX_MS"] == 0.0
    assert first["Diagnostics/GATEWAY_LINK"] is False
    rig.link.connected, rig.link.gateway_pid = True, 4321
    second = rows()
    assert (second["Diagnostics/GATEWAY_LINK"], second["Diagnostics/GATEWAY_PID"]) == (True, 4321)


def test_mv_write_is_answered_before_the_next_read_and_before_run_returns(setup: Setup) -> None:
    """The write is not waited for inside its scan, yet the plant sees write k before read k+1."""
    rig = setup()
    plant = rig.plant
    calls: list[str] = []
    read, write = plant.read, plant.write

    async def traced_read() -> dict[str, tuple[float, int]]:
        calls.append("read")
        return await read()

    async def traced_write(values: Mapping[str, float]) -> dict[str, int]:
        calls.append("write")
        # The answer arrives on a later turn of the event loop, as a real one does.
        answer = asyncio.get_running_loop().create_future()
        asyncio.get_running_loop().call_soon(answer.set_result, None)
        await answer
        result = await write(values)
        calls.append("answered")
        return result

    plant.read, plant.write = traced_read, traced_write  # type: ignore[method-assign]
    scans = 6
    rig.run(scans)
    assert calls == ["read", "write", "answered"] * scans
    assert len(plant.written) == scans
    assert len(rig.engine.stats.write_time) == scans


def _second_order_plant(clock: ManualClock) -> MemoryPlantIO:
    """FIC101's model is 2·e^-10s/(60s+1); the plant is second order with a short dead time."""
    return MemoryPlantIO({"FIC101": PlantSimulator(Sopdt(2.0, 30.0, None, 3.0), 1.0)})


def test_a_declined_update_and_the_identified_model_show_as_tags_and_events(
    make_controller: Callable[..., Any],
) -> None:
    """Live, through the engine and the tag table: a structural mismatch's update is declined
    (ADAPT_STATE declined, ADAPT_REASON, DECLINED_COUNT, one adapt_declined event per decline) and
    each complete transient's identified model is on MODEL_* with a model_identified event."""
    rig = make_controller(_second_order_plant)
    rig.run(2)
    with capture_logs() as logs:
        for sp in (1.0, 0.0):
            rig.submit("sp_target", sp)
            rig.run(400)
    tags = {rig.table.tags[i].info.path: v for i, v, _ in rig.table.snapshot()}
    declined = [e for e in logs if e["event"] == "adapt_declined"]
    identified = [e for e in logs if e["event"] == "model_identified"]
    assert tags["FIC101/ADAPT_STATE"] == DECLINED
    assert tags["FIC101/ADAPT_REASON"] == R_CONTRADICTORY
    assert tags["FIC101/DECLINED_COUNT"] == len(declined) == 2
    assert all("raise the loop gain" in e["reason"] for e in declined)
    assert (tags["FIC101/A"], tags["FIC101/N"], tags["FIC101/UPDATE_COUNT"]) == (1.0, 0, 0)
    assert len(identified) == 2
    last = identified[-1]
    assert (tags["FIC101/MODEL_K"], tags["FIC101/MODEL_TAU"], tags["FIC101/MODEL_THETA"]) == (
        last["k"],
        last["tau_s"],
        last["theta_s"],
    )
    # A FOPDT fitted to the second-order plant: its gain, and a dead time that absorbs the first lag.
    assert last["k"] == pytest.approx(2.0, rel=0.1)
    assert 3.0 < last["theta_s"] < 30.0
    assert 0.0 < tags["FIC101/MODEL_NRMSE"] < 0.25
