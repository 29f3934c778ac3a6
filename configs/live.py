"""Configuration of the live processes: the controller (engine + gateway) and the plant simulator.

::

    controller.yaml                          plant.yaml
    ───────────────                          ──────────
    controller: CTRL1                        endpoint: opc.tcp://127.0.0.1:4841/plant/
    scan_period_s: 1.0                       sample_time_s: 1.0
    time_scale: 1.0                          time_scale: 1.0
    loops: [LoopConfig + io]  ─── OPC UA ──► units: [{tag, plant: PlantConfig, ...}]
    plant: {endpoint, timeout_s, ...}
    gateway: {endpoint, engine_port, ...}

Time scale: both processes run ``time_scale`` times faster than the wall clock (a 1 s scan at 20×
is a 50 ms wall-clock period), so a demo or a test covers minutes of process time in seconds.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from configs.schema import Finite, LoopConfig, PlantConfig, PositiveS, Strict

PLANT_NAMESPACE = "urn:softdcs:plant"
CONTROLLER_NAMESPACE = "urn:softdcs:controller"

Identifier = Field(pattern=r"^[A-Za-z][A-Za-z0-9_]*$", max_length=32)


class LoopIo(Strict):
    """Where a loop's PV and MV live on the plant's OPC UA server."""

    pv_node: str = Field(
        min_length=1, description="NodeId of the PV in plant.namespace_uri, e.g. 's=FIC101.PV'"
    )
    mv_node: str = Field(min_length=1, description="NodeId of the MV")
    mv_range: tuple[Finite, Finite] = (0.0, 100.0)

    @model_validator(mode="after")
    def _range(self) -> LoopIo:
        if not self.mv_range[0] < self.mv_range[1]:
            raise ValueError(f"expected mv_range [lo, hi] with lo < hi, got {list(self.mv_range)}")
        return self


class LiveLoop(LoopConfig):
    """A loop of the controller: the scenario loop plus its I/O and engineering units."""

    io: LoopIo
    pv_unit: str = Field("", max_length=16)
    out_unit: str = Field("%", max_length=16)


class PlantLink(Strict):
    """The engine's OPC UA client to the plant."""

    endpoint: str = Field(pattern=r"^opc\.tcp://")
    namespace_uri: str = PLANT_NAMESPACE
    timeout_s: PositiveS | None = Field(
        None, description="per request; default half the wall-clock scan period"
    )
    failures_before_down: int = Field(3, ge=1, description="consecutive timeouts that count as a lost link")
    reconnect_min_s: PositiveS = 0.2
    reconnect_max_s: PositiveS = 5.0
    lockstep_node: str | None = Field(None, description="NodeId of the plant's step counter (lockstep mode)")


class GatewayConfig(Strict):
    """The OPC UA server operators connect to (its own process)."""

    enable: bool = True
    endpoint: str = Field("opc.tcp://127.0.0.1:4840/softdcs/", pattern=r"^opc\.tcp://")
    engine_host: str = "127.0.0.1"
    engine_port: int = Field(4850, ge=0, le=65535)
    restart_min_s: PositiveS = 0.5
    restart_max_s: PositiveS = 10.0


class ControllerConfig(Strict):
    """``softdcs run CONFIG``: one controller node."""

    controller: str = Identifier
    scan_period_s: PositiveS = 1.0
    time_scale: float = Field(1.0, gt=0.0, le=1000.0)
    watchdog_overruns: int = Field(5, ge=1)
    loops: list[LiveLoop] = Field(min_length=1)
    plant: PlantLink
    gateway: GatewayConfig = Field(default_factory=GatewayConfig)

    @field_validator("loops")
    @classmethod
    def _unique_tags(cls, v: list[LiveLoop]) -> list[LiveLoop]:
        tags = [lp.tag for lp in v]
        dup = sorted({t for t in tags if tags.count(t) > 1})
        if dup:
            raise ValueError(f"expected unique loop tags, got duplicates {dup}")
        return v

    @model_validator(mode="after")
    def _timeout(self) -> ControllerConfig:
        wall = self.scan_period_s / self.time_scale
        if self.plant.timeout_s is not None and not self.plant.timeout_s < wall:
            raise ValueError(
                f"expected plant.timeout_s below the wall-clock scan period {wall:g} s,"
                f" got {self.plant.timeout_s}"
            )
        return self

    @property
    def wall_period_s(self) -> float:
        """The scan period on the wall clock."""
        return self.scan_period_s / self.time_scale

    @property
    def plant_timeout_s(self) -> float:
        """The plant I/O timeout per request: configured, or half the wall-clock period."""
        return self.plant.timeout_s if self.plant.timeout_s is not None else 0.5 * self.wall_period_s


class PlantUnit(Strict):
    """One simulated plant unit (one PV, one MV) served by the plant simulator."""

    tag: str = Identifier
    plant: PlantConfig
    u0: Finite = 0.0
    pv_range: tuple[Finite, Finite] = (-100.0, 100.0)
    mv_range: tuple[Finite, Finite] = (0.0, 100.0)
    pv_unit: str = Field("", max_length=16)
    mv_unit: str = Field("%", max_length=16)

    @model_validator(mode="after")
    def _ranges(self) -> PlantUnit:
        for name, r in (("pv_range", self.pv_range), ("mv_range", self.mv_range)):
            if not r[0] < r[1]:
                raise ValueError(f"expected {name} [lo, hi] with lo < hi, got {list(r)}")
        if not self.mv_range[0] <= self.u0 <= self.mv_range[1]:
            raise ValueError(f"expected u0 inside mv_range {list(self.mv_range)}, got {self.u0}")
        return self


class PlantServerConfig(Strict):
    """``softdcs plant CONFIG``: the field device."""

    endpoint: str = Field("opc.tcp://127.0.0.1:4841/plant/", pattern=r"^opc\.tcp://")
    namespace_uri: str = PLANT_NAMESPACE
    sample_time_s: PositiveS = 1.0
    time_scale: float = Field(1.0, gt=0.0, le=1000.0)
    mode: Literal["realtime", "lockstep"] = "realtime"
    seed: int = 0
    units: list[PlantUnit] = Field(min_length=1)

    @field_validator("units")
    @classmethod
    def _unique(cls, v: list[PlantUnit], info: ValidationInfo) -> list[PlantUnit]:
        tags = [u.tag for u in v]
        if len(set(tags)) != len(tags):
            raise ValueError(f"expected unique unit tags, got {tags}")
        return v
