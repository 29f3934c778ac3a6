"""Step-response models and the free-response update shared by the DMC and the model predictor.

A step-response model is the vector s₁…s_N: the output i samples after a unit step of the input,
with zero-order hold. The *free response* F_k[i] (i = 0…N) is the model's output at time k+i from
the moves made up to k−1; F_k[0] is ŷ(k). After a move Δu(k) it advances as

    F_{k+1}[i] = F_k[i+1] + s_{i+1}·Δu(k),   with F_k[N+1] = F_k[N] and s_{N+1} = s_N,

which is the full-memory form: every past move stays in F until the model has settled.

Closed-form step responses for FOPDT and SOPDT live here (numpy only). Transfer functions of any
order and recorded step tests are turned into step responses in :mod:`runtime.models`, which may use
scipy; the block only ever sees the resulting vector.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def fopdt_step(k: float, tau_s: float, theta_s: float, ts_s: float, n: int) -> FloatArray:
    """Unit step response of k·e^{−θs}/(τs+1) at t = i·Ts, i = 1…n.

    A held unit step is still a unit step, so sampling the continuous step response is the exact ZOH
    response: sᵢ = k·(1 − e^{−(i·Ts − θ)/τ}) for i·Ts > θ, else 0. Fractional θ/Ts is exact too.
    """
    t = np.arange(1, n + 1, dtype=float) * ts_s - theta_s
    tp = np.maximum(t, 0.0)
    return np.where(t > 0.0, k * (1.0 - np.exp(-tp / tau_s)), 0.0)


def sopdt_step(
    k: float, tau_s: float, tau2_s: float | None, theta_s: float, ts_s: float, n: int
) -> FloatArray:
    """Unit step response of k·e^{−θs}/((τ₁s+1)(τ₂s+1)) at t = i·Ts, i = 1…n (τ₂ = τ₁ if None).

    Equal time constants: k·(1 − (1 + t/τ)·e^{−t/τ}); distinct:
    k·(1 − (τ₁e^{−t/τ₁} − τ₂e^{−t/τ₂})/(τ₁ − τ₂)).
    """
    t2 = tau_s if tau2_s is None else tau2_s
    t = np.arange(1, n + 1, dtype=float) * ts_s - theta_s
    tp = np.maximum(t, 0.0)
    if math.isclose(tau_s, t2, rel_tol=1e-9):
        y = 1.0 - (1.0 + tp / tau_s) * np.exp(-tp / tau_s)
    else:
        y = 1.0 - (tau_s * np.exp(-tp / tau_s) - t2 * np.exp(-tp / t2)) / (tau_s - t2)
    return np.where(t > 0.0, k * y, 0.0)


def settling_samples(step: FloatArray, tolerance: float = 0.001) -> int:
    """Index (1-based sample count) after which |sᵢ − s_N| stays within tolerance·|s_N|."""
    final = float(step[-1])
    band = tolerance * abs(final) if final != 0.0 else tolerance
    outside = np.nonzero(np.abs(step - final) > band)[0]
    return int(outside[-1]) + 2 if outside.size else 1


def model_length(step_full: FloatArray, tolerance: float = 0.001, margin: int = 5) -> int:
    """Model length N: settled to ``tolerance`` plus ``margin`` samples (ALGORITHM.md §1)."""
    return min(len(step_full), settling_samples(step_full, tolerance) + margin)


def extended_step(step: FloatArray) -> FloatArray:
    """s₁…s_N followed by s_N: the vector added to F per unit move (see the module docstring)."""
    s = np.asarray(step, dtype=float)
    return np.concatenate((s, s[-1:]))


def advance(free: FloatArray, s_ext: FloatArray, du: float) -> None:
    """F_k → F_{k+1} in place, with the move actually applied."""
    free[:-1] = free[1:]  # numpy copies overlapping slices correctly
    if du != 0.0:
        free += s_ext * du


class FreeResponseViews:
    """Views into one free-response array, made once and reused while the array is the same.

    Slicing costs as much as the arithmetic on these short vectors; a block keeps one of these per
    state array it steps (views cannot live in the state: a deep copy would detach them).
    """

    __slots__ = ("free", "head", "horizon", "tail", "tmp")

    def __init__(self, free: FloatArray, p: int) -> None:
        self.free = free
        self.head = free[:-1]
        self.tail = free[1:]
        self.horizon = free[1 : p + 1]
        self.tmp = np.empty_like(free)

    def advance(self, s_ext: FloatArray, du: float) -> None:
        """F_k → F_{k+1} in place (see :func:`advance`)."""
        np.copyto(self.head, self.tail)
        if du != 0.0:
            np.multiply(s_ext, du, out=self.tmp)
            np.add(self.free, self.tmp, out=self.free)
