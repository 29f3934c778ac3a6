"""``softdcs map CONFIG``: the robustness map of a scenario (:mod:`runtime.studies.robustness`).

The grid is the scenario's ``map:`` section (defaults: gain and time constant ×0.5…×2, 7 × 7, at
the model's dead time); each flag given replaces that axis. Writes ``cases.csv``, ``map.json`` and
one ``map_theta…_lag….png`` per slice into ``--out`` (default ``out/map/<scenario>``), with a
progress bar on stderr.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from configs.load import load_scenario
from configs.schema import MapGrid, ScenarioConfig
from edge.errors import ConfigError
from runtime.studies import robustness, robustness_report


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="scenario YAML file")
    p.add_argument("--gain", help="plant gain / model gain, LO:HI:N (default: the scenario's map.gain)")
    p.add_argument("--tau", help="plant τ / model τ, LO:HI:N (default: map.tau)")
    p.add_argument("--theta", help="plant dead time − model dead time, samples, LO:HI:N (default: map.theta)")
    p.add_argument(
        "--structural", help="second lag as fractions of τ, e.g. 0,0.25,0.5 (default: map.structural)"
    )
    p.add_argument("--noise-seeds", type=int, help="noise realisations per case (default: map.noise_seeds)")
    p.add_argument("--workers", type=int, help="local worker processes (default: every core; 1: serial)")
    p.add_argument("--dask", metavar="ADDRESS", help="run on the dask.distributed scheduler at ADDRESS")
    p.add_argument("--out", help="output directory (default out/map/<scenario>)")
    p.add_argument(
        "--per-case",
        action="store_true",
        help="run each case on its own instead of in batches (the reference the batches are checked against)",
    )


def cmd_map(args: argparse.Namespace) -> int:
    path = Path(args.config)
    cfg = load_scenario(path)
    m = cfg.map
    try:
        return _run(args, path, cfg, m)
    except robustness.GridError as e:
        raise ConfigError(str(e)) from None


def _run(args: argparse.Namespace, path: Path, cfg: ScenarioConfig, m: MapGrid) -> int:
    grid = robustness.axes(
        args.gain if args.gain is not None else m.gain,
        args.tau if args.tau is not None else m.tau,
        args.theta if args.theta is not None else m.theta,
        args.structural if args.structural is not None else m.structural,
        args.noise_seeds if args.noise_seeds is not None else m.noise_seeds,
        names=tuple(
            f"--{flag}" if getattr(args, flag.replace("-", "_")) is not None else f"{path}: map.{field}"
            for flag, field in (
                ("gain", "gain"),
                ("tau", "tau"),
                ("theta", "theta"),
                ("structural", "structural"),
                ("noise-seeds", "noise_seeds"),
            )
        ),
    )
    out = Path(args.out) if args.out else Path("out") / "map" / cfg.scenario
    t0 = time.perf_counter()
    rows = robustness.run_map(
        cfg,
        path.resolve().parent,
        grid,
        workers=args.workers,
        dask_address=args.dask,
        progress=robustness.progress_bar(),
        batched=not args.per_case,
    )
    elapsed = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)  # only once there is something to write
    robustness_report.write_csv(rows, out / "cases.csv")
    robustness_report.write_json(
        cfg.scenario, grid, rows, out / "map.json", {"elapsed_s": elapsed, "batched": not args.per_case}
    )
    pngs = robustness_report.write_heatmaps(rows, grid, out, cfg.scenario)
    c = robustness.counts(rows)
    print(
        f"{cfg.scenario}: {c['total']} cases in {elapsed:.1f} s — "
        + ", ".join(f"{v} {c[v]}" for v in robustness.VERDICTS)
    )
    print(f"wrote {out / 'cases.csv'}, {out / 'map.json'} and {len(pngs)} heatmap(s) ({pngs[0].name} …)")
    return 0
