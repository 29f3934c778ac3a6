"""``python -m bench [--only NAME]``: the benchmarks, in one compact report (NAME: see :data:`BENCHMARKS`).

The header names the machine, so figures from different runs can be told apart. Goals print PASS or
MISS and never change the exit status; an exception (a crash, or a benchmark's own sanity check
failing) propagates and exits non-zero.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version

from threadpoolctl import threadpool_info

from bench import closed_loop, durable, faults, fuzz, history, link, live, qp, scale, scale_live, secure
from bench.timing import Section
from runtime.graph.threads import single_threaded_blas

BENCHMARKS: dict[str, Callable[[], Section]] = {
    "closed_loop": closed_loop.run,
    "qp": qp.run,
    "link": link.run,
    "live": live.run,
    "secure": secure.run,
    "fuzz": fuzz.run,
    "history": history.run,
    "faults": faults.run,
    "durable": durable.run,
    "scale": scale.run,
    "scale_live": scale_live.run,
}


def _version(dist: str) -> str:
    try:
        return version(dist)
    except PackageNotFoundError:
        return "absent"


def header() -> list[str]:
    """Machine, interpreter and the versions that decide the numerical figures."""
    cpus = os.cpu_count()
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else cpus
    libs = ", ".join(f"{d} {_version(d)}" for d in ("numpy", "scipy", "daqp", "quadprog"))
    return [
        "softdcs bench",
        f"machine: {platform.platform()} ({platform.machine()}), {cpus} CPUs ({usable} usable)",
        f"python:  {platform.python_implementation()} {platform.python_version()}; {libs}",
        f"BLAS:    {blas_threads()}",
    ]


def blas_threads() -> str:
    """The BLAS libraries loaded and their thread counts, as the figures below were computed."""
    libs = [i for i in threadpool_info() if i.get("user_api") == "blas"]
    text = ", ".join(f"{i['internal_api']} {i['version']} × {i['num_threads']} thread(s)" for i in libs)
    return text or "none loaded"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench", description="softdcs benchmarks")
    p.add_argument("--only", choices=tuple(BENCHMARKS), help="run just this benchmark")
    args = p.parse_args(argv)
    selected = [BENCHMARKS[args.only]] if args.only else list(BENCHMARKS.values())
    t0 = time.perf_counter_ns()
    out = sys.stdout
    for line in header():
        out.write(line + "\n")
    goals = []
    for bench in selected:
        sec = bench()
        out.write(f"\n== {sec.title}\n")
        for line in sec.lines:
            out.write(line + "\n")
        goals.extend(sec.goals)
        out.flush()
    out.write("\n== goals\n")
    for goal in goals:
        out.write(goal.line() + "\n")
    passed = sum(g.passed for g in goals)
    out.write(f"{passed}/{len(goals)} goals met; bench took {(time.perf_counter_ns() - t0) / 1e9:.1f} s\n")
    return 0


if __name__ == "__main__":
    # The bench is an entry point like ``softdcs``: its processes compute with one BLAS thread.
    with single_threaded_blas():
        sys.exit(main())
