"""The robustness map: AWO-DMC against plain DMC over a grid of plant–model mismatch.

Before an engineer lets AWO-DMC touch a loop, the question is where, over the mismatch that cannot
be ruled out, it helps, does nothing, or could harm. A case is the scenario with its true plant
replaced by the DMC's own model (a FOPDT or a SOPDT) scaled: gain × ``gain``, time constant ×
``tau``, dead time + ``theta`` samples, and optionally a second lag of ``structural`` × the time
constant (a higher-order plant behind the model). Each case runs plain DMC and AWO-DMC on the
scenario's setpoint schedule, noise and disturbances, with each of ``noise_seeds`` seeds.

Each case is classified by its two runs (:data:`VERDICTS`):

- ``unstable`` both ways; ``stabilised``: plain DMC unstable, AWO-DMC stable;
- ``harmed``: plain DMC stable and AWO-DMC unstable, or a transient that breaks the do-no-harm goal
  (:func:`runtime.studies.goal.harms`);
- ``improved``: plain DMC stable, no harm, and AWO's IAE at most 95 % of plain DMC's;
- ``unchanged``: the rest.

The cases run in chunks on a process pool over the local cores, or on a dask.distributed cluster
(:func:`run_map` with ``dask_address``); each case is a pure function of the scenario and its
factors, so the table is the same wherever it ran.
"""

from __future__ import annotations

import importlib
import itertools
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from configs.grid import parse_axis, parse_fractions
from configs.schema import FopdtModel, ScenarioConfig, SopdtModel
from plant_sim.config import FopdtPlant, SopdtPlant
from runtime.graph.threads import single_threaded_blas
from runtime.studies import analysis
from runtime.studies.goal import harms
from runtime.studies.sim import SimResult, run_batch, run_scenario


class GridError(ValueError):
    """A grid that cannot be run, naming the flag or field it came from (the CLI reports it as a
    configuration error)."""


VERDICTS = ("stabilised", "improved", "unchanged", "harmed", "unstable")
IMPROVED_IAE = 0.95
CHUNK = 8
"""Cases per task run case by case: enough to amortise a task's overhead, few enough to balance
the workers."""
BATCH = 500
"""Most cases per task run as one batch. A scan's Python and numpy call overhead does not grow
with the batch (the peak detector's vector path: 2.0 µs a case-sample at 250 cases, 0.66 at 1000,
0.39 at 4000), while the trends it keeps do (90 MB a run at 500 cases)."""


@dataclass(frozen=True)
class Grid:
    """The mismatch axes: factors on gain and time constant, dead-time offsets in samples,
    second-lag fractions (0: none), and how many noise seeds per case."""

    gain: tuple[float, ...] = tuple(np.round(np.geomspace(0.5, 2.0, 7), 6))
    tau: tuple[float, ...] = tuple(np.round(np.geomspace(0.5, 2.0, 7), 6))
    theta: tuple[int, ...] = (0,)
    structural: tuple[float, ...] = (0.0,)
    noise_seeds: int = 1

    def cases(self) -> list[Case]:
        return [
            Case(i, g, t, d, s, seed)
            for i, (g, t, d, s, seed) in enumerate(
                itertools.product(self.gain, self.tau, self.theta, self.structural, range(self.noise_seeds))
            )
        ]


@dataclass(frozen=True)
class Case:
    index: int
    gain: float
    tau: float
    theta: int
    structural: float
    seed: int


def axes(
    gain: str, tau: str, theta: str, structural: str, noise_seeds: int, *, names: tuple[str, ...]
) -> Grid:
    """A :class:`Grid` from the axes as text (:mod:`configs.grid`); ``names`` are what the five are
    called where they came from (flags or config fields), for the error."""

    def read(i: int, parse: Callable[[], Any]) -> Any:
        try:
            return parse()
        except ValueError as e:
            raise GridError(f"{names[i]}: {e}") from None

    if noise_seeds < 1:
        raise GridError(f"{names[4]}: expected at least 1, got {noise_seeds}")
    return Grid(
        read(0, lambda: parse_axis(gain)),
        read(1, lambda: parse_axis(tau)),
        read(2, lambda: parse_axis(theta, integer=True, positive=False)),
        read(3, lambda: parse_fractions(structural)),
        noise_seeds,
    )


def case_config(cfg: ScenarioConfig, case: Case) -> ScenarioConfig:
    """The scenario with its plant replaced by the model scaled as ``case`` says."""
    model = cfg.loop.model
    ts = cfg.scan_period_s
    if isinstance(model, FopdtModel):
        k, tau, tau2, theta = model.k, model.tau_s, None, model.theta_s
    elif isinstance(model, SopdtModel):
        k, tau, tau2, theta = model.k, model.tau_s, model.tau2_s, model.theta_s
    else:
        raise GridError(
            f"{cfg.scenario}: loop.model: expected a fopdt or sopdt model to vary the plant around,"
            f" got {model.type}"
        )
    theta_case = theta + case.theta * ts
    if theta_case < 0.0:
        raise GridError(
            f"theta: {case.theta} samples makes the plant's dead time negative ({theta_case:g} s)"
        )
    kw = {"k": k * case.gain, "theta_s": theta_case}
    if case.structural > 0.0 or tau2 is not None:
        t1 = tau * case.tau
        t2 = (tau2 * case.tau if tau2 is not None else t1) if case.structural == 0.0 else t1 * case.structural
        plant_model: FopdtPlant | SopdtPlant = SopdtPlant(type="sopdt", tau_s=t1, tau2_s=t2, **kw)
    else:
        plant_model = FopdtPlant(type="fopdt", tau_s=tau * case.tau, **kw)
    plant = cfg.plant.model_copy(update={"model": plant_model})
    return cfg.model_copy(update={"plant": plant, "seed": cfg.seed + case.seed})


def run_case(cfg: ScenarioConfig, base_dir: Path, case: Case) -> dict[str, Any]:
    """One row of the table: both runs of ``case``, their metrics and the verdict (case by case)."""
    c = case_config(cfg, case)
    awo = run_scenario(c, base_dir, adapt=True)
    dmc = run_scenario(c, base_dir, adapt=False)
    return _row(c, case, awo, dmc)


def run_cases(cfg: ScenarioConfig, base_dir: Path, cases: Sequence[Case]) -> list[dict[str, Any]]:
    """:func:`run_case` for each of ``cases``, the runs in lockstep as two batches
    (:func:`runtime.studies.sim.run_batch`): the same rows."""
    configs = [case_config(cfg, c) for c in cases]
    awo = run_batch(configs, base_dir, adapt=True)
    dmc = run_batch(configs, base_dir, adapt=False)
    return [_row(*row) for row in zip(configs, cases, awo, dmc, strict=True)]


def _row(c: ScenarioConfig, case: Case, awo_res: SimResult, dmc_res: SimResult) -> dict[str, Any]:
    ts = c.scan_period_s
    runs: dict[str, dict[str, Any]] = {}
    for name, res in (("awo", awo_res), ("dmc", dmc_res)):
        steps = analysis.step_metrics(res.trend, ts, c.loop.sp_init)
        runs[name] = {
            "stable": analysis.is_stable(res.trend, c.plant.measurement_noise_std),
            "steps": steps,
            "iae": float(sum(s["iae"] for s in steps)),
            "final": res.final,
            "updates": len(res.updates),
            "qp_solves": res.qp_solves,
        }
    awo, dmc = runs["awo"], runs["dmc"]
    found = harms({"runs": {"awo": awo, "dmc": dmc}})
    worst = max(
        (x["overshoot_pct"] - y["overshoot_pct"] for x, y in zip(awo["steps"], dmc["steps"], strict=True)),
        default=0.0,
    )
    verdict = _verdict(awo["stable"], dmc["stable"], bool(found), awo["iae"], dmc["iae"])
    return {
        **asdict(case),
        "plant_stable_dmc": dmc["stable"],
        "plant_stable_awo": awo["stable"],
        "iae_dmc": dmc["iae"],
        "iae_awo": awo["iae"],
        "iae_ratio": awo["iae"] / dmc["iae"] if dmc["iae"] > 0.0 else math.nan,
        "worst_overshoot_excess_pct": worst,
        "a": float(awo["final"]["a"]),
        "b": float(awo["final"]["b"]),
        "n": int(awo["final"]["n"]),
        "updates": awo["updates"],
        "harms": len(found),
        "qp_solves_dmc": dmc["qp_solves"],
        "qp_solves_awo": awo["qp_solves"],
        "verdict": verdict,
    }


def _verdict(awo_stable: bool, dmc_stable: bool, harmed: bool, iae_awo: float, iae_dmc: float) -> str:
    if not dmc_stable:
        return "stabilised" if awo_stable else "unstable"
    if harmed or not awo_stable:
        return "harmed"
    return "improved" if iae_awo <= IMPROVED_IAE * iae_dmc else "unchanged"


def run_chunk(
    cfg: ScenarioConfig, base_dir: Path, cases: Sequence[Case], batched: bool = True
) -> list[dict[str, Any]]:
    """A task: several cases, in order (what a worker process or a dask worker runs), as one batch
    or case by case.

    With one BLAS thread (:mod:`runtime.graph.threads`): a dask worker is nobody's entry point here.
    """
    with single_threaded_blas():
        if batched:
            return run_cases(cfg, base_dir, cases)
        return [run_case(cfg, base_dir, c) for c in cases]


Progress = Callable[[int, int], None]


def run_map(
    cfg: ScenarioConfig,
    base_dir: Path,
    grid: Grid,
    *,
    workers: int | None = None,
    dask_address: str | None = None,
    progress: Progress | None = None,
    batched: bool = True,
) -> list[dict[str, Any]]:
    """Every case of ``grid``, in case order: on ``workers`` local processes (default: every core;
    1: in this process) or on the dask.distributed scheduler at ``dask_address``; each task a batch
    of cases in lockstep, or with ``batched=False`` case by case (the reference the batch is
    checked against)."""
    cases = grid.cases()
    for c in {(c.theta, c.structural): c for c in cases}.values():
        case_config(cfg, c)  # a bad axis fails here, before anything runs
    size = _chunk_size(len(cases), workers or os.cpu_count() or 1, batched)
    chunks = [cases[i : i + size] for i in range(0, len(cases), size)]
    done = 0
    rows: list[dict[str, Any]] = []

    def tick(got: Iterable[dict[str, Any]]) -> None:
        nonlocal done
        batch = list(got)
        rows.extend(batch)
        done += len(batch)
        if progress is not None:
            progress(done, len(cases))

    if dask_address is not None:
        _run_dask(cfg, base_dir, chunks, dask_address, tick, batched)
    elif (workers or os.cpu_count() or 1) <= 1 or len(chunks) == 1:
        for chunk in chunks:
            tick(run_chunk(cfg, base_dir, chunk, batched))
    else:
        with ProcessPoolExecutor(max_workers=workers or os.cpu_count()) as pool:
            futures = [pool.submit(run_chunk, cfg, base_dir, chunk, batched) for chunk in chunks]
            for fut in as_completed(futures):
                tick(fut.result())
    return sorted(rows, key=lambda r: int(r["index"]))


def _run_dask(
    cfg: ScenarioConfig,
    base_dir: Path,
    chunks: list[list[Case]],
    address: str,
    tick: Callable[[Iterable[dict[str, Any]]], None],
    batched: bool,
) -> None:
    # Imported here: only a --dask run pays for loading dask, and its API is untyped (Any).
    dd: Any = importlib.import_module("dask.distributed")
    n = len(chunks)
    with dd.Client(address) as client:
        futures = client.map(run_chunk, [cfg] * n, [base_dir] * n, chunks, [batched] * n, pure=False)
        for fut in dd.as_completed(futures):
            tick(fut.result())


def _chunk_size(cases: int, workers: int, batched: bool) -> int:
    """Cases per task: case by case, :data:`CHUNK`; as batches, one task per worker of at most
    :data:`BATCH` (a batch's cost per case falls as it grows, more than a second task per worker
    would balance)."""
    if not batched:
        return CHUNK
    return max(1, min(BATCH, math.ceil(cases / workers)))


def qp_cases(rows: Sequence[dict[str, Any]]) -> int:
    """Cases in which a run solved the constrained QP at least once (their scans ran case by case)."""
    return sum(1 for r in rows if r["qp_solves_dmc"] or r["qp_solves_awo"])


def counts(rows: Sequence[dict[str, Any]]) -> dict[str, int]:
    """How many cases got each verdict (every verdict present, 0 if none), and the total."""
    out = dict.fromkeys(VERDICTS, 0)
    for r in rows:
        out[str(r["verdict"])] += 1
    out["total"] = len(rows)
    return out


def progress_bar(stream: Any = None, width: int = 30) -> Progress:
    """A one-line progress bar on ``stream`` (stderr): cases done, elapsed, rate."""
    out = stream if stream is not None else sys.stderr
    t0 = time.perf_counter()

    def show(done: int, total: int) -> None:
        filled = int(width * done / total) if total else width
        dt = time.perf_counter() - t0
        rate = done / dt if dt > 0 else 0.0
        end = "\n" if done >= total else ""
        bar = "#" * filled + "." * (width - filled)
        out.write(f"\r[{bar}] {done}/{total} cases, {dt:.1f} s, {rate:.1f} cases/s{end}")
        out.flush()

    return show
