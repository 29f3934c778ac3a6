"""Blocks over a batch of B independent cases in lockstep: the robustness map's way of running.

A study runs the same loop against many plants (:mod:`runtime.studies.robustness`). One scan of
all cases at once costs about what one case costs in Python when the arithmetic is numpy over a
leading case axis — but only on the common path. So a block may offer, beside its scalar ``step``,

- ``batch_state(states) -> S``: the batch's state from B scalar states (each from
  ``initial_state()``), and ``case_states(S) -> list``: back, for snapshots and tests;
- ``step_batch(S, inputs) -> (outputs, S)``: one scan of every case. An input is a ``(B,)`` array,
  or a plain value when it is the same for every case (a parameter); an output likewise.

and nothing else changes: the scalar ``step`` stays the definition of the block. A batched step
runs the scan's common path as array arithmetic over the cases that take it — the same operations
in the same order, through the same function where the arithmetic is more than a line (the
weighting's linear map) — and every other case — a mode change, a limit and the QP, the first
scan, a setpoint change, the predictive check — through the scalar ``step`` itself, on a view of
that case's state (:class:`Stacked` rows). So a rare branch exists once; the common path is
written twice, as scalar and as array code, and each batched block is checked against its scalar
step, case by case and scan by scan, through its rare paths and in the whole loop
(``tests/test_batch.py``), and every run against the per-case run (``tests/test_map_batch.py``).

A block without a batched step runs per case through :class:`PerCase`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Sequence
from itertools import repeat
from typing import Any, ClassVar, Protocol

import numpy as np

from blocks.base import Inputs, Outputs, Port

Rows = slice | np.ndarray
"""Which cases a vectorised path works on: ``ALL`` or an index array."""

ALL = slice(None)

_DTYPE = {"real": np.float64, "int": np.int64, "bool": np.bool_, "status": np.int64}


class BatchBlock(Protocol):
    """What a block offers to run a batch (see the module docstring)."""

    def batch_state(self, states: Sequence[Any]) -> Any: ...

    def case_states(self, state: Any) -> list[Any]: ...

    def step_batch(self, state: Any, inputs: Inputs) -> tuple[Outputs, Any]: ...


def has_batch(block: object) -> bool:
    """Whether ``block`` has its own batched step."""
    return callable(getattr(block, "step_batch", None))


def dtype_of(port: Port) -> type[np.generic]:
    """The array type a port's values have in a batch."""
    return _DTYPE[port.kind]


class Stacked:
    """B scalar states of one dataclass as arrays, one per field (a 1-D array field becomes 2-D).

    ``state.out`` is the ``(B,)`` array of every case's ``out``. :meth:`row` gives case i's scalar
    state with its array fields as views into the stack (so a scalar step that updates them in
    place updates the batch), and :meth:`put` stores a scalar state's plain fields back.
    """

    def __init__(self, states: Sequence[Any]) -> None:
        if not states:
            raise ValueError("a batch needs at least one case")
        cls = type(states[0])
        names = tuple(f.name for f in dataclasses.fields(cls))
        arrays = {n: np.array([getattr(s, n) for s in states]) for n in names}
        object.__setattr__(self, "_cls", cls)
        object.__setattr__(self, "_names", names)
        object.__setattr__(self, "_arrays", arrays)
        object.__setattr__(self, "_sliding", {})
        object.__setattr__(self, "size", len(states))

    def __getattr__(self, name: str) -> Any:
        try:
            return self._arrays[name]
        except KeyError:
            raise AttributeError(name) from None

    def __setattr__(self, name: str, value: Any) -> None:
        if name not in self._arrays:
            raise AttributeError(f"{self._cls.__name__} has no field {name!r}")
        self._arrays[name][...] = value

    def __deepcopy__(self, memo: dict[int, Any]) -> Stacked:
        return Stacked(self.cases())

    def make_sliding(self, name: str, room: int) -> None:
        """Let the 2-D field ``name`` shift by :meth:`slide`: a window over a buffer ``room``
        columns wider, moved instead of copied (a copy once every ``room`` slides)."""
        a = self._arrays[name]
        buf = np.empty((a.shape[0], a.shape[1] + room))
        buf[:, : a.shape[1]] = a
        self._sliding[name] = [buf, 0]
        self._arrays[name] = buf[:, : a.shape[1]]

    def add_scratch(self, shape: tuple[int, ...]) -> None:
        """``scratch``: a work array of ``shape`` for the batched step (a fresh array of a few MB
        each scan would cost its page faults every time)."""
        object.__setattr__(self, "scratch", np.empty(shape))

    def slide(self, name: str) -> np.ndarray:
        """Every row of ``name`` shifted left by one, its last value held (``F[:-1] = F[1:]``);
        the field's new view."""
        buf, start = self._sliding[name]
        width = self._arrays[name].shape[1]
        if start + width == buf.shape[1]:
            buf[:, :width] = buf[:, start : start + width]
            start = 0
        start += 1
        view: np.ndarray = buf[:, start : start + width]
        view[:, -1] = view[:, -2]
        self._sliding[name][1] = start
        self._arrays[name] = view
        return view

    def row(self, i: int) -> Any:
        """Case ``i``'s state: plain values, and views into the stack for array fields."""
        kw = {n: (a[i] if a.ndim > 1 else a.item(i)) for n, a in self._arrays.items()}
        return self._cls(**kw)

    def put(self, i: int, state: Any) -> None:
        """Store case ``i``'s state (array fields are copied unless they are the row's views)."""
        for n, a in self._arrays.items():
            v = getattr(state, n)
            if a.ndim > 1:
                if v is not a[i] and not np.shares_memory(v, a[i]):
                    a[i] = v
            else:
                a[i] = v

    def cases(self) -> list[Any]:
        """Every case's state, copied out of the stack."""
        out = []
        for i in range(self.size):
            st = self.row(i)
            for n in self._names:
                v = getattr(st, n)
                if isinstance(v, np.ndarray):
                    setattr(st, n, v.copy())
            out.append(st)
        return out


def case_inputs(inputs: Inputs, i: int) -> dict[str, Any]:
    """Case ``i``'s inputs as the scalar step reads them (plain Python values)."""
    return {k: (v.item(i) if isinstance(v, np.ndarray) else v) for k, v in inputs.items()}


def take(inputs: Inputs, rows: Rows) -> Inputs:
    """The inputs of the cases ``rows`` (all of them: the same mapping)."""
    if isinstance(rows, slice):
        return inputs
    return {k: (v[rows] if isinstance(v, np.ndarray) else v) for k, v in inputs.items()}


def mask(value: Any, size: int) -> np.ndarray:
    """A condition over the cases as a ``(B,)`` boolean array (a plain bool applies to every case)."""
    if isinstance(value, np.ndarray):
        if value.dtype == np.bool_ and value.shape == (size,):
            return value
        return np.broadcast_to(value.astype(bool, copy=False), (size,))
    return np.full(size, bool(value))


def split(
    size: int,
    common: np.ndarray,
    vector: Callable[[Rows], Outputs],
    scalar: Callable[[int], Outputs],
    ports: Sequence[Port],
) -> Outputs:
    """One batched scan: ``vector(rows)`` for the cases on the common path, ``scalar(i)`` for each
    of the others; their outputs merged, one ``(B,)`` array per port.

    ``vector`` must update the state of exactly the cases ``rows`` (``ALL`` when every case is on
    the common path — the usual scan, done in place).
    """
    if common.all():
        # A value the same for every case stays one plain value (a 0-d array would not index).
        return {
            k: (v.item() if isinstance(v, np.ndarray) and v.ndim == 0 else v) for k, v in vector(ALL).items()
        }
    rare = np.flatnonzero(~common)
    outputs: dict[str, np.ndarray] = {p.name: np.empty(size, dtype=dtype_of(p)) for p in ports}
    if rare.size < size:
        rows = np.flatnonzero(common)
        for name, v in vector(rows).items():
            outputs[name][rows] = v
    for i in rare.tolist():
        for name, v in scalar(i).items():
            outputs[name][i] = v
    return outputs


class StackedBatch:
    """What a block whose state is a dataclass of numbers and 1-D arrays needs for a batch: its
    state as a :class:`Stacked`, and :meth:`step_rows`, the common path as arrays and the scalar
    ``step`` for the other cases. The block's ``step_batch`` only says which cases are common and
    what the common path does."""

    def batch_state(self, states: Sequence[Any]) -> Stacked:
        return Stacked(states)

    def case_states(self, state: Stacked) -> list[Any]:
        cases: list[Any] = state.cases()
        return cases

    def step_rows(
        self, state: Stacked, inputs: Inputs, common: np.ndarray, vector: Callable[[Rows], Outputs]
    ) -> tuple[Outputs, Stacked]:
        def scalar(i: int) -> Outputs:
            out, st = self.step(state.row(i), case_inputs(inputs, i))
            state.put(i, st)
            return out

        return split(state.size, common, vector, scalar, self.OUTPUTS), state

    # What the block itself defines (see blocks.base).
    OUTPUTS: ClassVar[tuple[Port, ...]]

    def step(self, state: Any, inputs: Inputs) -> tuple[Outputs, Any]:
        raise NotImplementedError


class PerCase:
    """A block without a batched step, run case by case: B scalar states and B ``step`` calls.

    Parameters
    ----------
    block : the scalar block.
    wanted : the outputs to gather into arrays (what the batch reads); the rest stay per case.
    """

    def __init__(self, block: Any, wanted: Sequence[str] | None = None) -> None:
        self.block = block
        ports = {p.name: p for p in block.OUTPUTS}
        self._wanted = tuple(wanted) if wanted is not None else tuple(ports)
        self._dtypes = [dtype_of(ports[n]) for n in self._wanted]

    def batch_state(self, states: Sequence[Any]) -> list[Any]:
        return list(states)

    def case_states(self, state: list[Any]) -> list[Any]:
        return list(state)

    def step_batch(self, state: list[Any], inputs: Inputs) -> tuple[Outputs, list[Any]]:
        size = len(state)
        names = list(inputs)
        columns: list[Iterator[Any] | list[Any]] = [
            v.tolist() if isinstance(v, np.ndarray) else repeat(v, size) for v in inputs.values()
        ]
        step = self.block.step
        wanted = self._wanted
        gathered: list[tuple[Any, ...]] = []
        rows = zip(*columns, strict=False) if columns else repeat((), size)
        for i, row in zip(range(size), rows, strict=False):
            out, state[i] = step(state[i], dict(zip(names, row, strict=True)))
            gathered.append(tuple(out[n] for n in wanted))
        outputs: Outputs = {}
        if gathered:
            for j, (name, dt) in enumerate(zip(wanted, self._dtypes, strict=True)):
                outputs[name] = np.fromiter((g[j] for g in gathered), dtype=dt, count=size)
        return outputs, state
