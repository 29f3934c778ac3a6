"""A scenario study: AWO-DMC and, with compare, plain DMC on the same plant and noise; files out.

Writes ``trend.png``, ``trend.csv`` (the AWO run; with compare the plain-DMC trend too, as
``trend_dmc.csv``) and ``summary.json``:

.. code-block:: text

    {"scenario": str,
     "runs": {"awo": RUN, "dmc": RUN}}        # "dmc" only with --compare
    RUN = {"stable": bool, "a": float, "b": float, "n": int,
           "updates": [{"t_s", "a", "b", "n"}],
           "steps": [{"t_s", "sp", "overshoot_pct", "iae", "settling_time_s"}],
           "iae_total": float,
           "suggested_model": {"method", "type", "k", "tau_s", "tau2_s", "theta_s",
                               "fit": {"nrmse", "condition"}, "transients", "refused"},
           "slope_ratio_model": {"k": float, "theta_s": float}}

For plain DMC a = b = 1, n = 0 and there are no updates. ``stable`` follows the criterion in
:mod:`runtime.analysis`. ``suggested_model`` is a FOPDT, or a SOPDT where it explains clearly more
(``type``; ``tau2_s`` null for a FOPDT), identified from the recorded transients
(:mod:`runtime.studies.identify`; ``refused`` says why when the data cannot support one).
``slope_ratio_model`` is ALGORITHM.md §4's estimate, kept beside it and named for what it is:
plant gain ≈ k̂/a, dead time ≈ θ̂ − n·Ts (+ the dead-time hint) — a is a slope ratio, and it mixes
the gain and the time-constant mismatch.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from blocks.weight_updater import REASONS, STATES
from configs.schema import ScenarioConfig, TfModel
from runtime.studies import analysis, report
from runtime.studies.identify import dead_time_grid, identify, model_line
from runtime.studies.sim import SimResult, run_scenario


@dataclass
class Study:
    """Results of one scenario, both runs."""

    scenario: str
    awo: SimResult
    dmc: SimResult | None
    summary: dict[str, Any]


def model_k_theta(cfg: ScenarioConfig, base_dir: Path) -> tuple[float, float]:
    """The DMC model's gain and dead time (from the description, or read off the step response)."""
    model = cfg.loop.model
    ts = cfg.scan_period_s
    s = cfg.loop.step_response(ts, base_dir)
    k_desc = getattr(model, "k", None)
    if k_desc is None and isinstance(model, TfModel) and model.den[-1] != 0.0:
        k_desc = model.num[-1] / model.den[-1]
    # A truncated step response is settled only to 0.1 %: prefer the model's own gain.
    k = float(k_desc) if k_desc is not None else float(s[-1])
    theta = getattr(model, "theta_s", None)
    if theta is None:
        nz = np.nonzero(np.abs(s) > 1e-3 * abs(k))[0]
        theta = float(nz[0] * ts) if nz.size else 0.0
    return k, float(theta)


def _run_summary(cfg: ScenarioConfig, base_dir: Path, res: SimResult) -> dict[str, Any]:
    ts = cfg.scan_period_s
    k, theta = model_k_theta(cfg, base_dir)
    steps = analysis.step_metrics(res.trend, ts, cfg.loop.sp_init)
    stable = analysis.is_stable(res.trend, cfg.plant.measurement_noise_std)
    final: dict[str, Any] = dict(res.final)
    final["adapt_state_name"] = STATES.get(int(final["adapt_state"]), "?")
    run = analysis.summary_run(final, steps, stable, res.updates, k, theta, ts)
    run["suggested_model"] = identify(res.trend, ts, dead_time_grid(theta, ts)).as_dict()
    run["final_state"] = final["adapt_state_name"]
    run["final_reason"] = REASONS.get(int(final["reason"]), "")
    run["dead_time_hint_samples"] = int(final["dead_time_hint"])
    return run


def run_study(cfg: ScenarioConfig, base_dir: Path, *, compare: bool, seed: int | None = None) -> Study:
    """Run AWO-DMC (and plain DMC with ``compare``) and build the summary."""
    awo = run_scenario(cfg, base_dir, adapt=True, seed=seed)
    dmc = run_scenario(cfg, base_dir, adapt=False, seed=seed) if compare else None
    runs = {"awo": _run_summary(cfg, base_dir, awo)}
    if dmc is not None:
        runs["dmc"] = _run_summary(cfg, base_dir, dmc)
    return Study(cfg.scenario, awo, dmc, {"scenario": cfg.scenario, "runs": runs})


def write_study(study: Study, out_dir: Path, title: str) -> None:
    """trend.png, trend.csv (trend_dmc.csv) and summary.json into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    report.write_trend_csv(study.awo.trend, out_dir / "trend.csv")
    if study.dmc is not None:
        report.write_trend_csv(study.dmc.trend, out_dir / "trend_dmc.csv")
    report.plot_trend(
        out_dir / "trend.png",
        study.awo.trend,
        title=title,
        events=study.awo.events,
        compare=study.dmc.trend if study.dmc is not None else None,
    )
    report.write_summary_json(study.summary, out_dir / "summary.json")


def short_table(study: Study) -> str:
    """A few lines for the terminal: weights, stability, overshoot and IAE per run."""
    lines = [f"scenario {study.scenario}"]
    lines.append(f"{'run':<5} {'stable':<7} {'a':>8} {'b':>6} {'n':>4} {'IAE':>9}  overshoot % per step")
    for name, run in study.summary["runs"].items():
        os_ = " ".join(f"{s['overshoot_pct']:.1f}" for s in run["steps"])
        lines.append(
            f"{name:<5} {('yes' if run['stable'] else 'NO'):<7}"
            f" {run['a']:>8.4f} {run['b']:>6.3f} {run['n']:>4d}"
            f" {run['iae_total']:>9.2f}  {os_}"
        )
    awo = study.summary["runs"]["awo"]
    sm, slope = awo["suggested_model"], awo["slope_ratio_model"]
    lines.append(f"AWO state: {awo['final_state']} ({awo['final_reason'] or '-'})")
    if sm["refused"]:
        lines.append(f"identified model: none suggested ({sm['refused']})")
    else:
        lines.append(
            f"identified model ({sm['transients']} transients, NRMSE {sm['fit']['nrmse']:.3f},"
            f" condition {sm['fit']['condition']:.3g}), for the config:"
        )
        lines.append(f"  {model_line(sm)}")
    lines.append(
        f"slope-ratio estimate (k̂/a, θ̂ − n·Ts): k = {slope['k']:.4g}, theta = {slope['theta_s']:.4g} s"
    )
    return "\n".join(lines)
