"""The ``softdcs`` command.

- ``softdcs sim CONFIG [--compare] [--out DIR] [--seed N]``: a scenario in simulated time.
- ``softdcs paper [--out DIR]``: the paper's five scenarios, with plain DMC beside, one table.
- ``softdcs map CONFIG [--gain LO:HI:N] [--tau …] [--theta …] [--structural …] [--noise-seeds K]
  [--workers N] [--dask ADDRESS] [--out DIR]``: the robustness map (:mod:`runtime.cli.map`).
- ``softdcs run CONFIG``: a controller node (scan engine + OPC UA gateway), see :mod:`runtime.cli.run`.
- ``softdcs plant CONFIG``: the plant simulator, its own OPC UA server (:mod:`plant_sim.server`).
- ``softdcs demo``: what ``make demo`` runs.
- ``softdcs user add|passwd|role|del|list FILE``, ``softdcs pki list|trust|reject DIR``, ``softdcs
  audit tail DIR``, ``softdcs retain show|clear DIR``: a node's users, certificates, audit trail and
  retained state (:mod:`runtime.cli.users`, :mod:`runtime.cli.pki`, :mod:`runtime.cli.audit`,
  :mod:`runtime.cli.retain`).

A bad configuration prints one message per problem (file, field, expected, got) and exits 2,
never a traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from configs import PAPER_DIR, PAPER_SCENARIOS
from configs.load import load_scenario
from configs.schema import FopdtModel, ScenarioConfig
from edge.errors import ConfigError
from plant_sim.config import FopdtPlant
from runtime.cli import audit as audit_cli
from runtime.cli import map as map_cli
from runtime.cli import pki as pki_cli
from runtime.cli import retain as retain_cli
from runtime.cli import run as run_cli
from runtime.cli import users as users_cli
from runtime.graph.threads import single_threaded_blas
from runtime.studies import report
from runtime.studies.study import run_study, short_table, write_study

EXIT_CONFIG = 2


def _slope_note(cfg: ScenarioConfig) -> str:
    m, p = cfg.loop.model, cfg.plant.model
    if isinstance(m, FopdtModel) and isinstance(p, FopdtPlant):
        ts = cfg.scan_period_s
        r = m.k * (1 - math.exp(-ts / m.tau_s)) / (p.k * (1 - math.exp(-ts / p.tau_s)))
        return f"initial-slope ratio {r:.3f}"
    return ""


def cmd_sim(args: argparse.Namespace) -> int:
    path = Path(args.config)
    cfg = load_scenario(path)
    study = run_study(cfg, path.resolve().parent, compare=args.compare, seed=args.seed)
    out = Path(args.out) if args.out else Path("out") / cfg.scenario
    write_study(study, out, f"{cfg.scenario}: {cfg.description}")
    print(short_table(study))
    print(f"wrote {out / 'trend.png'}, {out / 'trend.csv'}, {out / 'summary.json'}")
    return 0


def paper_rows(out: Path) -> list[dict[str, Any]]:
    """Run the five paper scenarios with compare, write their files; the table rows."""
    rows = []
    for name in PAPER_SCENARIOS:
        path = PAPER_DIR / f"{name}.yaml"
        cfg = load_scenario(path)
        study = run_study(cfg, PAPER_DIR, compare=True)
        fig = cfg.paper.figure if cfg.paper else ""
        write_study(study, out / name, f"{name} ({fig}): {cfg.description}")
        awo, dmc = study.summary["runs"]["awo"], study.summary["runs"]["dmc"]
        state = f"AWO {awo['final_state']}" + (f": {awo['final_reason']}" if awo["final_reason"] else "")
        notes = [n for n in (_slope_note(cfg), state) if n]
        if awo["dead_time_hint_samples"]:
            notes.append(f"model dead time short by {awo['dead_time_hint_samples']} samples")
        paper = cfg.paper
        rows.append(
            {
                "scenario": name,
                "paper_a": paper.a if paper else None,
                "paper_b": paper.b if paper else None,
                "paper_n": paper.n if paper else None,
                "a": awo["a"],
                "b": awo["b"],
                "n": awo["n"],
                "dmc_stable": dmc["stable"],
                "awo_stable": awo["stable"],
                "dmc_overshoot_pct": [s["overshoot_pct"] for s in dmc["steps"]],
                "awo_overshoot_pct": [s["overshoot_pct"] for s in awo["steps"]],
                "dmc_iae": dmc["iae_total"],
                "awo_iae": awo["iae_total"],
                "note": "; ".join(notes),
            }
        )
    return rows


def cmd_paper(args: argparse.Namespace) -> int:
    out = Path(args.out)
    rows = paper_rows(out)
    report.write_paper_table(rows, out / "paper.md")
    print(report.format_table_text(rows))
    print(f"wrote {out / 'paper.md'} and {', '.join(str(out / n / 'trend.png') for n in PAPER_SCENARIOS)}")
    return 0


_NODE_TOOLS: tuple[tuple[str, Any, Callable[[argparse.Namespace], int], str], ...] = (
    ("pki", pki_cli, pki_cli.cmd_pki, "list, trust or reject the certificates of a PKI folder"),
    ("audit", audit_cli, audit_cli.cmd_audit, "read a node's audit trail (softdcs audit tail DIR)"),
    ("retain", retain_cli, retain_cli.cmd_retain, "show or clear what a node restores at restart"),
    ("user", users_cli, users_cli.cmd_user, "manage the users file the gateway checks passwords against"),
)
"""The tools for a node's files: ``(command, module with add_arguments, its command, help)``."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="softdcs", description="Soft DCS controller: AWO-DMC function blocks"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("sim", help="run a scenario in simulated time")
    sim.add_argument("config", help="scenario YAML file")
    sim.add_argument("--compare", action="store_true", help="also run plain DMC on the same plant and noise")
    sim.add_argument("--out", help="output directory (default out/<scenario>)")
    sim.add_argument("--seed", type=int, help="noise seed (default: the scenario's)")
    sim.set_defaults(func=cmd_sim)
    paper = sub.add_parser("paper", help="reproduce the paper's five scenarios")
    paper.add_argument("--out", default="out/paper", help="output directory (default out/paper)")
    paper.set_defaults(func=cmd_paper)
    rmap = sub.add_parser("map", help="the robustness map: AWO-DMC vs plain DMC over a mismatch grid")
    map_cli.add_arguments(rmap)
    rmap.set_defaults(func=map_cli.cmd_map)
    run = sub.add_parser("run", help="run a controller node (scan engine + OPC UA gateway)")
    run_cli.add_arguments(run)
    run.set_defaults(func=run_cli.cmd_run)
    for name, module, cmd, text in _NODE_TOOLS:
        tool = sub.add_parser(name, help=text)
        module.add_arguments(tool)
        tool.set_defaults(func=cmd)
    sub.add_parser("plant", help="run the plant simulator (softdcs plant CONFIG [--endpoint URL] ...)")
    sub.add_parser("health", help="exit 0 if an OPC UA endpoint answers (softdcs health URL ...)")
    sub.add_parser("demo", help="the live demo `make demo` runs: plant + controller on loopback, an operator")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    with single_threaded_blas():
        return _main(list(sys.argv[1:] if argv is None else argv))


def _main(argv: list[str]) -> int:
    if argv and argv[0] == "plant":
        from plant_sim.server import main as plant_main

        return plant_main(argv[1:])
    if argv and argv[0] == "demo":
        from runtime.cli.demo import main as demo_main

        return demo_main(argv[1:])
    if argv and argv[0] == "health":
        from runtime.cli.health import main as health_main

        return health_main(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        code: int = args.func(args)
    except ConfigError as exc:
        print(f"softdcs: configuration error\n{exc}", file=sys.stderr)
        return EXIT_CONFIG
    return code


if __name__ == "__main__":
    sys.exit(main())
