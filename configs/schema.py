"""Configuration models: frozen, unknown fields forbidden, units in field names, cross-field checks.

These are the edge of the system: YAML in, plain parameters out (:meth:`LoopConfig.to_params`).
Blocks never see a pydantic object.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from blocks import modes
from blocks.step_model import FloatArray
from configs import grid, models
from configs.params import AwoParams, LoopParams
from edge.config import Finite, NonNegativeS, PositiveS, Rate, Strict
from plant_sim.config import PlantConfig

INF = math.inf


class FopdtModel(Strict):
    """k·e^{−θs}/(τs+1)."""

    type: Literal["fopdt"]
    k: Finite
    tau_s: PositiveS
    theta_s: NonNegativeS = 0.0

    def step_response(self, ts_s: float, n: int | None, base_dir: Path) -> FloatArray:
        return models.fopdt(self.k, self.tau_s, self.theta_s, ts_s, n)


class SopdtModel(Strict):
    """k·e^{−θs}/((τs+1)(τ₂s+1)); τ₂ = τ when omitted."""

    type: Literal["sopdt"]
    k: Finite
    tau_s: PositiveS
    tau2_s: PositiveS | None = None
    theta_s: NonNegativeS = 0.0

    def step_response(self, ts_s: float, n: int | None, base_dir: Path) -> FloatArray:
        return models.sopdt(self.k, self.tau_s, self.tau2_s, self.theta_s, ts_s, n)


class TfModel(Strict):
    """num(s)/den(s)·e^{−θs}, coefficients in descending powers of s."""

    type: Literal["tf"]
    num: list[Finite] = Field(min_length=1)
    den: list[Finite] = Field(min_length=1)
    theta_s: NonNegativeS = 0.0

    @model_validator(mode="after")
    def _proper(self) -> TfModel:
        if self.den[0] == 0.0:
            raise ValueError("expected a non-zero leading coefficient in den")
        if len(self.num) > len(self.den):
            raise ValueError(
                f"expected a proper transfer function, got num of order {len(self.num) - 1}"
                f" > den of order {len(self.den) - 1}"
            )
        return self

    def step_response(self, ts_s: float, n: int | None, base_dir: Path) -> FloatArray:
        return models.transfer_function(self.num, self.den, self.theta_s, ts_s, n)


class StepTestModel(Strict):
    """A recorded step test: CSV with columns t_s, y; the step of step_size applied at t_s = 0."""

    type: Literal["step_test"]
    csv: str
    step_size: Finite

    def step_response(self, ts_s: float, n: int | None, base_dir: Path) -> FloatArray:
        return models.step_test(base_dir / self.csv, self.step_size, ts_s, n)


ProcessModel = Annotated[FopdtModel | SopdtModel | TfModel | StepTestModel, Field(discriminator="type")]


class DmcTuning(Strict):
    """Horizons and weights; the reference tuning of the paper is the default."""

    p: int = Field(100, ge=1)
    m: int = Field(10, ge=1)
    move_suppression: PositiveS = 1.0
    output_weight: PositiveS = 1.0
    model_length: int | None = Field(None, ge=1, le=models.MAX_MODEL_LENGTH)


class Limits(Strict):
    """Operator limits: OUT in plant units, rates per second (0 = none)."""

    out_hi_lim: float = INF
    out_lo_lim: float = -INF
    out_rate_up: Rate = 0.0
    out_rate_dn: Rate = 0.0
    sp_hi_lim: float = INF
    sp_lo_lim: float = -INF
    sp_rate_up: Rate = 0.0
    sp_rate_dn: Rate = 0.0

    @field_validator("out_hi_lim", "out_lo_lim", "sp_hi_lim", "sp_lo_lim")
    @classmethod
    def _not_nan(cls, v: float) -> float:
        if math.isnan(v):
            raise ValueError("expected a number or ±.inf, got NaN")
        return v

    @model_validator(mode="after")
    def _ordered(self) -> Limits:
        if not self.out_lo_lim < self.out_hi_lim:
            raise ValueError(f"expected out_lo_lim < out_hi_lim, got {self.out_lo_lim} ≥ {self.out_hi_lim}")
        if not self.sp_lo_lim < self.sp_hi_lim:
            raise ValueError(f"expected sp_lo_lim < sp_hi_lim, got {self.sp_lo_lim} ≥ {self.sp_hi_lim}")
        return self


class AwoConfig(Strict):
    """The adaptive layer (ALGORITHM.md §2–3); defaults are the documented ones."""

    enable: bool = True
    a_lo: PositiveS = 0.05
    a_hi: PositiveS = 5.0
    b_lo: PositiveS = 0.1
    b_hi: PositiveS = 3.0
    max_step: float = Field(0.6, gt=0.0, lt=1.0)
    b_enable: bool = False
    n_enable: bool = True
    n_max: int = Field(60, ge=0, le=1000)
    converge_tol: float = Field(0.05, gt=0.0, lt=1.0)
    overshoot_limit: float = Field(0.05, ge=0.0, le=1.0)
    guard_overshoot: float = Field(0.03, ge=0.0)
    guard_iae: float = Field(0.15, ge=0.0)
    window_s: PositiveS | None = None
    smooth_n: int = Field(3, ge=1, le=20)
    onset_threshold: float = Field(0.001, gt=0.0)
    peak_threshold: float = Field(0.002, gt=0.0)
    prominence: float = Field(0.1, gt=0.0, lt=1.0)
    second_peak_min: float = Field(0.15, gt=0.0, lt=1.0)
    second_peak_window: float = Field(0.5, gt=0.0, le=1.0)
    noise_factor: float = Field(4.0, ge=0.0)
    predictive: bool = True
    confirm: bool = True
    """A staged update waits for the next complete transient to agree."""
    """Try every update on a model of the transient before applying it (blocks.predictive_check)."""
    replay_tol: float = Field(0.08, gt=0.0, le=1.0)

    @model_validator(mode="after")
    def _bounds(self) -> AwoConfig:
        if not self.a_lo <= 1.0 <= self.a_hi:
            raise ValueError(f"expected a_lo ≤ 1 ≤ a_hi, got a_lo={self.a_lo}, a_hi={self.a_hi}")
        if not self.b_lo <= 1.0 <= self.b_hi:
            raise ValueError(f"expected b_lo ≤ 1 ≤ b_hi, got b_lo={self.b_lo}, b_hi={self.b_hi}")
        return self

    def to_params(self) -> AwoParams:
        return AwoParams(**self.model_dump())


class LoopConfig(Strict):
    """One AWO-DMC loop: the DMC's model, tuning, limits and the adaptive layer."""

    tag: str = Field("LOOP", pattern=r"^[A-Za-z][A-Za-z0-9]*$", max_length=32)
    model: ProcessModel
    dmc: DmcTuning = Field(default_factory=DmcTuning)
    limits: Limits = Field(default_factory=Limits)
    awo: AwoConfig = Field(default_factory=AwoConfig)
    out_init: Finite = 0.0
    sp_init: Finite = 0.0
    pv_range: tuple[Finite, Finite] | None = None
    mode: Literal["AUTO", "MAN"] = "AUTO"

    @model_validator(mode="after")
    def _horizons(self, info: ValidationInfo) -> LoopConfig:
        ctx: dict[str, Any] = info.context or {}
        ts_s = float(ctx.get("scan_period_s", 1.0))
        base = Path(ctx.get("base_dir", "."))
        n = self.model_length(ts_s, base)
        d = self.dmc
        if not d.m <= d.p <= n:
            raise ValueError(f"expected dmc.m ≤ dmc.p ≤ model length N, got m={d.m}, p={d.p}, N={n}")
        if self.pv_range is not None and not self.pv_range[0] < self.pv_range[1]:
            raise ValueError(f"expected pv_range [lo, hi] with lo < hi, got {list(self.pv_range)}")
        return self

    def step_response(self, ts_s: float, base_dir: Path) -> FloatArray:
        """s₁…s_N of the DMC's model at the scan period."""
        return self.model.step_response(ts_s, self.dmc.model_length, base_dir)

    def model_length(self, ts_s: float, base_dir: Path) -> int:
        return int(self.step_response(ts_s, base_dir).size)

    def to_params(self, ts_s: float, base_dir: Path) -> LoopParams:
        """Plain parameters for :func:`runtime.loop.build_loop`."""
        lim = self.limits
        lo, hi = self.pv_range if self.pv_range is not None else (-INF, INF)
        return LoopParams(
            ts_s=ts_s,
            step_response=self.step_response(ts_s, base_dir),
            p=self.dmc.p,
            m=self.dmc.m,
            move_suppression=self.dmc.move_suppression,
            output_weight=self.dmc.output_weight,
            out_init=self.out_init,
            sp_init=self.sp_init,
            pv_lo=lo,
            pv_hi=hi,
            out_hi_lim=lim.out_hi_lim,
            out_lo_lim=lim.out_lo_lim,
            out_rate_up=lim.out_rate_up,
            out_rate_dn=lim.out_rate_dn,
            sp_hi_lim=lim.sp_hi_lim,
            sp_lo_lim=lim.sp_lo_lim,
            sp_rate_up=lim.sp_rate_up,
            sp_rate_dn=lim.sp_rate_dn,
            mode_target=modes.BY_NAME[self.mode],
            awo=self.awo.to_params(),
        )


class SetpointChange(Strict):
    """The operator writes ``sp`` at ``t_s``."""

    t_s: NonNegativeS
    sp: Finite


class PaperResult(Strict):
    """The figures the paper prints for a scenario, for the comparison table."""

    a: float | None = None
    b: float | None = None
    n: int | None = None
    figure: str = ""


class MapGrid(Strict):
    """The robustness map's grid (``softdcs map``), as its flags take it: ``LO:HI:N`` factors on the
    plant's gain and time constant against the model's, dead-time offsets in samples, second-lag
    fractions of τ (0: none), and noise seeds per case. The defaults: a factor of 2 either way on
    gain and time constant, 7 × 7, at the model's dead time."""

    gain: str = "0.5:2:7"
    tau: str = "0.5:2:7"
    theta: str = "0"
    structural: str = "0"
    noise_seeds: int = Field(1, ge=1, le=100)

    @field_validator("gain", "tau")
    @classmethod
    def _factors(cls, v: str) -> str:
        grid.parse_axis(v)
        return v

    @field_validator("theta")
    @classmethod
    def _samples(cls, v: str) -> str:
        grid.parse_axis(v, integer=True, positive=False)
        return v

    @field_validator("structural")
    @classmethod
    def _lags(cls, v: str) -> str:
        grid.parse_fractions(v)
        return v


class ScenarioConfig(Strict):
    """A simulated-time study: one loop against one plant, with a setpoint schedule."""

    scenario: str = Field(pattern=r"^[A-Za-z0-9_\-]+$")
    description: str = ""
    scan_period_s: PositiveS = 1.0
    duration_s: PositiveS
    seed: int = 0
    loop: LoopConfig
    plant: PlantConfig
    setpoints: list[SetpointChange] = Field(min_length=1)
    paper: PaperResult | None = None
    map: MapGrid = Field(default_factory=MapGrid)

    @field_validator("setpoints")
    @classmethod
    def _schedule(cls, v: list[SetpointChange], info: ValidationInfo) -> list[SetpointChange]:
        times = [s.t_s for s in v]
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ValueError(f"expected setpoints in strictly increasing t_s, got {times}")
        duration = info.data.get("duration_s")
        if duration is not None and times and times[-1] >= duration:
            raise ValueError(
                f"expected every setpoint change before duration_s={duration}, got t_s={times[-1]}"
            )
        return v
