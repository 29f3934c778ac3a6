"""Plant models the controller is tested against, in simulated time.

- :mod:`plant_sim.models`: continuous plants as frozen dataclasses (:class:`Fopdt`, :class:`Sopdt`,
  :class:`TransferFunction`), dead time in seconds.
- :mod:`plant_sim.discrete`: :class:`DiscretePlant`, their exact zero-order-hold sampling, fractional
  dead times included, on state space and a matrix exponential (independently of the DMC's step-response
  code, and without scipy).
- :mod:`plant_sim.simulator`: :class:`PlantSimulator`, the field device: noise, disturbances, input
  nonlinearity, bad-write handling and snapshot/restore.
- :mod:`plant_sim.batch`: :class:`~plant_sim.batch.BatchSimulator`, many simulators stepped in lockstep
  on numpy arrays, each case to the bit as its own simulator (import it from there).
"""

from plant_sim.discrete import DiscretePlant, PlantState, split_dead_time
from plant_sim.models import Fopdt, PlantModel, Sopdt, StateSpace, TransferFunction
from plant_sim.simulator import (
    Disturbance,
    NoiseState,
    PiecewiseLinear,
    PlantSimulator,
    RampDisturbance,
    SimulatorSnapshot,
    StepDisturbance,
)

__all__ = [
    "DiscretePlant",
    "Disturbance",
    "Fopdt",
    "NoiseState",
    "PiecewiseLinear",
    "PlantModel",
    "PlantSimulator",
    "PlantState",
    "RampDisturbance",
    "SimulatorSnapshot",
    "Sopdt",
    "StateSpace",
    "StepDisturbance",
    "TransferFunction",
    "split_dead_time",
]
