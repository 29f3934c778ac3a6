"""The scan of one graph over a batch of B independent cases in lockstep (:mod:`blocks.batch`).

The same compiled graph as :class:`runtime.graph.executor.Executor`, the same scan in the same
order — commands, plant read, blocks in order with their same-scan stores, ``next_scan`` stores,
pulse resets, plant write — with every value a ``(B,)`` array over the cases, or a plain value
when it is the same for all of them. A block with a batched step runs it; any other runs case by
case (:class:`blocks.batch.PerCase`). The plan is interpreted, not generated: a scan of a few
blocks over a thousand cases is array work, and a loop over eight blocks costs nothing beside it.

Simulated time only (a study): no snapshots, no staging, nothing live.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from blocks import status
from blocks.batch import PerCase, has_batch
from edge.errors import ConfigError
from runtime.graph.executor import Command, check_parameter
from runtime.graph.spec import CompiledGraph, parse_ref

_MISSING = (math.nan, status.BAD_NO_COMMUNICATION)

_Store = tuple[str, list[tuple[dict[str, Any], str]]]


class BatchExecutor:
    """Runs a compiled graph for ``size`` cases at once, one scan at a time.

    Parameters
    ----------
    graph : a graph from :func:`runtime.graph.compile_graph`.
    size : the number of cases B.
    keep : outputs ``(block, port)`` the caller reads after a scan, beyond what the graph itself
        consumes (a block that runs per case gathers only the outputs somebody reads).
    """

    def __init__(self, graph: CompiledGraph, size: int, *, keep: Iterable[tuple[str, str]] = ()) -> None:
        if size < 1:
            raise ValueError(f"a batch needs at least one case, got {size}")
        spec = graph.spec
        self.graph = graph
        self.size = size
        self.order = graph.order
        self._index = {n: i for i, n in enumerate(self.order)}
        self.inputs: dict[str, dict[str, Any]] = {
            name: {p: port.default for p, port in graph.inputs[name].items()} for name in self.order
        }
        for ref, value in spec.params.items():
            b, p = parse_ref(ref)
            self.inputs[b][p] = value
        read: dict[str, set[str]] = {name: set() for name in self.order}
        for c in spec.connections:
            read[c.src].add(c.src_port)
        for ref in spec.io_outputs.values():
            b, p = parse_ref(ref)
            read[b].add(p)
        for b, p in keep:
            if b not in read or p not in graph.outputs[b]:
                raise ConfigError(f"no output {b}.{p}")
            read[b].add(p)
        self._blocks: list[Any] = []
        for name in self.order:
            blk = spec.blocks[name]
            ports = [p.name for p in blk.OUTPUTS if p.name in read[name]]
            self._blocks.append(blk if has_batch(blk) else PerCase(blk, ports))
        self.states: list[Any] = [
            adapter.batch_state([spec.blocks[name].initial_state() for _ in range(size)])
            for name, adapter in zip(self.order, self._blocks, strict=True)
        ]
        self.outputs: list[dict[str, Any]] = [{} for _ in self.order]
        consumers: dict[str, dict[str, list[tuple[dict[str, Any], str]]]] = {}
        for c in spec.connections:
            consumers.setdefault(c.src, {}).setdefault(c.src_port, []).append(
                (self.inputs[c.dst], c.dst_port)
            )
        self._plan: list[tuple[int, list[_Store]]] = []
        self._delayed: list[tuple[int, _Store]] = []
        for i, name in enumerate(self.order):
            now: list[_Store] = []
            for port, dsts in consumers.get(name, {}).items():
                if graph.outputs[name][port].next_scan:
                    self._delayed.append((i, (port, dsts)))
                else:
                    now.append((port, dsts))
            self._plan.append((i, now))
        self._pulses = [
            (self.inputs[b], p, port.default)
            for b in self.order
            for p, port in graph.inputs[b].items()
            if port.pulse and (b, p) not in graph.driven
        ]
        self._io_in = [
            (ch, io.value and parse_ref(io.value), io.status and parse_ref(io.status))
            for ch, io in spec.io_inputs.items()
        ]
        self._io_out = [
            (ch, self._index[parse_ref(r)[0]], parse_ref(r)[1]) for ch, r in spec.io_outputs.items()
        ]
        self._commands: list[Command] = []
        self.scan_count = 0

    def submit(self, command: Command) -> None:
        """Queue a parameter write for the start of the next scan: one value for every case, or a
        ``(B,)`` array of one per case."""
        check_parameter(self.graph, command.block, command.port)
        v = command.value
        if isinstance(v, np.ndarray) and v.shape != (self.size,):
            raise ValueError(f"{command.block}.{command.port}: expected shape ({self.size},), got {v.shape}")
        self._commands.append(command)

    def position(self, block: str) -> int:
        """Index of a block in the execution order (and in :attr:`outputs` / :attr:`states`)."""
        return self._index[block]

    def output(self, block: str, port: str) -> Any:
        """An output after the last scan: a ``(B,)`` array, or one value for every case."""
        return self.outputs[self._index[block]][port]

    def case_states(self, block: str) -> list[Any]:
        """Every case's scalar state of ``block`` after the last scan."""
        i = self._index[block]
        states: list[Any] = self._blocks[i].case_states(self.states[i])
        return states

    def scan(self, reads: Mapping[str, tuple[Any, Any]]) -> dict[str, Any]:
        """One scan of every case with the plant read ``{channel: (values, statuses)}``; the write."""
        for cmd in self._commands:
            self.inputs[cmd.block][cmd.port] = cmd.value
        self._commands.clear()
        for ch, value_ref, status_ref in self._io_in:
            value, code = reads.get(ch, _MISSING)
            if value_ref:
                self.inputs[value_ref[0]][value_ref[1]] = value
            if status_ref:
                self.inputs[status_ref[0]][status_ref[1]] = code
        blocks, states, outputs, inputs = self._blocks, self.states, self.outputs, self.inputs
        for i, stores in self._plan:
            o, states[i] = blocks[i].step_batch(states[i], inputs[self.order[i]])
            outputs[i] = o
            for port, dsts in stores:
                v = o[port]
                for d, p in dsts:
                    d[p] = v
        for i, (port, dsts) in self._delayed:
            v = outputs[i][port]
            for d, p in dsts:
                d[p] = v
        for d, p, default in self._pulses:
            d[p] = default
        self.scan_count += 1
        return {ch: outputs[i][p] for ch, i, p in self._io_out}
