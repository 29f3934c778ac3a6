"""The robustness map's files: ``cases.csv``, ``map.json`` and one heatmap PNG per slice.

A slice is one (dead-time offset, second-lag fraction) pair: its panels put the gain factor on the
x axis and the time-constant factor on the y axis, in the paper's style — plain DMC stable,
AWO-DMC stable, IAE ratio AWO/plain, worst-transient overshoot excess, final a, final n — and mark
every harmed cell with a cross on every panel. With several noise seeds a cell shows the worst
seed: unstable if any seed was, the largest IAE ratio and overshoot excess, harmed if any was.
Figures are :class:`matplotlib.figure.Figure` objects drawn on the Agg canvas: no global state.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import BoundaryNorm, ListedColormap, TwoSlopeNorm
from matplotlib.figure import Figure

from runtime.studies.robustness import Grid, counts, qp_cases

COLUMNS = (
    "index", "gain", "tau", "theta", "structural", "seed", "plant_stable_dmc", "plant_stable_awo",
    "iae_dmc", "iae_awo", "iae_ratio", "worst_overshoot_excess_pct", "a", "b", "n", "updates", "harms",
    "verdict",
)  # fmt: skip


def write_csv(rows: Sequence[dict[str, Any]], path: Path) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in COLUMNS})


def write_json(
    scenario: str, grid: Grid, rows: Sequence[dict[str, Any]], path: Path, extra: dict[str, Any]
) -> None:
    doc = {
        "scenario": scenario,
        "grid": {
            "gain": list(grid.gain),
            "tau": list(grid.tau),
            "theta": list(grid.theta),
            "structural": list(grid.structural),
            "noise_seeds": grid.noise_seeds,
        },
        "counts": counts(rows),
        "qp_cases": qp_cases(rows),
        **extra,
    }
    path.write_text(json.dumps(doc, indent=2) + "\n")


def _cells(
    rows: Sequence[dict[str, Any]], grid: Grid, theta: int, structural: float
) -> dict[str, np.ndarray]:
    """Per (tau, gain) cell of one slice, the worst over noise seeds."""
    shape = (len(grid.tau), len(grid.gain))
    out = {
        "dmc": np.ones(shape),
        "awo": np.ones(shape),
        "ratio": np.full(shape, np.nan),
        "excess": np.full(shape, np.nan),
        "a": np.full(shape, np.nan),
        "n": np.full(shape, np.nan),
        "harm": np.zeros(shape, dtype=bool),
    }
    gi = {g: i for i, g in enumerate(grid.gain)}
    ti = {t: i for i, t in enumerate(grid.tau)}
    for r in rows:
        if r["theta"] != theta or r["structural"] != structural:
            continue
        cell = (ti[r["tau"]], gi[r["gain"]])
        out["dmc"][cell] = min(out["dmc"][cell], float(bool(r["plant_stable_dmc"])))
        out["awo"][cell] = min(out["awo"][cell], float(bool(r["plant_stable_awo"])))
        out["ratio"][cell] = np.nanmax([out["ratio"][cell], r["iae_ratio"]])
        out["excess"][cell] = np.nanmax([out["excess"][cell], r["worst_overshoot_excess_pct"]])
        out["a"][cell] = r["a"]
        out["n"][cell] = r["n"]
        out["harm"][cell] |= r["verdict"] == "harmed"
    return out


def heatmap(rows: Sequence[dict[str, Any]], grid: Grid, theta: int, structural: float, title: str) -> Figure:
    """The six panels of one slice (see the module docstring)."""
    c = _cells(rows, grid, theta, structural)
    fig = Figure(figsize=(15, 8.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 3)
    stab = ListedColormap(["#d7301f", "#91cf60"])
    two = BoundaryNorm([-0.5, 0.5, 1.5], 2)
    # Colour scales clipped where the eye stops telling apart: ×16 on IAE, ±50 overshoot points
    # (an unstable plain run's millions would wash out every other cell); the numbers are in cases.csv.
    ratio = np.log2(np.clip(c["ratio"], 1.0 / 16.0, 16.0))
    lim = max(1.0, float(np.nanmax(np.abs(ratio))) if np.isfinite(ratio).any() else 1.0)
    excess = np.clip(c["excess"], -50.0, 50.0)
    elim = max(5.0, float(np.nanmax(np.abs(excess))) if np.isfinite(excess).any() else 5.0)
    panels = [
        ("plain DMC stable", c["dmc"], stab, two, None),
        ("AWO-DMC stable", c["awo"], stab, two, None),
        (
            "IAE ratio AWO / plain (log₂; < 0 better)",
            ratio,
            "RdBu_r",
            TwoSlopeNorm(0.0, -lim, lim),
            "{:+.1f}",
        ),
        (
            "worst-transient overshoot excess, points",
            excess,
            "RdBu_r",
            TwoSlopeNorm(0.0, -elim, elim),
            "{:+.0f}",
        ),
        ("final a", c["a"], "viridis", None, "{:.2f}"),
        ("final n, samples", c["n"], "viridis", None, "{:.0f}"),
    ]
    xs, ys = np.arange(len(grid.gain)), np.arange(len(grid.tau))
    for ax, (name, data, cmap, norm, fmt) in zip(axes.flat, panels, strict=True):
        im = ax.imshow(data, origin="lower", cmap=cmap, norm=norm, aspect="auto")
        if norm is not two:
            fig.colorbar(im, ax=ax, shrink=0.85)
        ax.set_title(name, fontsize=10)
        ax.set_xticks(xs, [f"{g:.3g}" for g in grid.gain], fontsize=8)
        ax.set_yticks(ys, [f"{t:.3g}" for t in grid.tau], fontsize=8)
        ax.set_xlabel("plant gain / model gain")
        ax.set_ylabel("plant τ / model τ")
        if fmt is not None and data.size <= 100:
            for (yi, xi), v in np.ndenumerate(data):
                if np.isfinite(v):
                    ax.text(xi, yi, fmt.format(v), ha="center", va="center", fontsize=7, color="k")
        hy, hx = np.nonzero(c["harm"])
        ax.scatter(hx, hy, marker="x", s=60, c="k", linewidths=2, label="harm")
        if hx.size and ax is axes.flat[0]:
            ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(title)
    return fig


def write_heatmaps(rows: Sequence[dict[str, Any]], grid: Grid, out: Path, scenario: str) -> list[Path]:
    """One PNG per (theta, structural) slice."""
    paths = []
    for theta in grid.theta:
        for s in grid.structural:
            name = f"map_theta{theta:+d}_lag{s:g}.png"
            lag = f", second lag {s:g}·τ" if s else ""
            title = f"{scenario}: plant vs model, dead time {theta:+d} samples{lag}"
            fig = heatmap(rows, grid, theta, s, title)
            fig.savefig(out / name, dpi=90)
            paths.append(out / name)
    return paths
