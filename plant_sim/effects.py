r"""What the field device adds to the plant's signals: output disturbances, input nonlinearity, noise.

:class:`~plant_sim.simulator.PlantSimulator` places them on its signal path: the actuator noise
and :class:`PiecewiseLinear` act on the input, :class:`StepDisturbance` and
:class:`RampDisturbance` are added to the output, the measurement noise to what is read.
Disturbances are functions of time; a :class:`NoiseStream` is state, and its
:class:`NoiseState` is part of the simulator's snapshot.
"""

from __future__ import annotations

import bisect
import copy
import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

_TIME_RTOL = 1e-12
"""Relative slack when comparing a sample time ``k * ts_s`` with an event time.

``k * ts_s`` is one rounding away from the exact grid time, and may land an ulp below an event time
meant to coincide with sample ``k``; the slack keeps the event on that sample.
"""

_NOISE_BLOCK = 256
"""Normal deviates drawn per generator call: one numpy call per sample would cost more than the plant."""


@dataclass(frozen=True, slots=True)
class StepDisturbance:
    r"""An output step of ``magnitude`` added for :math:`t \ge t_s`.

    Parameters
    ----------
    t_s : time of the step in seconds (simulation time, 0 at construction of the simulator).
    magnitude : step size in output units.
    """

    t_s: float
    magnitude: float

    def __post_init__(self) -> None:
        for name in ("t_s", "magnitude"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")

    def value_at(self, time_s: float) -> float:
        """The disturbance at ``time_s``: 0 before the step, ``magnitude`` from it on."""
        return self.magnitude if time_s >= self._onset_s() else 0.0

    def values_at(self, times_s: np.ndarray) -> np.ndarray:
        """:meth:`value_at` at each of ``times_s``, to the bit (the batch simulator relies on it)."""
        return np.where(times_s >= self._onset_s(), self.magnitude, 0.0)

    def _onset_s(self) -> float:
        return self.t_s - _TIME_RTOL * max(1.0, abs(self.t_s))


@dataclass(frozen=True, slots=True)
class RampDisturbance:
    r"""An output ramp starting at :math:`t_s`, held at its final value after :math:`t_\text{end}`.

    .. math:: d(t) = \text{slope} \cdot (\min(\max(t, t_s), t_\text{end}) - t_s)

    Parameters
    ----------
    t_s : start time in seconds.
    slope_per_s : output units per second.
    t_end_s : end time in seconds, >= ``t_s``; ``None`` ramps for ever.
    """

    t_s: float
    slope_per_s: float
    t_end_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("t_s", "slope_per_s"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        if self.t_end_s is not None and not (math.isfinite(self.t_end_s) and self.t_end_s >= self.t_s):
            raise ValueError(f"t_end_s must be finite and >= t_s={self.t_s!r}, got {self.t_end_s!r}")

    def value_at(self, time_s: float) -> float:
        """The disturbance at ``time_s``; continuous in time, so no grid slack is needed."""
        if time_s <= self.t_s:
            return 0.0
        end = time_s if self.t_end_s is None else min(time_s, self.t_end_s)
        return self.slope_per_s * (end - self.t_s)

    def values_at(self, times_s: np.ndarray) -> np.ndarray:
        """:meth:`value_at` at each of ``times_s``, by the same operations, so to the bit."""
        end = times_s if self.t_end_s is None else np.minimum(times_s, self.t_end_s)
        return np.where(times_s <= self.t_s, 0.0, self.slope_per_s * (end - self.t_s))


Disturbance = StepDisturbance | RampDisturbance


@dataclass(frozen=True, slots=True)
class PiecewiseLinear:
    r"""A static input nonlinearity :math:`u_\text{eff} = f(u)` (valve characteristic, dead band, ...).

    Linear interpolation between the points, linear extrapolation of the end segments beyond them.

    Parameters
    ----------
    points : ``((u_0, f_0), (u_1, f_1), ...)``, at least two, finite, ``u`` strictly increasing.
    """

    points: tuple[tuple[float, float], ...]
    # Derived once, because the simulator evaluates f twice per sample.
    _xs: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _segments: tuple[tuple[float, float, float], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        points = tuple((float(x), float(y)) for x, y in self.points)
        object.__setattr__(self, "points", points)
        if len(points) < 2:
            raise ValueError(f"points needs at least two (u, f(u)) pairs, got {points!r}")
        if not all(math.isfinite(x) and math.isfinite(y) for x, y in points):
            raise ValueError(f"points must be finite, got {points!r}")
        for (x0, _), (x1, _) in itertools.pairwise(points):
            if not x1 > x0:
                raise ValueError(f"points must have strictly increasing u, got u={x0!r} then u={x1!r}")
        # Interior breakpoints only: bisecting them picks the segment, the end segments extrapolate.
        object.__setattr__(self, "_xs", tuple(x for x, _ in points[1:-1]))
        object.__setattr__(
            self,
            "_segments",
            tuple((x0, y0, (y1 - y0) / (x1 - x0)) for (x0, y0), (x1, y1) in itertools.pairwise(points)),
        )

    @property
    def breakpoints(self) -> tuple[float, ...]:
        """The interior ``u`` of the points: ``u`` lies on segment ``bisect.bisect_right(breakpoints, u)``."""
        return self._xs

    @property
    def segments(self) -> tuple[tuple[float, float, float], ...]:
        """``(u_i, f_i, slope_i)`` of each segment: on it, ``f(u) = f_i + slope_i * (u - u_i)``."""
        return self._segments

    def __call__(self, u: float) -> float:
        """:math:`f(u)`."""
        x0, y0, slope = self._segments[bisect.bisect_right(self._xs, u)]
        return y0 + slope * (u - x0)


@dataclass(frozen=True, slots=True)
class NoiseState:
    """State of one noise stream: generator state, the current block of unit deviates, the read index and
    the standard deviation they are scaled by."""

    bit_generator: dict[str, Any]
    block: tuple[float, ...]
    index: int
    std: float


class NoiseStream:
    """Scaled normal deviates ``std * N(0, 1)``, drawn from ``rng`` in blocks, one per :meth:`draw`.

    The block holds unit deviates and :meth:`draw` scales each one, so ``std`` can change between draws;
    a float product is the same IEEE operation in numpy and in Python, so this equals scaling the block.
    """

    __slots__ = ("_block", "_index", "_rng", "_std")

    def __init__(self, rng: np.random.Generator, std: float) -> None:
        self._rng = rng
        self._std = std
        self._block: tuple[float, ...] = ()
        self._index = 0

    @property
    def std(self) -> float:
        return self._std

    @std.setter
    def std(self, value: float) -> None:
        self._std = value

    def draw(self) -> float:
        i = self._index
        if i == len(self._block):
            self._block = tuple(self._rng.standard_normal(_NOISE_BLOCK).tolist())
            i = 0
        self._index = i + 1
        return self._std * self._block[i]

    def draw_many(self, count: int) -> np.ndarray:
        """The next ``count`` deviates at once: the values of ``count`` calls of :meth:`draw`, and the
        stream left in the state they would leave it in.

        One request of several blocks fills them exactly as one call a block does (the generator draws
        the deviates one after the other either way), so only the last block is kept.
        """
        if count < 0:
            raise ValueError(f"count must be >= 0, got {count!r}")
        i = self._index
        left = len(self._block) - i
        if count <= left:
            units = np.array(self._block[i : i + count], dtype=float)
            self._index = i + count
        else:
            blocks = math.ceil((count - left) / _NOISE_BLOCK)
            fresh = self._rng.standard_normal(blocks * _NOISE_BLOCK)
            units = np.concatenate((np.array(self._block[i:], dtype=float), fresh[: count - left]))
            self._block = tuple(fresh[-_NOISE_BLOCK:].tolist())
            self._index = count - left - (blocks - 1) * _NOISE_BLOCK
        return self._std * units

    def snapshot(self) -> NoiseState:
        return NoiseState(
            copy.deepcopy(dict(self._rng.bit_generator.state)), self._block, self._index, self._std
        )

    def restore(self, state: NoiseState) -> None:
        self._rng.bit_generator.state = copy.deepcopy(state.bit_generator)
        self._block = state.block
        self._index = state.index
        self._std = state.std
