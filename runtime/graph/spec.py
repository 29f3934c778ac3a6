"""A block graph as data, checked once when it is built.

A :class:`GraphSpec` names block instances, connections ``src.port -> dst.port``, initial values of
unconnected inputs (parameters an operator or engineer may later change by command), and the I/O
bindings: which inputs a plant read sets and which outputs a plant write takes.

:func:`compile_graph` checks everything at once and raises one :class:`WiringError` listing every
problem: unknown blocks and ports, a port used in the wrong direction, kind mismatches, an input
driven twice, parameters on connected or unknown inputs, outputs nobody uses (unless diagnostic or
exposed), and cycles. A cycle whose every connection carries a same-scan value is an algebraic loop
when it also runs through feedthrough paths inside the blocks, and is named port by port; a cycle
must be broken by a ``next_scan`` output. The execution order is computed here, once.
"""

from __future__ import annotations

import heapq
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from blocks.base import Block, Port
from edge.errors import WiringError

_REF = re.compile(r"^\s*([A-Za-z_][\w]*)\.([A-Za-z_][\w]*)\s*$")


def parse_ref(text: str) -> tuple[str, str]:
    """``"dmc.out"`` → ``("dmc", "out")``; raises ``ValueError`` on anything else."""
    m = _REF.match(text)
    if not m:
        raise ValueError(f"expected 'block.port', got {text!r}")
    return m.group(1), m.group(2)


@dataclass(frozen=True, slots=True)
class Connection:
    """``src.src_port -> dst.dst_port``."""

    src: str
    src_port: str
    dst: str
    dst_port: str

    @classmethod
    def parse(cls, text: str) -> Connection:
        """Parse ``"a.out -> b.in"``."""
        parts = text.split("->")
        if len(parts) != 2:
            raise ValueError(f"expected 'block.port -> block.port', got {text!r}")
        s, sp = parse_ref(parts[0])
        d, dp = parse_ref(parts[1])
        return cls(s, sp, d, dp)

    def __str__(self) -> str:
        return f"{self.src}.{self.src_port} -> {self.dst}.{self.dst_port}"


@dataclass(frozen=True, slots=True)
class IoInput:
    """A plant read channel: its value sets ``value`` and its status sets ``status`` (block.port).

    Either may be None: a status-only channel carries, for example, the result of the last write
    of an output (the output path's health).
    """

    value: str | None
    status: str | None = None


@dataclass
class GraphSpec:
    """Blocks, connections, parameters and I/O bindings of one controller."""

    blocks: dict[str, Block[Any]]
    connections: list[Connection]
    params: dict[str, Any] = field(default_factory=dict)
    io_inputs: dict[str, IoInput] = field(default_factory=dict)
    io_outputs: dict[str, str] = field(default_factory=dict)
    exposed: set[str] = field(default_factory=set)


@dataclass(frozen=True)
class CompiledGraph:
    """A checked graph: the spec plus the execution order and port tables."""

    spec: GraphSpec
    order: tuple[str, ...]
    inputs: Mapping[str, Mapping[str, Port]]
    outputs: Mapping[str, Mapping[str, Port]]
    driven: frozenset[tuple[str, str]]


def _table(ports: tuple[Port, ...], where: str, problems: list[str]) -> dict[str, Port]:
    table: dict[str, Port] = {}
    for p in ports:
        if p.name in table:
            problems.append(f"{where}: duplicate port {p.name!r}")
        table[p.name] = p
    return table


@dataclass
class _Wiring:
    """One check of a graph: its port tables, what drives each input, which outputs are used, and
    every problem found, in the order found. The checks share ``driven``: an input bound to the plant
    or given a parameter must not also be connected."""

    spec: GraphSpec
    ins: dict[str, dict[str, Port]]
    outs: dict[str, dict[str, Port]]
    problems: list[str]
    driven: dict[tuple[str, str], str] = field(default_factory=dict)
    used_outputs: set[tuple[str, str]] = field(default_factory=set)

    def port(self, block: str, port: str, direction: str, what: str) -> Port | None:
        """The ``direction`` ("in" or "out") port ``block.port``, or None with the problem noted."""
        if block not in self.spec.blocks:
            known = ", ".join(sorted(self.spec.blocks))
            self.problems.append(f"{what}: unknown block {block!r} (known: {known})")
            return None
        table = self.ins[block] if direction == "in" else self.outs[block]
        if port in table:
            return table[port]
        other = self.outs[block] if direction == "in" else self.ins[block]
        kind = "input" if direction == "in" else "output"
        if port in other:
            self.problems.append(
                f"{what}: {block}.{port} is an {'output' if direction == 'in' else 'input'}, not an {kind}"
            )
        else:
            self.problems.append(f"{what}: {block} has no {kind} {port!r} (has: {', '.join(sorted(table))})")
        return None

    def drive(self, key: tuple[str, str], by: str, what: str, ref: str) -> None:
        """Record that ``by`` drives input ``key`` (written ``ref``); a second driver is a problem."""
        if key in self.driven:
            self.problems.append(f"{what}: {ref} is already driven by {self.driven[key]}")
        self.driven[key] = by

    def check_connections(self) -> None:
        """Both ends exist in the right direction and agree in kind; each drives its input alone."""
        for c in self.spec.connections:
            sp = self.port(c.src, c.src_port, "out", f"connection {c}")
            dp = self.port(c.dst, c.dst_port, "in", f"connection {c}")
            if sp is not None and dp is not None and sp.kind != dp.kind:
                self.problems.append(
                    f"connection {c}: kind mismatch, {c.src}.{c.src_port} is {sp.kind},"
                    f" {c.dst}.{c.dst_port} is {dp.kind}"
                )
            self.drive((c.dst, c.dst_port), str(c), f"connection {c}", f"{c.dst}.{c.dst_port}")
            self.used_outputs.add((c.src, c.src_port))

    def check_io_inputs(self) -> None:
        """A plant read drives a real input with its value and a status input with its status."""
        for channel, io in self.spec.io_inputs.items():
            for ref, kind in ((io.value, "real"), (io.status, "status")):
                if ref is None:
                    continue
                b, p = parse_ref(ref)
                port = self.port(b, p, "in", f"I/O input {channel!r}")
                if port is not None and port.kind != kind:
                    self.problems.append(f"I/O input {channel!r}: {ref} is {port.kind}, expected {kind}")
                self.drive((b, p), f"I/O {channel}", f"I/O input {channel!r}", ref)

    def check_io_outputs(self) -> None:
        """Outputs a plant write takes, and exposed tags, must exist; they count as used."""
        refs = [(ref, f"I/O output {channel!r}") for channel, ref in self.spec.io_outputs.items()]
        refs += [(ref, f"exposed tag {ref!r}") for ref in self.spec.exposed]
        for ref, what in refs:
            b, p = parse_ref(ref)
            if self.port(b, p, "out", what) is not None:
                self.used_outputs.add((b, p))

    def check_params(self) -> None:
        """A parameter sets an input that exists and that nothing else drives."""
        for ref in self.spec.params:
            b, p = parse_ref(ref)
            if self.port(b, p, "in", f"parameter {ref!r}") is not None and (b, p) in self.driven:
                self.problems.append(f"parameter {ref!r}: the input is driven by {self.driven[(b, p)]}")

    def check_unused_outputs(self) -> None:
        """Every output is used, unless it is diagnostic; run after everything that uses outputs."""
        for name in self.spec.blocks:
            for pname, port in self.outs[name].items():
                if not port.diagnostic and (name, pname) not in self.used_outputs:
                    self.problems.append(
                        f"unused output {name}.{pname} (connect it, expose it, or mark it diagnostic)"
                    )


def compile_graph(spec: GraphSpec) -> CompiledGraph:
    """Check a graph and compute its execution order; raise :class:`WiringError` on any problem."""
    problems: list[str] = []
    ins: dict[str, dict[str, Port]] = {}
    outs: dict[str, dict[str, Port]] = {}
    for name, blk in spec.blocks.items():
        ins[name] = _table(blk.INPUTS, name, problems)
        outs[name] = _table(blk.OUTPUTS, name, problems)
    wiring = _Wiring(spec, ins, outs, problems)
    wiring.check_connections()
    wiring.check_io_inputs()
    wiring.check_io_outputs()
    wiring.check_params()
    wiring.check_unused_outputs()

    # Cycles are looked for even when other problems exist, over the connections that check.
    valid = [
        c for c in spec.connections if c.src_port in outs.get(c.src, {}) and c.dst_port in ins.get(c.dst, {})
    ]
    order = _order(spec, valid, outs, problems)
    if problems:
        raise WiringError(problems)
    return CompiledGraph(spec, order, ins, outs, frozenset(wiring.driven))


def _order(
    spec: GraphSpec, connections: list[Connection], outs: dict[str, dict[str, Port]], problems: list[str]
) -> tuple[str, ...]:
    """Topological order over same-scan connections (Kahn); cycles are reported with their ports."""
    same_scan = [c for c in connections if not outs[c.src][c.src_port].next_scan]
    succ: dict[str, set[str]] = {b: set() for b in spec.blocks}
    indeg: dict[str, int] = dict.fromkeys(spec.blocks, 0)
    for c in same_scan:
        if c.dst not in succ[c.src]:
            succ[c.src].add(c.dst)
            indeg[c.dst] += 1
    # Keep the configuration's block order among independent blocks: deterministic and readable.
    pos = {b: i for i, b in enumerate(spec.blocks)}
    # The ready block first in that order runs next: a heap of (position, block).
    ready = [(pos[b], b) for b, d in indeg.items() if d == 0]
    heapq.heapify(ready)
    order: list[str] = []
    while ready:
        _, b = heapq.heappop(ready)
        order.append(b)
        for d in succ[b]:
            indeg[d] -= 1
            if indeg[d] == 0:
                heapq.heappush(ready, (pos[d], d))
    if len(order) == len(spec.blocks):
        return tuple(order)
    stuck = {b for b in spec.blocks if b not in order}
    cycle = _find_cycle(stuck, same_scan)
    algebraic = _port_cycle(cycle, spec)
    if algebraic:
        problems.append("algebraic loop: " + " -> ".join(algebraic))
    else:
        path = " -> ".join(str(c) for c in cycle)
        problems.append(
            f"cycle between blocks {path}: blocks run once per scan, so break it with a next_scan output"
        )
    return ()


def _find_cycle(stuck: set[str], conns: list[Connection]) -> list[Connection]:
    # Blocks downstream of a cycle are stuck too; peel off those with no way forward until only
    # blocks that lead into a cycle remain, so the walk below always ends on one.
    nodes = set(stuck)
    while True:
        edges = [c for c in conns if c.src in nodes and c.dst in nodes]
        ends = nodes - {c.src for c in edges}
        if not ends:
            break
        nodes -= ends
    start = min(nodes)
    path: list[Connection] = []
    seen: dict[str, int] = {}
    node = start
    while node not in seen:
        seen[node] = len(path)
        nxt = next(c for c in edges if c.src == node)
        path.append(nxt)
        node = nxt.dst
    return path[seen[node] :]


def _port_cycle(cycle: list[Connection], spec: GraphSpec) -> list[str]:
    """If the block cycle also closes through feedthrough paths, the ports on it; else []."""
    names: list[str] = []
    for i, c in enumerate(cycle):
        nxt = cycle[(i + 1) % len(cycle)]
        blk = spec.blocks[c.dst]
        if c.dst_port not in blk.FEEDTHROUGH.get(nxt.src_port, ()):
            return []
        names += [f"{c.src}.{c.src_port}", f"{c.dst}.{c.dst_port}"]
    return names
