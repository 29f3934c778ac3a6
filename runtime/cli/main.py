"""The ``softdcs`` command.

- ``softdcs sim CONFIG [--compare] [--out DIR] [--seed N]``: a scenario in simulated time.
- ``softdcs paper [--out DIR]``: the paper's five scenarios, with plain DMC beside, one table
  (both :mod:`runtime.cli.sim`).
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

This module imports nothing of the project at the top: ``softdcs plant``, ``demo`` and ``health``
are handed their arguments before any parser is built, so the plant simulator's process loads only
:mod:`plant_sim` and :mod:`edge` (issue 10: its start-up time is mostly imports), and each other
command loads what it runs once it is chosen.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

EXIT_CONFIG = 2

Command = Callable[[argparse.Namespace], int]


def build_parser() -> argparse.ArgumentParser:
    from runtime.cli import audit as audit_cli
    from runtime.cli import map as map_cli
    from runtime.cli import pki as pki_cli
    from runtime.cli import retain as retain_cli
    from runtime.cli import run as run_cli
    from runtime.cli import sim as sim_cli
    from runtime.cli import users as users_cli

    # (command, help, the module's add_arguments, its command)
    commands: tuple[tuple[str, str, Callable[[argparse.ArgumentParser], None], Command], ...] = (
        ("sim", "run a scenario in simulated time", sim_cli.add_sim_arguments, sim_cli.cmd_sim),
        ("paper", "reproduce the paper's five scenarios", sim_cli.add_paper_arguments, sim_cli.cmd_paper),
        ("map", "the robustness map: AWO-DMC vs plain DMC over a mismatch grid",
         map_cli.add_arguments, map_cli.cmd_map),
        ("run", "run a controller node (scan engine + OPC UA gateway)",
         run_cli.add_arguments, run_cli.cmd_run),
        ("pki", "list, trust or reject the certificates of a PKI folder",
         pki_cli.add_arguments, pki_cli.cmd_pki),
        ("audit", "read a node's audit trail (softdcs audit tail DIR)",
         audit_cli.add_arguments, audit_cli.cmd_audit),
        ("retain", "show or clear what a node restores at restart",
         retain_cli.add_arguments, retain_cli.cmd_retain),
        ("user", "manage the users file the gateway checks passwords against",
         users_cli.add_arguments, users_cli.cmd_user),
    )  # fmt: skip
    parser = argparse.ArgumentParser(
        prog="softdcs", description="Soft DCS controller: AWO-DMC function blocks"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name, text, add_arguments, cmd in commands:
        command = sub.add_parser(name, help=text)
        add_arguments(command)
        command.set_defaults(func=cmd)
    sub.add_parser("plant", help="run the plant simulator (softdcs plant CONFIG [--endpoint URL] ...)")
    sub.add_parser("health", help="exit 0 if an OPC UA endpoint answers (softdcs health URL ...)")
    sub.add_parser("demo", help="the live demo `make demo` runs: plant + controller on loopback, an operator")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    # Before any command loads numpy: its BLAS then starts with one thread (runtime/graph/threads.py).
    from runtime.graph.threads import single_threaded_blas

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
    from edge.errors import ConfigError

    args = build_parser().parse_args(argv)
    try:
        code: int = args.func(args)
    except ConfigError as exc:
        print(f"softdcs: configuration error\n{exc}", file=sys.stderr)
        return EXIT_CONFIG
    return code


if __name__ == "__main__":
    sys.exit(main())
