"""The per-scan logic, shared by simulated and live time.

One scan (:meth:`Executor.scan`):

1. apply the commands queued since the last scan (parameter writes), in order;
2. set the I/O inputs from the plant read (value and status per channel);
3. run the blocks in the precomputed order, storing each output into its consumers' inputs;
4. store the ``next_scan`` outputs (read by their consumers at the next scan);
5. reset unconnected pulse inputs to their defaults;
6. return the plant write (one value per I/O output channel).

Nothing here reads a clock or does I/O: the caller (the simulated-time runner, or the live scan
engine) owns both and passes the scan's read in and takes the write out. Wiring is resolved once,
at construction, into straight-line Python (``Executor.source``) — as a PLC compiles its function
block diagram — so a scan is ``step`` calls and dictionary stores with no interpretation of the graph.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import CodeType
from typing import Any

from blocks import status
from edge.errors import ConfigError
from runtime.graph.spec import CompiledGraph, parse_ref


@functools.lru_cache(maxsize=64)
def _compiled(source: str, filename: str) -> CodeType:
    # A study builds the same graph for run after run: compile its scan once per process.
    return compile(source, filename, "exec")


PART_STATEMENTS = 256
"""Statements (a block's step and its stores, a plant read, a reset) per generated function."""


@dataclass(slots=True)
class _Statement:
    """Lines of the generated scan that belong together, and the blocks whose input dictionaries
    (``ins``) and ``step`` (``steps``) they use."""

    lines: list[str] = field(default_factory=list)
    ins: set[int] = field(default_factory=set)
    steps: set[int] = field(default_factory=set)


def check_parameter(graph: CompiledGraph, block: str, port: str) -> None:
    """Raise :class:`ConfigError` unless ``block.port`` is a parameter of ``graph`` (an undriven input)."""
    if block not in graph.inputs or port not in graph.inputs[block]:
        raise ConfigError(f"no input {block}.{port}")
    if (block, port) in graph.driven:
        raise ConfigError(f"{block}.{port} is driven by a connection, not a parameter")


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
        self.states: list[Any] = [blk.initial_state() for blk in self._blocks]
        self.outputs: list[dict[str, Any]] = [{} for _ in self._blocks]
        self._io_out = [
            (ch, self._index[parse_ref(r)[0]], parse_ref(r)[1]) for ch, r in spec.io_outputs.items()
        ]
        self.source = self._generate()
        # repr() of a float default may be "nan" or "inf": the generated code needs those names.
        namespace: dict[str, Any] = {
            "_missing": (math.nan, status.BAD_NO_COMMUNICATION),
            "nan": math.nan,
            "inf": math.inf,
        }
        exec(_compiled(self.source, f"<scan of {len(self.order)} blocks>"), namespace)
        self._run = namespace["make_scan"](self)
        self._commands: list[Command] = []
        self._staged: list[Command] = []
        self._next: dict[tuple[str, str], Any] = {}
        self.scan_count = 0

    # --- commands ----------------------------------------------------------------------------

    def check_command(self, block: str, port: str) -> None:
        """Raise :class:`ConfigError` unless ``block.port`` is a parameter (an undriven input)."""
        check_parameter(self.graph, block, port)

    def submit(self, command: Command) -> None:
        """Queue a parameter write for the start of the next scan."""
        self.check_command(command.block, command.port)
        self._commands.append(command)
        self._next[command.block, command.port] = command.value

    def stage(self, command: Command) -> None:
        """Like :meth:`submit`, but held back until :meth:`release_staged`: :meth:`param_next` sees it,
        no scan applies it. A write is staged while it is made durable, and dropped if that fails."""
        self.check_command(command.block, command.port)
        self._staged.append(command)
        self._next[command.block, command.port] = command.value

    def release_staged(self) -> None:
        """Queue the staged commands for the next scan, in the order they were staged."""
        staged, self._staged = self._staged, []
        for cmd in staged:
            self._commands.append(cmd)
            self._next[cmd.block, cmd.port] = cmd.value

    def drop_staged(self) -> None:
        """Forget the staged commands: :meth:`param_next` is again what the queued commands make it."""
        self._staged = []
        self._next = {(c.block, c.port): c.value for c in self._commands}

    def param(self, block: str, port: str) -> Any:
        """Current value of an input (a parameter or the last value delivered by a connection)."""
        return self.inputs[block][port]

    def param_next(self, block: str, port: str) -> Any:
        """The value an input will have when the next scan starts: the last write queued for it since
        the last scan, else its current value."""
        key = (block, port)
        return self._next[key] if key in self._next else self.inputs[block][port]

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
            self._next = {(c.block, c.port): c.value for c in self._staged} if self._staged else {}
        self.scan_count += 1
        result: dict[str, float] = self._run(reads)
        return result

    def _generate(self) -> str:
        """Source of the scan: the wiring unrolled into straight-line code, compiled once.

        Blocks run in order; after each, its same-scan outputs are stored into the consumers'
        input dictionaries. ``next_scan`` outputs are stored after the last block, so every
        consumer reads them at the next scan. Then unconnected pulse inputs are reset.

        The statements, in that order, are cut into functions of :data:`PART_STATEMENTS` each
        (``part0``, ``part1``, …, called in turn by ``scan``), each binding only the blocks it
        touches: the compiler's cost grows faster than linearly with the names one function
        binds (7 s for 2000 loops in one function), and a call per part costs nothing per scan.
        """
        spec = self.graph.spec
        idx = {b: i for i, b in enumerate(self.order)}
        statements: list[_Statement] = []

        def target(ref: str | None, ins: set[int]) -> str:
            if ref is None:
                return "_"
            b, p = parse_ref(ref)
            ins.add(idx[b])
            return f"in{idx[b]}[{p!r}]"

        for channel, io in spec.io_inputs.items():
            st = _Statement()
            st.lines.append(
                f"{target(io.value, st.ins)}, {target(io.status, st.ins)} = reads.get({channel!r}, _missing)"
            )
            statements.append(st)
        # Each block's consumers, per output port, in connection order (one pass, not one per block).
        consumers: dict[str, dict[str, list[tuple[int, str]]]] = {}
        for c in spec.connections:
            consumers.setdefault(c.src, {}).setdefault(c.src_port, []).append((idx[c.dst], c.dst_port))
        delayed: list[_Statement] = []
        for i, name in enumerate(self.order):
            st = _Statement([f"o, states[{i}] = step{i}(states[{i}], in{i})", f"outputs[{i}] = o"], {i}, {i})
            for port, dsts in consumers.get(name, {}).items():
                store = " = ".join(f"in{j}[{p!r}]" for j, p in dsts) + " = "
                if self.graph.outputs[name][port].next_scan:
                    delayed.append(_Statement([f"{store}outputs[{i}][{port!r}]"], {j for j, _ in dsts}))
                else:
                    st.lines.append(f"{store}o[{port!r}]")
                    st.ins.update(j for j, _ in dsts)
            statements.append(st)
        statements.extend(delayed)
        for blk in self.order:
            for pname, in_port in self.graph.inputs[blk].items():
                if in_port.pulse and (blk, pname) not in self.graph.driven:
                    statements.append(
                        _Statement([f"in{idx[blk]}[{pname!r}] = {in_port.default!r}"], {idx[blk]})
                    )
        lines: list[str] = []
        parts = range(0, len(statements), PART_STATEMENTS)
        for k, first in enumerate(parts):
            chunk = statements[first : first + PART_STATEMENTS]
            lines += [f"def make_part{k}(ex):", "    states = ex.states", "    outputs = ex.outputs"]
            for i in sorted(set().union(*(st.steps for st in chunk))):
                lines.append(f"    step{i} = ex._blocks[{i}].step")
            for i in sorted(set().union(*(st.ins for st in chunk))):
                lines.append(f"    in{i} = ex.inputs[{self.order[i]!r}]")
            lines.append("    def part(reads):")
            lines += [f"        {line}" for st in chunk for line in st.lines]
            lines.append("    return part")
        lines += ["def make_scan(ex):", "    outputs = ex.outputs"]
        lines += [f"    part{k} = make_part{k}(ex)" for k in range(len(parts))]
        lines.append("    def scan(reads):")
        lines += [f"        part{k}(reads)" for k in range(len(parts))]
        writes = ", ".join(f"{ch!r}: outputs[{i}][{p!r}]" for ch, i, p in self._io_out)
        lines.append(f"        return {{{writes}}}")
        lines.append("    return scan")
        return "\n".join(lines) + "\n"

    # --- snapshot / restore --------------------------------------------------------------------

    def snapshot(self) -> dict[str, Any]:
        """Everything a warm restart or a replay needs: states, inputs, pending values, counters."""
        return copy.deepcopy(
            {
                "states": self.states,
                "inputs": {b: dict(d) for b, d in self.inputs.items()},
                "scan_count": self.scan_count,
            }
        )

    def restore(self, snap: Mapping[str, Any]) -> None:
        """Restore a :meth:`snapshot` (of an executor of the same graph)."""
        snap = copy.deepcopy(dict(snap))
        self.states[:] = snap["states"]
        for b, d in snap["inputs"].items():
            self.inputs[b].update(d)
        self.scan_count = int(snap["scan_count"])
