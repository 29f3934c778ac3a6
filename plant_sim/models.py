r"""Continuous-time plant descriptions: a rational transfer function times a pure dead time.

Every model is a frozen dataclass of plain floats, validated on construction, with times in seconds:

======================  ====================================================================
``Fopdt``               :math:`G(s) = k e^{-\theta s} / (\tau s + 1)`
``Sopdt``               :math:`G(s) = k e^{-\theta s} / ((\tau s + 1)(\tau_2 s + 1))`
``TransferFunction``    :math:`G(s) = e^{-\theta s} N(s) / D(s)`, proper
======================  ====================================================================

``to_state_space()`` returns :math:`(A, B, C, D)` of the delay-free rational part, always in the
controllable canonical form of :func:`scipy.signal.tf2ss` (without importing it), so that all three
kinds are discretised by the same code
(:mod:`plant_sim.discrete`). The dead time ``theta_s`` is kept apart because no finite state-space
realisation represents it exactly. Invalid parameters raise :class:`ValueError` naming the field and
the value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

StateSpace = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(A, B, C, D)`` as 2-D float arrays, shapes ``(n, n), (n, 1), (1, n), (1, 1)``."""


def _require_positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a finite positive number of seconds, got {value!r}")


def _require_dead_time(value: float) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"theta_s must be finite and >= 0 s, got {value!r}")


def _require_nonzero_gain(value: float) -> None:
    # A zero-gain plant cannot be controlled; in a test harness it is always a configuration slip.
    if not (math.isfinite(value) and value != 0.0):
        raise ValueError(f"k must be finite and nonzero, got {value!r}")


def _state_space(num: tuple[float, ...], den: tuple[float, ...]) -> StateSpace:
    r"""Controllable canonical realisation of ``num/den`` (descending powers of s).

    With :math:`a_i = \text{den}_i / \text{den}_0` and the numerator padded with leading zeros to
    :math:`b_0 \dots b_n` (:math:`b_i = \text{num}_i / \text{den}_0`):

    .. math::

        A = \begin{bmatrix} -a_1 & \cdots & -a_{n-1} & -a_n \\ & I_{n-1} & & 0 \end{bmatrix}, \quad
        B = e_1, \quad C = [\,b_i - b_0 a_i\,]_{i=1..n}, \quad D = b_0

    — :func:`scipy.signal.tf2ss`'s form, computed in the same order (the tests check the two equal
    to the bit) without importing :mod:`scipy.signal`, which is most of the plant server's import
    time. A static gain (``len(den) == 1``) gets zero states: ``tf2ss`` would add a dummy state with
    ``A = [[0]]`` that makes the steady state singular. Leading zeros of ``num`` are dropped first
    (``tf2ss`` would warn about them; it also drops, with that warning, leading coefficients below
    1e-14 of ``den[0]``, which are kept here).
    """
    if len(den) == 1:
        return (np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[num[-1] / den[0]]]))
    first = next(i for i, c in enumerate(num) if c != 0.0)
    den_n = np.asarray(den, dtype=float) / den[0]
    num_n = np.zeros(len(den))
    num_n[len(den) - len(num) + first :] = np.asarray(num[first:], dtype=float) / den[0]
    n = len(den) - 1
    a = np.vstack((-den_n[1:], np.eye(n - 1, n)))
    b = np.eye(n, 1)
    c = (num_n[1:] - num_n[0] * den_n[1:]).reshape(1, n)
    return (a, b, c, np.array([[num_n[0]]]))


@dataclass(frozen=True, slots=True)
class Fopdt:
    r"""First order plus dead time.

    .. math:: G(s) = \frac{k\, e^{-\theta s}}{\tau s + 1}

    Parameters
    ----------
    k : steady-state gain (output unit per input unit), finite and nonzero.
    tau_s : time constant :math:`\tau` in seconds, > 0.
    theta_s : dead time :math:`\theta` in seconds, >= 0; need not be a multiple of the sample time.
    """

    k: float
    tau_s: float
    theta_s: float = 0.0

    def __post_init__(self) -> None:
        _require_nonzero_gain(self.k)
        _require_positive("tau_s", self.tau_s)
        _require_dead_time(self.theta_s)

    @property
    def gain(self) -> float:
        """DC gain :math:`G(0) = k`."""
        return self.k

    @property
    def is_integrating(self) -> bool:
        """Always False: a first-order lag settles."""
        return False

    def to_state_space(self) -> StateSpace:
        r"""``(A, B, C, D)`` of :math:`k/(\tau s + 1)`, in controllable canonical form."""
        return _state_space((self.k,), (self.tau_s, 1.0))


@dataclass(frozen=True, slots=True)
class Sopdt:
    r"""Second order (two real lags) plus dead time.

    .. math:: G(s) = \frac{k\, e^{-\theta s}}{(\tau s + 1)(\tau_2 s + 1)}

    Parameters
    ----------
    k : steady-state gain, finite and nonzero.
    tau_s : first time constant :math:`\tau` in seconds, > 0.
    tau2_s : second time constant :math:`\tau_2` in seconds, > 0; ``None`` means equal to ``tau_s``,
        the critically damped :math:`k/(1 + \tau s)^2` of the AWO-DMC paper.
    theta_s : dead time in seconds, >= 0.
    """

    k: float
    tau_s: float
    tau2_s: float | None = None
    theta_s: float = 0.0

    def __post_init__(self) -> None:
        _require_nonzero_gain(self.k)
        _require_positive("tau_s", self.tau_s)
        if self.tau2_s is not None:
            _require_positive("tau2_s", self.tau2_s)
        _require_dead_time(self.theta_s)

    @property
    def gain(self) -> float:
        """DC gain :math:`G(0) = k`."""
        return self.k

    @property
    def is_integrating(self) -> bool:
        """Always False: two lags settle."""
        return False

    @property
    def time_constants_s(self) -> tuple[float, float]:
        r""":math:`(\tau, \tau_2)` with ``tau2_s=None`` resolved to ``tau_s``."""
        return (self.tau_s, self.tau_s if self.tau2_s is None else self.tau2_s)

    def to_state_space(self) -> StateSpace:
        r"""``(A, B, C, D)`` of :math:`k/((\tau s + 1)(\tau_2 s + 1))`, in controllable canonical form."""
        tau, tau2 = self.time_constants_s
        return _state_space((self.k,), (tau * tau2, tau + tau2, 1.0))


@dataclass(frozen=True, slots=True)
class TransferFunction:
    r"""A proper rational transfer function plus dead time, coefficients in descending powers of s.

    .. math:: G(s) = e^{-\theta s}\,
              \frac{b_0 s^m + \dots + b_m}{a_0 s^n + \dots + a_n}, \qquad m \le n,\ a_0 \ne 0

    The convention of :mod:`scipy.signal`: ``num=(2, 1), den=(3, 4, 1)`` is
    :math:`(2s + 1)/(3s^2 + 4s + 1)`. Leading zeros in ``num`` are allowed. A biproper TF
    (:math:`m = n`) has direct feedthrough; ``den=(a0,)`` is a static gain with no states.
    ``den[-1] == 0`` is an integrating plant: it simulates, but has no DC gain and no steady state
    other than zero.

    Parameters
    ----------
    num : numerator coefficients, finite, not all zero.
    den : denominator coefficients, finite, ``den[0] != 0``, ``len(den) >= len(num)`` once leading zeros
        of ``num`` are dropped.
    theta_s : dead time in seconds, >= 0.
    """

    num: tuple[float, ...]
    den: tuple[float, ...]
    theta_s: float = 0.0

    def __post_init__(self) -> None:
        # Coerce to tuples of floats so that equal models compare and hash equal whatever was passed.
        num = tuple(float(c) for c in self.num)
        den = tuple(float(c) for c in self.den)
        object.__setattr__(self, "num", num)
        object.__setattr__(self, "den", den)
        for name, coeffs in (("num", num), ("den", den)):
            if not coeffs:
                raise ValueError(f"{name} must have at least one coefficient, got {coeffs!r}")
            if not all(math.isfinite(c) for c in coeffs):
                raise ValueError(f"{name} coefficients must be finite, got {name}={coeffs!r}")
        if den[0] == 0.0:
            raise ValueError(f"den leading coefficient must be nonzero, got den={den!r}")
        if all(c == 0.0 for c in num):
            raise ValueError(f"num must have a nonzero coefficient, got num={num!r}")
        num_order = len(num) - 1 - next(i for i, c in enumerate(num) if c != 0.0)
        if num_order > len(den) - 1:
            raise ValueError(
                f"transfer function must be proper (numerator order {num_order} <= denominator order "
                f"{len(den) - 1}), got num={num!r}, den={den!r}"
            )
        _require_dead_time(self.theta_s)

    @property
    def is_integrating(self) -> bool:
        """True when :math:`D(0) = 0`: the plant has a pole at the origin."""
        return self.den[-1] == 0.0

    @property
    def gain(self) -> float:
        """DC gain :math:`G(0) = b_m / a_n`.

        Raises
        ------
        ValueError
            For an integrating plant, whose gain is unbounded.
        """
        if self.is_integrating:
            raise ValueError(
                f"integrating transfer function (den[-1] == 0) has no DC gain, got den={self.den!r}"
            )
        return self.num[-1] / self.den[-1]

    def to_state_space(self) -> StateSpace:
        """``(A, B, C, D)`` of :math:`N(s)/D(s)` in controllable canonical form; a static gain has none."""
        return _state_space(self.num, self.den)


PlantModel = Fopdt | Sopdt | TransferFunction
"""Any continuous plant that :class:`~plant_sim.discrete.DiscretePlant` can discretise."""
