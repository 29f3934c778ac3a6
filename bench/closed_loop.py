"""Closed-loop throughput in simulated time: ``run_scenario`` on sim_a against a plain numpy loop.

softdcs is timed as a whole :func:`runtime.sim.run_scenario` call (what a study pays per run), and its
construction — loop parameters, :func:`runtime.loop.build_loop`, :func:`runtime.graph.compile_graph`,
:class:`runtime.executor.Executor` and the plant simulator — is timed on its own, so the report also
gives the scan loop alone as the difference of the two medians.

The baseline is the same control law written as one plain per-sample loop: the DMC's free response
shifted with ``np.roll`` and advanced by the applied move, the first row of the gain times the
predicted error, and a FOPDT plant with its dead time in a Python list. No executor, no blocks, no
modes, no adaptation: what plain DMC costs in numpy when nothing else is asked of it. Before timing,
the baseline is checked against softdcs's plain DMC on the noise-free plant (same trajectory to
rounding), so the two compute the same thing.

AWO-DMC is timed twice in the same run: as shipped, and without the predictive check (the update
gate's consistency test only, no confirmation: the gate as it was before the check). The check runs
at update points only; its own time — every :meth:`PredictiveCheck.judge` and ``identify`` call in
one run, timed around the call, and within it the FOPDT fits and the closed-loop simulations — is
reported separately, and the per-scan cost is given with that time taken out, so a per-scan cost
the check added would show.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path

import numpy as np

from bench.timing import Goal, Section, ms, time_calls
from blocks.predictive_check import PredictiveCheck
from blocks.step_model import FloatArray
from blocks.transient_fit import FopdtFitter
from configs.load import load_scenario
from configs.schema import ScenarioConfig
from plant_sim import PlantSimulator
from plant_sim.config import FopdtPlant
from runtime.graph.executor import Executor
from runtime.graph.spec import compile_graph
from runtime.loop.qp import daqp_solver
from runtime.loop.template import build_loop
from runtime.studies.sim import run_scenario

SCENARIO = Path(__file__).resolve().parent.parent / "configs" / "paper" / "sim_a.yaml"
REPEAT = 7
GOAL_MS = 30.0


def plain_dmc(cfg: ScenarioConfig, step: FloatArray, *, noise: bool = True) -> tuple[FloatArray, FloatArray]:
    """The baseline: plain DMC on the scenario's FOPDT plant, one Python iteration per sample.

    Same conventions as :func:`runtime.sim.run_scenario`: at sample k the controller reads
    y(k) = x(k) + offset + disturbance + noise, computes u(k) = u(k−1) + K₁·e, and the plant advances
    with u(k) + actuator noise delayed by θ/Ts samples. Returns (pv, u) per sample.
    """
    model = cfg.plant.model
    if not isinstance(model, FopdtPlant):
        raise ValueError(f"the baseline simulates a FOPDT plant, got {type(model).__name__}")
    ts = cfg.scan_period_s
    n = round(cfg.duration_s / ts)
    tuning = cfg.loop.dmc
    p, m = tuning.p, tuning.m
    g = np.zeros((p, m))
    for j in range(m):
        g[j:, j] = step[: p - j]
    gtq = tuning.output_weight * g.T
    k1 = np.linalg.solve(gtq @ g + tuning.move_suppression * np.eye(m), gtq)[0]
    s_ext = np.append(step, step[-1])

    a = math.exp(-ts / model.tau_s)
    b = model.k * (1.0 - a)
    u = cfg.loop.out_init
    x = model.k * u
    delay = [u] * round(model.theta_s / ts)
    rng = np.random.default_rng(cfg.seed)
    meas = rng.standard_normal(n) * (cfg.plant.measurement_noise_std if noise else 0.0)
    act = rng.standard_normal(n) * (cfg.plant.actuator_noise_std if noise else 0.0)
    steps = [(round(d.t_s / ts), d.magnitude) for d in cfg.plant.disturbances if d.type == "step"]
    schedule = {round(s.t_s / ts): s.sp for s in cfg.setpoints}

    sp = cfg.loop.sp_init
    free: FloatArray | None = None
    pv_out = np.empty(n)
    u_out = np.empty(n)
    for k in range(n):
        sp = schedule.get(k, sp)
        dist = 0.0
        for k_step, magnitude in steps:
            if k >= k_step:
                dist += magnitude
        y = x + cfg.plant.y_offset + dist + meas[k]
        if free is None:
            free = np.full(s_ext.size, y)
        bias = y - free[0]
        e = (sp - bias) - free[1 : p + 1]
        du = float(k1 @ e)
        u += du
        free = np.roll(free, -1)
        free[-1] = free[-2]
        free += s_ext * du
        delay.append(u + act[k])
        x = a * x + b * delay.pop(0)
        pv_out[k] = y
        u_out[k] = u
    return pv_out, u_out


def construct(cfg: ScenarioConfig, base_dir: Path, *, adapt: bool) -> tuple[Executor, PlantSimulator]:
    """What :func:`run_scenario` builds before its first scan: the executor and the plant."""
    ts = cfg.scan_period_s
    lp = cfg.loop.to_params(ts, base_dir)
    if not adapt:
        lp = dataclasses.replace(lp, awo=dataclasses.replace(lp.awo, enable=False))
    ex = Executor(compile_graph(build_loop(cfg.loop.tag, lp, daqp_solver).spec))
    plant = cfg.plant.build(ts, cfg.loop.out_init, cfg.seed)
    return ex, plant


def check_baseline(cfg: ScenarioConfig, base_dir: Path, step: FloatArray) -> float:
    """max |Δu| between the baseline and softdcs's plain DMC on the noise-free plant."""
    quiet = cfg.model_copy(
        update={
            "plant": cfg.plant.model_copy(update={"measurement_noise_std": 0.0, "actuator_noise_std": 0.0})
        }
    )
    ref = run_scenario(quiet, base_dir, adapt=False)
    _, u = plain_dmc(quiet, step, noise=False)
    return float(np.max(np.abs(ref.trend["mv"] - u)))


def _row(label: str, n: int, median: float, low: float | None, base: float | None = None) -> str:
    """One line: label, median and min time, samples/s (if n), ratio to the baseline (if given)."""
    text = f"{label:<36}{ms(median)}{ms(low) if low is not None else '':>11}"
    if n:
        text += f"{n / median * 1e9:>12,.0f}"
    if base is not None:
        text += f"  ×{median / base:4.1f} baseline"
    return text


def without_check(cfg: ScenarioConfig) -> ScenarioConfig:
    """The scenario with the predictive check (and the confirmation it enables) off."""
    awo = cfg.loop.awo.model_copy(update={"predictive": False, "confirm": False})
    return cfg.model_copy(update={"loop": cfg.loop.model_copy(update={"awo": awo})})


@contextmanager
def timed_check() -> Iterator[dict[str, list[int]]]:
    """Durations (ns) while inside: every PredictiveCheck.judge / identify call, outermost only
    ("check"), and within them every fit ("fit") and closed-loop simulation ("simulate")."""
    spent: dict[str, list[int]] = {"check": [], "fit": [], "simulate": []}
    depth = [0]
    methods = {
        "judge": (PredictiveCheck, "check"),
        "identify": (PredictiveCheck, "check"),
        "_simulate": (PredictiveCheck, "simulate"),
        "fit": (FopdtFitter, "fit"),
    }
    originals = {name: getattr(owner, name) for name, (owner, _) in methods.items()}

    def wrap(fn: Callable[..., object], key: str) -> Callable[..., object]:
        outer = key == "check"

        def timed(*args: object, **kwargs: object) -> object:
            depth[0] += outer
            t0 = time.perf_counter_ns()
            try:
                return fn(*args, **kwargs)
            finally:
                depth[0] -= outer
                if not outer or depth[0] == 0:
                    spent[key].append(time.perf_counter_ns() - t0)

        return timed

    for name, (owner, key) in methods.items():
        setattr(owner, name, wrap(originals[name], key))
    try:
        yield spent
    finally:
        for name, (owner, _) in methods.items():
            setattr(owner, name, originals[name])


def check_cost(cfg: ScenarioConfig, base_dir: Path) -> dict[str, list[int]]:
    """The check's durations (as :func:`timed_check`) in one AWO-DMC run: the run of median
    total check time of REPEAT."""
    runs = []
    for _ in range(REPEAT):
        with timed_check() as spent:
            run_scenario(cfg, base_dir, adapt=True)
        runs.append(spent)
    runs.sort(key=lambda spent: sum(spent["check"]))
    return runs[len(runs) // 2]


def run() -> Section:
    """Time both variants, their construction and the baseline; one :class:`Section`."""
    cfg = load_scenario(SCENARIO)
    base_dir = SCENARIO.parent
    n = round(cfg.duration_s / cfg.scan_period_s)
    step = cfg.loop.to_params(cfg.scan_period_s, base_dir).step_response
    sec = Section(f"closed loop: {SCENARIO.name}, {n} samples, median (min) of {REPEAT} runs")

    agree = check_baseline(cfg, base_dir, step)
    sec.add(f"baseline check (noise-free, vs softdcs plain DMC): max |Δu| = {agree:.1e}")

    base = time_calls(partial(plain_dmc, cfg, step), REPEAT)
    sec.add(f"{'':<36}{'median':>11}{'min':>11}{'samples/s':>12}")
    sec.add(_row("baseline: plain numpy loop", n, base.median, base.min))
    goal_ns = 0.0
    for label, adapt in (("plain DMC", False), ("AWO-DMC", True)):
        whole = time_calls(partial(run_scenario, cfg, base_dir, adapt=adapt), REPEAT)
        build = time_calls(partial(construct, cfg, base_dir, adapt=adapt), REPEAT)
        scans = max(whole.median - build.median, 1.0)
        sec.add(_row(f"softdcs {label}: run_scenario", n, whole.median, whole.min, base.median))
        sec.add(_row("  of which construction", 0, build.median, build.min))
        sec.add(_row("  scans only (difference of medians)", n, scans, None, base.median))
        if adapt:
            goal_ns = whole.median
    before = without_check(cfg)
    whole_off = time_calls(partial(run_scenario, before, base_dir, adapt=True), REPEAT)
    build_off = time_calls(partial(construct, before, base_dir, adapt=True), REPEAT)
    sec.add(_row("AWO-DMC without the predictive check", n, whole_off.median, whole_off.min, base.median))
    cost = check_cost(cfg, base_dir)
    spent = float(sum(cost["check"]))
    sec.add(
        f"predictive check in one AWO-DMC run: {len(cost['check'])} calls, {ms(spent).strip()} in all,"
        f" largest {ms(max(cost['check'], default=0)).strip()}"
    )
    sec.add(
        f"  of which {len(cost['fit'])} FOPDT fits {ms(sum(cost['fit'])).strip()},"
        f" {len(cost['simulate'])} closed-loop simulations {ms(sum(cost['simulate'])).strip()}"
    )
    build_on = time_calls(partial(construct, cfg, base_dir, adapt=True), REPEAT)
    per_on = (goal_ns - build_on.median - spent) / n
    per_off = (whole_off.median - build_off.median) / n
    sec.add(
        f"per scan without the check's own time: {per_on / 1e3:.2f} µs with it, {per_off / 1e3:.2f} µs"
        f" without it (×{per_on / per_off:.2f})"
    )
    sec.goals.append(Goal(f"AWO-DMC {n}-sample run_scenario, median", goal_ns / 1e6, GOAL_MS, "ms"))
    return sec
