"""Plain parameters of one AWO-DMC loop: what a configuration turns into, what the loop template takes.

Frozen dataclasses of floats, ints and one numpy array, so that the loop template
(:func:`runtime.loop.template.build_loop`) and the blocks never see a pydantic object, and a test
or a study can build a loop without a file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from blocks import modes
from blocks.step_model import FloatArray


@dataclass(frozen=True)
class AwoParams:
    """Parameters of the adaptive layer (ALGORITHM.md §2–3)."""

    enable: bool = True
    a_lo: float = 0.05
    a_hi: float = 5.0
    b_lo: float = 0.1
    b_hi: float = 3.0
    max_step: float = 0.6
    b_enable: bool = False
    n_enable: bool = True
    n_max: int = 60
    converge_tol: float = 0.05
    overshoot_limit: float = 0.05
    guard_overshoot: float = 0.03
    guard_iae: float = 0.15
    window_s: float | None = None
    smooth_n: int = 3
    onset_threshold: float = 0.001
    peak_threshold: float = 0.002
    prominence: float = 0.1
    second_peak_min: float = 0.15
    second_peak_window: float = 0.5
    noise_factor: float = 4.0
    predictive: bool = True
    confirm: bool = True
    replay_tol: float = 0.08


@dataclass(frozen=True)
class LoopParams:
    """Everything one loop needs, as plain values (configs/ turns YAML into this)."""

    ts_s: float
    step_response: FloatArray
    p: int
    m: int
    move_suppression: float = 1.0
    output_weight: float = 1.0
    out_init: float = 0.0
    sp_init: float = math.nan
    pv_lo: float = -math.inf
    pv_hi: float = math.inf
    out_hi_lim: float = math.inf
    out_lo_lim: float = -math.inf
    out_rate_up: float = 0.0
    out_rate_dn: float = 0.0
    sp_hi_lim: float = math.inf
    sp_lo_lim: float = -math.inf
    sp_rate_up: float = 0.0
    sp_rate_dn: float = 0.0
    mode_target: int = modes.AUTO
    awo: AwoParams = field(default_factory=AwoParams)
