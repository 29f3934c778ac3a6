r"""The field device in simulated time: a :class:`~plant_sim.discrete.DiscretePlant` with I/O effects.

Signal path for the interval :math:`[kT_s, (k+1)T_s)`::

    apply(u) ──> u + w(k) ──> f(.) ──> dead time + G(s) ──> + y_offset ──> + disturbances(kT_s) ──> + n(k)
                 actuator     input                                        output steps,       measurement
                 noise        nonlinearity                                 ramps               noise
                                                                                               = measure()

- :math:`w(k) \sim N(0, \sigma_a^2)` and :math:`n(k) \sim N(0, \sigma_m^2)` are drawn once per sample,
  whether or not anyone reads them, from two independent child streams of
  ``numpy.random.default_rng(seed)``. So the sequences depend only on ``seed`` and ``k``: enabling one
  noise never changes the other's, and calling :meth:`PlantSimulator.measure` twice (or not at all)
  changes nothing.
- :meth:`PlantSimulator.apply` never raises on a bad value: like a field device, it ignores a
  non-finite write, holds the previous input and counts the rejection.
- :meth:`PlantSimulator.snapshot` / :meth:`PlantSimulator.restore` cover all state including the random
  generators, so a run split in two equals one run bitwise.
- On the fly, as an operator of a test rig would: :meth:`PlantSimulator.add_output_step` adds an output
  step and :meth:`PlantSimulator.set_noise_std` changes a noise's standard deviation, both from the next
  sample on (the current sample's measurement and deviates exist already). Changing a std scales the
  same unit deviates, so the other noise and the stream itself are unaffected.

A scan of a controller under test is ``y = sim.measure(); sim.apply(controller(y)); sim.advance()``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from plant_sim.discrete import DiscretePlant, PlantState
from plant_sim.effects import (
    Disturbance,
    NoiseState,
    NoiseStream,
    PiecewiseLinear,
    RampDisturbance,
    StepDisturbance,
)
from plant_sim.models import PlantModel

# The disturbances, the nonlinearity and NoiseState live in plant_sim.effects; imported from here as before.
__all__ = [
    "Disturbance",
    "NoiseState",
    "PiecewiseLinear",
    "PlantSimulator",
    "RampDisturbance",
    "SimulatorSnapshot",
    "StepDisturbance",
]


@dataclass(frozen=True, slots=True)
class SimulatorSnapshot:
    """Everything a :class:`PlantSimulator` needs to continue exactly; a plain immutable value.

    Parameters
    ----------
    k : sample index.
    u : held (commanded) input.
    rejected_input_count : non-finite writes ignored so far.
    plant : state of the discrete plant.
    measurement_noise, actuator_noise : stream states, ``None`` for a disabled noise.
    measurement_noise_now, actuator_noise_now : the deviates drawn for sample ``k``.
    output_steps : sum of the steps added by :meth:`PlantSimulator.add_output_step` that act at ``k``.
    output_steps_pending : sum of those that start at ``k + 1``.
    """

    k: int
    u: float
    rejected_input_count: int
    plant: PlantState
    measurement_noise: NoiseState | None
    actuator_noise: NoiseState | None
    measurement_noise_now: float
    actuator_noise_now: float
    output_steps: float = 0.0
    output_steps_pending: float = 0.0


def _require_std(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")


class PlantSimulator:
    r"""A plant as a field device on a fixed sample grid, in simulated time.

    Sample :math:`k` is the instant :math:`t = kT_s`. Within it, :meth:`measure` reads
    :math:`y(k)` and :meth:`apply` sets the input held over :math:`[kT_s, (k+1)T_s)`; :meth:`advance`
    integrates that interval exactly and moves to :math:`k + 1`. See the module docstring for the signal
    path.

    .. math::

        y_m(k) = y_\text{offset} + \left[G(s)\, f(u + w)\right](kT_s) + \textstyle\sum_j d_j(kT_s) + n(k)

    Parameters
    ----------
    model : the continuous plant.
    ts_s : sample time in seconds, > 0.
    u0 : initial input; the plant starts at rest there (:math:`y = y_\text{offset} + G(0) f(u_0)`).
    y_offset : output at zero effective input in steady state.
    measurement_noise_std : standard deviation of the additive measurement noise :math:`n(k)`.
    actuator_noise_std : standard deviation of the actuator noise :math:`w(k)` added to the input.
    disturbances : output disturbances, summed.
    input_nonlinearity : static :math:`f`, applied after the actuator noise; ``None`` is the identity.
    seed : seed of ``numpy.random.default_rng``; the two noises use independent child streams.
    """

    __slots__ = (
        "_act",
        "_dist_now",
        "_disturbances",
        "_k",
        "_meas",
        "_n_now",
        "_nonlinearity",
        "_plant",
        "_rejected",
        "_rng_act",
        "_rng_meas",
        "_steps",
        "_steps_pending",
        "_u",
        "_u_eff",
        "_w_now",
    )

    def __init__(
        self,
        model: PlantModel,
        ts_s: float,
        *,
        u0: float = 0.0,
        y_offset: float = 0.0,
        measurement_noise_std: float = 0.0,
        actuator_noise_std: float = 0.0,
        disturbances: Sequence[Disturbance] = (),
        input_nonlinearity: PiecewiseLinear | None = None,
        seed: int = 0,
    ) -> None:
        if not math.isfinite(u0):
            raise ValueError(f"u0 must be finite, got {u0!r}")
        _require_std("measurement_noise_std", measurement_noise_std)
        _require_std("actuator_noise_std", actuator_noise_std)
        self._plant = DiscretePlant(model, ts_s, y_offset=y_offset)
        self._disturbances = tuple(disturbances)
        self._nonlinearity = input_nonlinearity
        rng_meas, rng_act = np.random.default_rng(seed).spawn(2)
        # A disabled noise draws nothing: its stream would only cost time, and it is independent anyway.
        # The generators are kept so that set_noise_std can switch a noise on later.
        self._rng_meas = rng_meas
        self._rng_act = rng_act
        self._meas = NoiseStream(rng_meas, measurement_noise_std) if measurement_noise_std > 0.0 else None
        self._act = NoiseStream(rng_act, actuator_noise_std) if actuator_noise_std > 0.0 else None
        self._steps = 0.0
        self._steps_pending = 0.0
        self._u = float(u0)
        self._rejected = 0
        self._k = 0
        self._plant.initialise(self._shape(self._u))
        self._n_now = 0.0
        self._w_now = 0.0
        self._u_eff = 0.0
        self._dist_now = 0.0
        self._begin_sample()

    # -- description -------------------------------------------------------------------------------

    @property
    def plant(self) -> DiscretePlant:
        """The discretised plant (read it, do not step it: the simulator owns its state)."""
        return self._plant

    @property
    def ts_s(self) -> float:
        """Sample time in seconds."""
        return self._plant.ts_s

    @property
    def k(self) -> int:
        """Sample index."""
        return self._k

    @property
    def t_s(self) -> float:
        """Simulation time :math:`kT_s` in seconds."""
        return self._k * self._plant.ts_s

    @property
    def u(self) -> float:
        """The held (commanded) input, before actuator noise and nonlinearity."""
        return self._u

    @property
    def u_effective(self) -> float:
        """The input the plant sees over the current interval: :math:`f(u + w(k))`."""
        return self._u_eff

    @property
    def rejected_input_count(self) -> int:
        """How many non-finite writes :meth:`apply` has ignored."""
        return self._rejected

    @property
    def disturbances(self) -> tuple[Disturbance, ...]:
        """The configured output disturbances (the steps of :meth:`add_output_step` are state, not these)."""
        return self._disturbances

    @property
    def input_nonlinearity(self) -> PiecewiseLinear | None:
        """The static input nonlinearity :math:`f`; ``None`` is the identity."""
        return self._nonlinearity

    @property
    def measurement_noise_std(self) -> float:
        """Standard deviation of the measurement noise from the next sample on."""
        return 0.0 if self._meas is None else self._meas.std

    @property
    def actuator_noise_std(self) -> float:
        """Standard deviation of the actuator noise from the next sample on."""
        return 0.0 if self._act is None else self._act.std

    # -- on the fly ----------------------------------------------------------------------------------

    def add_output_step(self, magnitude: float) -> None:
        """Add an output step of ``magnitude`` from the next sample on, on top of the configured disturbances.

        Steps accumulate: two steps of 0.1 are one of 0.2.

        Raises
        ------
        ValueError
            If ``magnitude`` is not finite.
        """
        if not math.isfinite(magnitude):
            raise ValueError(f"magnitude must be finite, got {magnitude!r}")
        self._steps_pending += magnitude

    def set_noise_std(self, *, measurement: float | None = None, actuator: float | None = None) -> None:
        """Change the standard deviation of a noise from the next sample on; ``None`` leaves it as it is.

        A noise that was on keeps its stream (scaled by the new std, 0 included), so switching it back
        on resumes the same sequence. A noise that was off at construction starts its own stream at its
        first deviate. A :meth:`snapshot` then fits only a simulator with the same noises switched on.

        Raises
        ------
        ValueError
            If a value is negative or not finite.
        """
        if measurement is not None:
            _require_std("measurement", measurement)
            if self._meas is not None:
                self._meas.std = measurement
            elif measurement > 0.0:
                self._meas = NoiseStream(self._rng_meas, measurement)
        if actuator is not None:
            _require_std("actuator", actuator)
            if self._act is not None:
                self._act.std = actuator
            elif actuator > 0.0:
                self._act = NoiseStream(self._rng_act, actuator)

    # -- per sample ---------------------------------------------------------------------------------

    def measure(self) -> float:
        """The measured output :math:`y_m(k)`: true output plus this sample's measurement noise.

        Calling it twice in a sample returns the same value; the noise is drawn per sample, not per call.
        (Only a biproper plant without dead time reacts within the sample to an :meth:`apply`.)
        """
        return self._plant.output(self._u_eff) + self._dist_now + self._n_now

    def true_output(self) -> float:
        """The noise-free output at :math:`kT_s`, disturbances included."""
        return self._plant.output(self._u_eff) + self._dist_now

    def apply(self, u: float) -> None:
        """Hold ``u`` over the coming interval :math:`[kT_s, (k+1)T_s)` (and after, until the next write).

        A non-finite ``u`` is ignored: the previous input stays and :attr:`rejected_input_count` grows.
        """
        if not math.isfinite(u):
            self._rejected += 1
            return
        self._u = u
        self._u_eff = self._shape(u + self._w_now)

    def advance(self) -> None:
        """Integrate one sample interval with the held input and move to sample :math:`k + 1`."""
        self._plant.advance(self._u_eff)
        self._k += 1
        if self._steps_pending:
            self._steps += self._steps_pending
            self._steps_pending = 0.0
        self._begin_sample()

    # -- state -------------------------------------------------------------------------------------

    def snapshot(self) -> SimulatorSnapshot:
        """All state, random generators included, as a plain immutable value."""
        return SimulatorSnapshot(
            k=self._k,
            u=self._u,
            rejected_input_count=self._rejected,
            plant=self._plant.snapshot(),
            measurement_noise=None if self._meas is None else self._meas.snapshot(),
            actuator_noise=None if self._act is None else self._act.snapshot(),
            measurement_noise_now=self._n_now,
            actuator_noise_now=self._w_now,
            output_steps=self._steps,
            output_steps_pending=self._steps_pending,
        )

    def restore(self, snap: SimulatorSnapshot) -> None:
        """Continue from ``snap``, taken from a simulator built with the same arguments.

        Raises
        ------
        ValueError
            If ``snap`` does not fit this simulator (different plant size or noise configuration).
        """
        for name, stream, state in (
            ("measurement", self._meas, snap.measurement_noise),
            ("actuator", self._act, snap.actuator_noise),
        ):
            if (stream is None) != (state is None):
                raise ValueError(
                    f"snapshot {name} noise is {'off' if state is None else 'on'} "
                    f"but this simulator has it {'off' if stream is None else 'on'}"
                )
        self._plant.restore(snap.plant)
        if self._meas is not None and snap.measurement_noise is not None:
            self._meas.restore(snap.measurement_noise)
        if self._act is not None and snap.actuator_noise is not None:
            self._act.restore(snap.actuator_noise)
        self._k = snap.k
        self._u = snap.u
        self._rejected = snap.rejected_input_count
        self._n_now = snap.measurement_noise_now
        self._w_now = snap.actuator_noise_now
        self._steps = snap.output_steps
        self._steps_pending = snap.output_steps_pending
        self._u_eff = self._shape(self._u + self._w_now)
        self._dist_now = self._disturbance_at(self._k)

    # -- internals ---------------------------------------------------------------------------------

    def _shape(self, u: float) -> float:
        f = self._nonlinearity
        return u if f is None else f(u)

    def _disturbance_at(self, k: int) -> float:
        if not self._disturbances:
            return self._steps
        time_s = k * self._plant.ts_s
        total = self._steps
        for d in self._disturbances:
            total += d.value_at(time_s)
        return total

    def _begin_sample(self) -> None:
        """Draw this sample's noises and evaluate what depends only on :math:`k`."""
        self._n_now = 0.0 if self._meas is None else self._meas.draw()
        self._w_now = 0.0 if self._act is None else self._act.draw()
        self._u_eff = self._shape(self._u + self._w_now)
        self._dist_now = self._disturbance_at(self._k)
