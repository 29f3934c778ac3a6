r"""Exact zero-order-hold discretisation of a continuous plant with a (possibly fractional) dead time.

Deliberately independent of the DMC's step-response code, which uses closed-form exponentials: here
the rational part goes through a state-space realisation (:mod:`plant_sim.models`) and
:func:`scipy.linalg.expm`, so a bug in one cannot hide in the other. Only :mod:`scipy.linalg` is
loaded (a quarter of a second of the plant server's start; :mod:`scipy.signal` would be 1.4 s). Its
LAPACK calls are ≈ 20 µs with one BLAS thread, as ``softdcs`` runs every process; with OpenBLAS's
default of a thread per core they took 0.3–2.5 ms each on a loaded two-core machine.

Timing convention
-----------------
The input :math:`u(k)` is held over :math:`[kT_s, (k+1)T_s)`; :math:`y(k)` is the output at the instant
:math:`kT_s`. Hence :math:`y(i)` equals the continuous response to the staircase input sampled at
:math:`t = iT_s`, exactly (to rounding), for any dead time. A unit step applied at :math:`k = 0` to a
FOPDT with :math:`\theta = 10` s and :math:`T_s = 1` s gives :math:`y(0..10) = 0` and
:math:`y(11) = k(1 - e^{-T_s/\tau})`.

Dead time split (modified z-transform)
--------------------------------------
Write :math:`\theta = (d + \varepsilon) T_s` with integer :math:`d \ge 0` and :math:`0 \le \varepsilon < 1`.
During :math:`[kT_s, (k+1)T_s)` the delayed input :math:`v(t) = u(t - \theta)` is :math:`u(k-d-1)` for the
first :math:`\varepsilon T_s` and :math:`u(k-d)` for the rest, so

.. math::

    x(k+1) &= A_d\, x(k) + B_1\, u(k-d-1) + B_2\, u(k-d) \\
    y(k)   &= C\, x(k) + D\, v(kT_s), \qquad
              v(kT_s) = \begin{cases} u(k-d) & \varepsilon = 0 \\ u(k-d-1) & \varepsilon > 0 \end{cases}

    A_d = e^{AT_s}, \quad
    B_2 = \int_0^{(1-\varepsilon)T_s} e^{A\sigma}\,d\sigma\; B, \quad
    B_1 = e^{A(1-\varepsilon)T_s} \int_0^{\varepsilon T_s} e^{A\sigma}\,d\sigma\; B

Each integral is the top-right block of
:math:`\exp\left(\begin{bmatrix} A & B \\ 0 & 0 \end{bmatrix} t\right)` (Van Loan).
With :math:`\varepsilon = 0`, :math:`B_1 = 0` and this is the ordinary ZOH model with :math:`d` samples of
delay. :math:`v(kT_s)` takes the right-continuous value, as a step response does; it matters only for a
biproper plant (:math:`D \ne 0`), and with no dead time at all it is the input being applied at
:math:`k`.

Speed
-----
Everything is computed at construction. The delay line is a :class:`collections.deque` of fixed length
:math:`d + 2` holding :math:`u(k-d-2), \dots, u(k-1)`. For up to three states the update is unrolled
plain-float arithmetic (numpy's per-call overhead is several times the arithmetic at that size); larger
plants use numpy. The variant is chosen once, at construction.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from plant_sim.models import PlantModel

_GRID_RTOL = 1e-9
"""A dead time within this many samples (relative) of a multiple of ``ts_s`` counts as that multiple.

``0.3 / 0.1`` is ``2.9999999999999996`` in floating point; without snapping, a dead time meant to be
three samples would become ``d = 2, eps = 0.99999...``, which moves the feedthrough sample of a biproper
plant by a whole sample.
"""


@dataclass(frozen=True, slots=True)
class PlantState:
    r"""The complete state of a :class:`DiscretePlant` between samples, as plain floats.

    Parameters
    ----------
    x : state vector :math:`x(k)` of the rational part.
    u_history : the last :math:`d + 2` inputs :math:`u(k-d-2), \dots, u(k-1)`, oldest first.
    """

    x: tuple[float, ...]
    u_history: tuple[float, ...]


def _zoh_integral(a: np.ndarray, b: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    r""":math:`(e^{At}, \int_0^t e^{A\sigma} d\sigma\, B)` from one matrix exponential (Van Loan)."""
    n, m = b.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a * t
    aug[:n, n:] = b * t
    e = scipy.linalg.expm(aug)
    return e[:n, :n], e[:n, n:]


def split_dead_time(theta_s: float, ts_s: float) -> tuple[int, float]:
    r"""Split :math:`\theta = (d + \varepsilon) T_s` into whole samples and a fraction of one.

    Returns
    -------
    (d, eps) : ``d >= 0`` an int, ``0 <= eps < 1``; ``eps == 0.0`` exactly when :math:`\theta` is a
        multiple of :math:`T_s` to within a relative ``1e-9`` (floating-point division would otherwise
        turn ``0.3 / 0.1`` into 2.9999999999999996 samples).
    """
    ratio = theta_s / ts_s
    nearest = round(ratio)
    if abs(ratio - nearest) <= _GRID_RTOL * max(1.0, ratio):
        return int(nearest), 0.0
    whole = math.floor(ratio)
    return int(whole), ratio - whole


def _frozen(a: np.ndarray) -> np.ndarray:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


class DiscretePlant:
    r"""A continuous plant sampled exactly at ``ts_s`` under a zero-order hold, dead time included.

    .. math::

        x(k+1) = A_d x(k) + B_1 u(k-d-1) + B_2 u(k-d), \qquad
        y(k) = y_\text{offset} + C x(k) + D v(kT_s)

    (see the module docstring for :math:`B_1, B_2, v` and the timing convention). A stateful object for
    speed; :meth:`snapshot` / :meth:`restore` give its state as a plain value.

    Parameters
    ----------
    model : the continuous plant.
    ts_s : sample time in seconds, > 0.
    y_offset : constant added to the output: the output at zero input in steady state.

    Notes
    -----
    Starts at rest at zero input (:math:`y = y_\text{offset}`); call :meth:`initialise` to start
    elsewhere. ``u`` passed to :meth:`advance` must be finite; the caller
    (:class:`~plant_sim.simulator.PlantSimulator`) filters bad writes, so the hot path checks nothing.
    """

    __slots__ = (
        "_ad",
        "_ad_flat",
        "_advance",
        "_b1",
        "_b1_flat",
        "_b2",
        "_b2_flat",
        "_c",
        "_c_flat",
        "_d",
        "_delay_fraction",
        "_delay_samples",
        "_dv",
        "_hist",
        "_model",
        "_n",
        "_output",
        "_ts_s",
        "_v_index",
        "_x",
        "_y_offset",
    )

    def __init__(self, model: PlantModel, ts_s: float, *, y_offset: float = 0.0) -> None:
        if not (math.isfinite(ts_s) and ts_s > 0.0):
            raise ValueError(f"ts_s must be a finite positive number of seconds, got {ts_s!r}")
        if not math.isfinite(y_offset):
            raise ValueError(f"y_offset must be finite, got {y_offset!r}")
        self._model = model
        self._ts_s = float(ts_s)
        self._y_offset = float(y_offset)
        a, b, c, d = model.to_state_space()
        n = int(a.shape[0])
        self._n = n
        d_samples, eps = split_dead_time(model.theta_s, ts_s)
        self._delay_samples = d_samples
        self._delay_fraction = eps

        ad, _ = _zoh_integral(a, b, ts_s)
        phi_late, gamma_late = _zoh_integral(a, b, (1.0 - eps) * ts_s)
        _, gamma_early = _zoh_integral(a, b, eps * ts_s)
        self._ad = _frozen(ad)
        self._b1 = _frozen(phi_late @ gamma_early)
        self._b2 = _frozen(gamma_late)
        self._c = _frozen(c)
        self._d = _frozen(d)

        self._ad_flat = tuple(float(v) for v in self._ad.ravel())
        self._b1_flat = tuple(float(v) for v in self._b1.ravel())
        self._b2_flat = tuple(float(v) for v in self._b2.ravel())
        self._c_flat = tuple(float(v) for v in self._c.ravel())
        self._dv = float(self._d[0, 0])
        # Index into the history (before this sample's append) of v(kT_s); -1 means the input being
        # applied now, which only a plant without any dead time reads.
        self._v_index = 1 if eps > 0.0 else (2 if d_samples >= 1 else -1)

        self._x: list[float] = [0.0] * n
        self._hist: deque[float] = deque([0.0] * (d_samples + 2), maxlen=d_samples + 2)
        advance_by_order: dict[int, Callable[[float], None]] = {
            0: self._advance_0,
            1: self._advance_1,
            2: self._advance_2,
            3: self._advance_3,
        }
        output_by_order: dict[int, Callable[[float], float]] = {
            0: self._output_0,
            1: self._output_1,
            2: self._output_2,
            3: self._output_3,
        }
        self._advance = advance_by_order.get(n, self._advance_n)
        self._output = output_by_order.get(n, self._output_n)

    # -- description -------------------------------------------------------------------------------

    @property
    def model(self) -> PlantModel:
        """The continuous plant this was built from."""
        return self._model

    @property
    def ts_s(self) -> float:
        """Sample time in seconds."""
        return self._ts_s

    @property
    def y_offset(self) -> float:
        """Output at zero input in steady state."""
        return self._y_offset

    @property
    def order(self) -> int:
        """Number of states :math:`n` of the rational part."""
        return self._n

    @property
    def delay_samples(self) -> int:
        r"""Whole samples :math:`d` of the dead time :math:`\theta = (d + \varepsilon) T_s`."""
        return self._delay_samples

    @property
    def delay_fraction(self) -> float:
        r"""Fractional sample :math:`\varepsilon \in [0, 1)` of the dead time."""
        return self._delay_fraction

    @property
    def ad(self) -> np.ndarray:
        r""":math:`A_d = e^{AT_s}`, ``(n, n)``, read-only."""
        return self._ad

    @property
    def b1(self) -> np.ndarray:
        r""":math:`B_1`, weight of :math:`u(k-d-1)`, ``(n, 1)``, read-only; 0 if :math:`\varepsilon = 0`."""
        return self._b1

    @property
    def b2(self) -> np.ndarray:
        r""":math:`B_2`, the weight of :math:`u(k-d)`, ``(n, 1)``, read-only."""
        return self._b2

    @property
    def c(self) -> np.ndarray:
        """:math:`C`, ``(1, n)``, read-only."""
        return self._c

    @property
    def d(self) -> np.ndarray:
        """:math:`D` (direct feedthrough), ``(1, 1)``, read-only."""
        return self._d

    # -- state -------------------------------------------------------------------------------------

    def initialise(self, u0: float) -> None:
        r"""Put the plant at rest at constant input ``u0``: :math:`y = y_\text{offset} + G(0)\,u_0`.

        The states solve :math:`(I - A_d)\,x = (B_1 + B_2)\,u_0`, the equilibrium of the discrete model
        itself, so a constant input keeps them there to rounding; the delay line is filled with ``u0``.

        Raises
        ------
        ValueError
            If ``u0`` is not finite, or is nonzero for an integrating plant (no equilibrium exists).
        """
        if not math.isfinite(u0):
            raise ValueError(f"u0 must be finite, got {u0!r}")
        if self._n and u0 != 0.0 and self._model.is_integrating:
            raise ValueError(f"an integrating plant has no steady state at u0={u0!r}; only u0=0 is possible")
        if self._n and u0 != 0.0:
            rhs = (self._b1 + self._b2)[:, 0] * u0
            x = np.linalg.solve(np.eye(self._n) - self._ad, rhs)
            self._x[:] = [float(v) for v in x]
        else:
            self._x[:] = [0.0] * self._n
        self._hist.extend([float(u0)] * len(self._hist))

    def snapshot(self) -> PlantState:
        """The current state as a plain immutable value."""
        return PlantState(x=tuple(self._x), u_history=tuple(self._hist))

    def restore(self, state: PlantState) -> None:
        """Continue from ``state`` (from :meth:`snapshot` of a plant with the same model and ``ts_s``).

        Raises
        ------
        ValueError
            If the state's sizes do not fit this plant.
        """
        if len(state.x) != self._n or len(state.u_history) != len(self._hist):
            raise ValueError(
                f"state does not fit this plant: expected {self._n} states and {len(self._hist)} "
                f"past inputs, got {len(state.x)} and {len(state.u_history)}"
            )
        self._x[:] = [float(v) for v in state.x]
        self._hist.extend(float(v) for v in state.u_history)

    # -- per sample ---------------------------------------------------------------------------------

    def output(self, u: float) -> float:
        r"""The output :math:`y(k)` at the current sample instant :math:`kT_s`.

        Parameters
        ----------
        u : the input held over :math:`[kT_s, (k+1)T_s)`. Only a biproper plant with no dead time reads
            it (its output jumps with the input at :math:`kT_s`); for every other plant any value gives
            the same result.
        """
        return self._output(u)

    def advance(self, u: float) -> None:
        r"""Integrate over :math:`[kT_s, (k+1)T_s)` with ``u`` held: :math:`x(k) \to x(k+1)`.

        Parameters
        ----------
        u : the input :math:`u(k)`, finite.
        """
        self._advance(u)

    # The variants below are the same equations unrolled per state count; see the module docstring.

    def _v(self, u: float) -> float:
        i = self._v_index
        return u if i < 0 else self._hist[i]

    def _output_0(self, u: float) -> float:
        return self._y_offset + self._dv * self._v(u)

    def _output_1(self, u: float) -> float:
        (c0,) = self._c_flat
        return self._y_offset + c0 * self._x[0] + self._dv * self._v(u)

    def _output_2(self, u: float) -> float:
        c0, c1 = self._c_flat
        x0, x1 = self._x
        return self._y_offset + c0 * x0 + c1 * x1 + self._dv * self._v(u)

    def _output_3(self, u: float) -> float:
        c0, c1, c2 = self._c_flat
        x0, x1, x2 = self._x
        return self._y_offset + c0 * x0 + c1 * x1 + c2 * x2 + self._dv * self._v(u)

    def _output_n(self, u: float) -> float:
        return self._y_offset + math.fsum(map(float.__mul__, self._c_flat, self._x)) + self._dv * self._v(u)

    def _advance_0(self, u: float) -> None:
        self._hist.append(u)

    def _advance_1(self, u: float) -> None:
        h = self._hist
        h.append(u)
        x = self._x
        x[0] = self._ad_flat[0] * x[0] + self._b1_flat[0] * h[0] + self._b2_flat[0] * h[1]

    def _advance_2(self, u: float) -> None:
        h = self._hist
        h.append(u)
        v1 = h[0]
        v2 = h[1]
        a00, a01, a10, a11 = self._ad_flat
        p0, p1 = self._b1_flat
        q0, q1 = self._b2_flat
        x = self._x
        x0, x1 = x
        x[0] = a00 * x0 + a01 * x1 + p0 * v1 + q0 * v2
        x[1] = a10 * x0 + a11 * x1 + p1 * v1 + q1 * v2

    def _advance_3(self, u: float) -> None:
        h = self._hist
        h.append(u)
        v1 = h[0]
        v2 = h[1]
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = self._ad_flat
        p0, p1, p2 = self._b1_flat
        q0, q1, q2 = self._b2_flat
        x = self._x
        x0, x1, x2 = x
        x[0] = a00 * x0 + a01 * x1 + a02 * x2 + p0 * v1 + q0 * v2
        x[1] = a10 * x0 + a11 * x1 + a12 * x2 + p1 * v1 + q1 * v2
        x[2] = a20 * x0 + a21 * x1 + a22 * x2 + p2 * v1 + q2 * v2

    def _advance_n(self, u: float) -> None:
        h = self._hist
        h.append(u)
        x_next = self._ad @ np.asarray(self._x) + self._b1[:, 0] * h[0] + self._b2[:, 0] * h[1]
        self._x[:] = x_next.tolist()
