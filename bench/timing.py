"""Timing helpers: nanosecond wall-clock samples with the garbage collector off, and their summary.

Every timed region runs with :func:`gc.disable` (re-enabled afterwards, even on error), so a
collection triggered by someone else's garbage cannot land inside one sample. Warm-up calls run
first and are discarded: they pay for imports, first-call allocations and cold caches.
"""

from __future__ import annotations

import gc
import math
import statistics
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field


@contextmanager
def gc_off() -> Iterator[None]:
    """Disable the garbage collector for the block; restore its previous state after."""
    was_enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


@dataclass(frozen=True)
class Samples:
    """Wall times of repeated runs of one thing, in nanoseconds."""

    ns: tuple[int, ...]

    @property
    def median(self) -> float:
        return float(statistics.median(self.ns))

    @property
    def min(self) -> float:
        return float(min(self.ns))

    def quantile(self, q: float) -> float:
        """The q-quantile (0 ≤ q ≤ 1), nearest-rank: the value ⌈q·n⌉-th from the bottom."""
        s = sorted(self.ns)
        rank = min(len(s), max(1, math.ceil(q * len(s))))
        return float(s[rank - 1])


def time_calls(fn: Callable[[], object], repeat: int, warmup: int = 1) -> Samples:
    """Run ``fn`` ``warmup`` times untimed, then ``repeat`` times, timing each call."""
    for _ in range(warmup):
        fn()
    out: list[int] = []
    clock = time.perf_counter_ns
    with gc_off():
        for _ in range(repeat):
            t0 = clock()
            fn()
            out.append(clock() - t0)
    return Samples(tuple(out))


@dataclass(frozen=True)
class Goal:
    """One goal of the issue: a measured value against a limit (lower is better)."""

    name: str
    value: float
    limit: float
    unit: str

    @property
    def passed(self) -> bool:
        return self.value <= self.limit

    def line(self) -> str:
        verdict = "PASS" if self.passed else "MISS"
        return f"{verdict}  {self.name}: {self.value:.1f} {self.unit} (goal ≤ {self.limit:g} {self.unit})"


class CountGoal(Goal):
    """A goal on a count: printed as an integer."""

    def line(self) -> str:
        verdict = "PASS" if self.passed else "MISS"
        return f"{verdict}  {self.name}: {self.value:.0f} {self.unit} (goal ≤ {self.limit:g} {self.unit})"


class AtLeastGoal(Goal):
    """A goal on a figure where more is better: met when the value is at least the limit."""

    @property
    def passed(self) -> bool:
        return self.value >= self.limit

    def line(self) -> str:
        verdict = "PASS" if self.passed else "MISS"
        return f"{verdict}  {self.name}: {self.value:,.0f} {self.unit} (goal ≥ {self.limit:,.0f} {self.unit})"


@dataclass(frozen=True)
class RelativeGoal(Goal):
    """A measured value against the same figure of a baseline measured in the same run.

    ``limit`` is the baseline's figure plus ``allowance``: how much the machine itself got worse
    between the baseline's measurement and this one (an idle process beside both, the same figure;
    never negative), so that a stall of the host is not counted against what is measured.
    """

    versus: str = "the baseline"
    allowance: float = 0.0
    digits: int = 2

    def line(self) -> str:
        verdict = "PASS" if self.passed else "MISS"
        d, u = self.digits, self.unit
        base = self.limit - self.allowance
        goal = f"{self.versus}'s {base:.{d}f} {u}"
        if self.allowance > 0:
            goal += f" + {self.allowance:.{d}f} {u} the machine floor rose = {self.limit:.{d}f} {u}"
        return f"{verdict}  {self.name}: {self.value:.{d}f} {u} (goal ≤ {goal})"


def no_worse(
    name: str, value: float, base: float, unit: str, versus: str, floor_rise: float = 0.0, digits: int = 2
) -> RelativeGoal:
    """``value`` at most ``base`` (the baseline's), plus the machine floor's rise if it rose."""
    allowance = max(0.0, floor_rise)
    return RelativeGoal(
        name, value, base + allowance, unit, versus=versus, allowance=allowance, digits=digits
    )


@dataclass
class Section:
    """The printed result of one benchmark: a title, its lines and its goals."""

    title: str
    lines: list[str] = field(default_factory=list)
    goals: list[Goal] = field(default_factory=list)

    def add(self, line: str) -> None:
        self.lines.append(line)


def ms(ns: float) -> str:
    return f"{ns / 1e6:8.2f} ms"


def us(ns: float) -> str:
    return f"{ns / 1e3:8.2f} µs"
