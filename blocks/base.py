"""The shape every function block has: a declared interface, parameters, explicit state, one step.

A block is a class with

- ``INPUTS`` / ``OUTPUTS``: tuples of :class:`Port` — the block's interface as data. The runtime
  checks wiring against them when a configuration loads (unknown port, kind mismatch, unused output,
  algebraic loop) and never at scan time.
- ``FEEDTHROUGH``: for each output, the inputs it reads *in the same step*. An output missing from
  the mapping depends on state only. This is what lets the runtime find algebraic loops before
  running (as bdsim does) and order the blocks once.
- ``initial_state() -> S``: a plain value (a dataclass of floats, ints and numpy arrays). The runtime
  copies it (``copy.deepcopy``) to snapshot, retain, replay or warm-restart a block.
- ``step(state, inputs) -> (outputs, new_state)``: one scan. ``inputs`` maps input names to scalars;
  ``outputs`` maps every output name to a scalar. Like ``scipy.signal.lfilter``'s ``zi -> zf`` the
  next state is returned; a block with a large state may update the given object in place and
  return it (the supervisory blocks do — at ~50k scans/s a copy per scan is the whole budget), so a
  caller that needs the old state keeps a copy, as :meth:`runtime.executor.Executor.snapshot` does.

Blocks are sampled at one fixed period, given to the constructor as ``ts_s``; there is no ``dt``
argument because a DMC model is only valid at the period it was built for.

An output marked ``next_scan`` is a function of the block's *new* state, delivered to its consumers
at the start of the next scan (the feedback variable of IEC 61131-3 FBD, the ``output(x)`` of a
sampled bdsim block). Such a connection never forms an algebraic loop and does not constrain the
execution order; every consumer, before or after the producer, reads the same value.

Port kinds: ``real`` (float), ``int``, ``bool``, ``status`` (an OPC UA StatusCode number, see
:mod:`blocks.status`). Process values travel as a ``real`` port with a sibling ``status`` port,
as 4diac's QI/QO pairs do.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, Protocol, TypeVar

PortKind = Literal["real", "int", "bool", "status"]

Inputs = Mapping[str, Any]
Outputs = dict[str, Any]

S = TypeVar("S")


@dataclass(frozen=True, slots=True)
class Port:
    """One typed port of a block.

    Parameters
    ----------
    name : port name, lower case (``pv``, ``sp``, ``out_hi_lim``).
    kind : value kind; wiring requires equal kinds at both ends.
    unit : engineering unit or a unit suffix such as ``1/s``; informative.
    default : value of an input that is neither connected nor set in the configuration.
    doc : one line for the port table and the OPC UA description.
    diagnostic : an output that may stay unconnected (published as a tag, not required by a loop).
    next_scan : an output computed from the new state and delivered at the next scan.
    pulse : an input that is a one-scan command (NaN / False when absent); the runtime resets an
        unconnected pulse input to its default after each scan.
    """

    name: str
    kind: PortKind = "real"
    unit: str = ""
    default: float | int | bool = 0.0
    doc: str = ""
    diagnostic: bool = False
    next_scan: bool = False
    pulse: bool = False


class Block(Protocol[S]):
    """Structural type of a function block (see the module docstring)."""

    INPUTS: ClassVar[tuple[Port, ...]]
    OUTPUTS: ClassVar[tuple[Port, ...]]
    FEEDTHROUGH: ClassVar[dict[str, tuple[str, ...]]]

    def initial_state(self) -> S: ...

    def step(self, state: S, inputs: Inputs) -> tuple[Outputs, S]: ...


def defaults(ports: tuple[Port, ...]) -> dict[str, Any]:
    """Default value of each input port, for unconnected inputs and for tests."""
    return {p.name: p.default for p in ports}
