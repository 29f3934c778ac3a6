"""The per-scan logic, shared by simulated and live time.

One scan (:meth:`Executor.scan`):

1. apply the commands queued since the last scan (parameter writes), in order;
2. deliver the ``next_scan`` outputs of the previous scan;
3. set the I/O inputs from the plant read (value and status per channel);
4. run the blocks in the precomputed order, fanning each output out to its consumers;
5. reset unconnected pulse inputs to their defaults;
6. return the plant write (one value per I/O output channel).

Nothing here reads a clock or does I/O: the caller (the simulated-time runner, or the live scan
engine) owns both and passes the scan's read in and takes the write out. Wiring is resolved into
per-block input dictionaries and fan-out lists once, at construction, so a scan is a loop of
``step`` calls and dictionary stores.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from blocks import status
from runtime.errors import ConfigError
from runtime.graph import CompiledGraph, parse_ref

Targets = list[tuple[dict[str, Any], str]]


@dataclass(frozen=True, slots=True)
class Command:
    """Set input ``port`` of ``block`` to ``value`` at the start of the next scan."""

    block: str
    port: str
    value: Any


class Executor:
    """Runs a compiled graph one scan at a time.

    Parameters
    ----------
    graph : a graph from :func:`runtime.graph.compile_graph`.
    """

    def __init__(self, graph: CompiledGraph) -> None:
        spec = graph.spec
        self.graph = graph
        self.order = graph.order
        self._blocks = [spec.blocks[n] for n in self.order]
        self._index = {n: i for i, n in enumerate(self.order)}
        self.inputs: dict[str, dict[str, Any]] = {}
        for name in self.order:
            d = {p: port.default for p, port in graph.inputs[name].items()}
            self.inputs[name] = d
        for ref, value in spec.params.items():
            b, p = parse_ref(ref)
            self.inputs[b][p] = value
        self._pulse_defaults: list[tuple[dict[str, Any], str, Any]] = [
            (self.inputs[b], p, port.default)
            for b in self.order
            for p, port in graph.inputs[b].items()
            if port.pulse and (b, p) not in graph.driven
        ]
        self._fanout: list[list[tuple[str, Targets]]] = []
        self._delayed: list[list[tuple[str, Targets]]] = []
        for name in self.order:
            now: dict[str, Targets] = {}
            later: dict[str, Targets] = {}
            for c in spec.connections:
                if c.src != name:
                    continue
                bucket = later if graph.outputs[name][c.src_port].next_scan else now
                bucket.setdefault(c.src_port, []).append((self.inputs[c.dst], c.dst_port))
            self._fanout.append(list(now.items()))
            self._delayed.append(list(later.items()))
        self._pending_delayed: list[tuple[Any, Targets]] = []
        self._io_in: list[tuple[str, tuple[dict[str, Any], str], tuple[dict[str, Any], str] | None]] = []
        for channel, io in spec.io_inputs.items():
            vb, vp = parse_ref(io.value)
            st = None
            if io.status is not None:
                sb, sp = parse_ref(io.status)
                st = (self.inputs[sb], sp)
            self._io_in.append((channel, (self.inputs[vb], vp), st))
        self._io_out = [(ch, self._index[parse_ref(r)[0]], parse_ref(r)[1]) for ch, r in spec.io_outputs.items()]
        self.states: list[Any] = [blk.initial_state() for blk in self._blocks]
        self.outputs: list[dict[str, Any]] = [{} for _ in self._blocks]
        self._commands: list[Command] = []
        self.scan_count = 0

    # --- commands ----------------------------------------------------------------------------

    def check_command(self, block: str, port: str) -> None:
        """Raise :class:`ConfigError` unless ``block.port`` is a parameter (an undriven input)."""
        if block not in self.inputs or port not in self.inputs[block]:
            raise ConfigError(f"no input {block}.{port}")
        if (block, port) in self.graph.driven:
            raise ConfigError(f"{block}.{port} is driven by a connection, not a parameter")

    def submit(self, command: Command) -> None:
        """Queue a parameter write for the start of the next scan."""
        self.check_command(command.block, command.port)
        self._commands.append(command)

    def param(self, block: str, port: str) -> Any:
        """Current value of an input (a parameter or the last value delivered by a connection)."""
        return self.inputs[block][port]

    def output(self, block: str, port: str) -> Any:
        """Value of an output after the last scan."""
        return self.outputs[self._index[block]][port]

    def position(self, block: str) -> int:
        """Index of a block in the execution order (and in :attr:`outputs` / :attr:`states`)."""
        return self._index[block]

    def state(self, block: str) -> Any:
        """State of a block after the last scan."""
        return self.states[self._index[block]]

    # --- one scan ----------------------------------------------------------------------------

    def scan(self, reads: Mapping[str, tuple[float, int]]) -> dict[str, float]:
        """Run one scan with the plant read ``{channel: (value, status)}``; return the plant write."""
        if self._commands:
            for cmd in self._commands:
                self.inputs[cmd.block][cmd.port] = cmd.value
            self._commands.clear()
        if self._pending_delayed:
            for value, targets in self._pending_delayed:
                for d, p in targets:
                    d[p] = value
            self._pending_delayed.clear()
        for channel, (vd, vp), st in self._io_in:
            value, code = reads.get(channel, (math.nan, status.BAD_NO_COMMUNICATION))
            vd[vp] = value
            if st is not None:
                st[0][st[1]] = code
        states = self.states
        outputs = self.outputs
        pending = self._pending_delayed
        for i, blk in enumerate(self._blocks):
            out, states[i] = blk.step(states[i], self.inputs[self.order[i]])
            outputs[i] = out
            for name, targets in self._fanout[i]:
                v = out[name]
                for d, p in targets:
                    d[p] = v
            for name, targets in self._delayed[i]:
                pending.append((out[name], targets))
        for d, p, default in self._pulse_defaults:
            d[p] = default
        self.scan_count += 1
        return {ch: outputs[i][p] for ch, i, p in self._io_out}

    # --- snapshot / restore --------------------------------------------------------------------

    def snapshot(self) -> dict[str, Any]:
        """Everything a warm restart or a replay needs: states, inputs, pending values, counters."""
        return copy.deepcopy(
            {
                "states": self.states,
                "inputs": {b: dict(d) for b, d in self.inputs.items()},
                "delayed": [(v, [(self._owner(d), p) for d, p in t]) for v, t in self._pending_delayed],
                "scan_count": self.scan_count,
            }
        )

    def restore(self, snap: Mapping[str, Any]) -> None:
        """Restore a :meth:`snapshot` (of an executor of the same graph)."""
        snap = copy.deepcopy(dict(snap))
        self.states = list(snap["states"])
        for b, d in snap["inputs"].items():
            self.inputs[b].update(d)
        self._pending_delayed = [(v, [(self.inputs[b], p) for b, p in t]) for v, t in snap["delayed"]]
        self.scan_count = int(snap["scan_count"])

    def _owner(self, d: dict[str, Any]) -> str:
        for b, dd in self.inputs.items():
            if dd is d:
                return b
        raise KeyError("input dictionary not owned by this executor")
