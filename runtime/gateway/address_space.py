"""The gateway's address space, generated from the engine's :class:`~runtime.link.messages.Hello`.

Address space (controller ``CTRL1``, tag ``L1/MODE_BLK/TARGET``)::

    Objects/CTRL1                 Object    ns=<idx>;s=CTRL1
            └ L1                  Object    ns=<idx>;s=CTRL1.L1
              ├ MODE_BLK          Object    ns=<idx>;s=CTRL1.L1.MODE_BLK
              │ └ TARGET          Variable  ns=<idx>;s=CTRL1.L1.MODE_BLK.TARGET   Int32
              ├ PV                Variable  AnalogItemType, Double; properties EURange and
              │                             EngineeringUnits (ns=<idx>;s=CTRL1.L1.PV.EURange, …)
              └ ResetWeights      Method    no arguments

Every node gets a unique NodeId because :func:`check_hello` refuses a Hello that would not give
one (a path that is both a tag and the parent of others, a segment with a '.', ids twice).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

from asyncua import Server, ua

from edge.opcua.nodes import NodeInserter, Object, Variable, node_id, ns0
from runtime.gateway.served import KINDS, TagNode
from runtime.link.messages import Hello, MethodInfo, TagInfo


def _path_problems(paths: list[str]) -> list[str]:
    problems: list[str] = []
    objects: set[str] = set()
    leaves: set[str] = set()
    for path in paths:
        segments = path.split("/")
        if len(segments) < 2 or any(not s or "." in s for s in segments):
            problems.append(f"{path!r}: expected <object>/.../<name>, segments without '.'")
            continue
        objects.update("/".join(segments[:k]) for k in range(1, len(segments)))
        if path in leaves:
            problems.append(f"{path!r}: published twice")
        leaves.add(path)
    for path in sorted(objects & leaves):
        problems.append(f"{path!r}: is both a tag or method and the parent of others")
    return problems


def check_hello(hello: Hello, reserved: Collection[str] = ()) -> None:
    """Raise ``ValueError`` unless ``hello`` describes an address space with unique NodeIds.

    ``reserved`` are the paths of the gateway's own tags, which no engine tag may take.
    """
    problems: list[str] = []
    c = hello.controller
    if not c or "/" in c or "." in c:
        problems.append(f"controller: expected a name without '/' or '.', got {c!r}")
    ids = [t.id for t in hello.tags]
    if len(set(ids)) != len(ids):
        problems.append("tags: duplicate ids")
    for t in hello.tags:
        if t.writable and t.role not in ("operator", "engineer"):
            problems.append(f"{t.path!r}: writable, expected role 'operator' or 'engineer', got {t.role!r}")
    for m in hello.methods:
        if m.role not in ("operator", "engineer"):
            problems.append(f"{m.path!r}: expected role 'operator' or 'engineer', got {m.role!r}")
    for t in hello.tags:
        if t.path in reserved:
            problems.append(f"{t.path!r}: reserved for the gateway's own tag")
    problems += _path_problems([t.path for t in hello.tags] + [m.path for m in hello.methods])
    if problems:
        raise ValueError("engine hello does not describe a valid address space: " + "; ".join(problems))


MethodHandler = Callable[[str], Callable[..., Any]]
"""Given a method's path, the async handler asyncua calls for it."""


@dataclass
class AddressSpace:
    """The nodes built for one Hello: the root object and every tag's node by id and by NodeId, and
    the gateway's own tags by path (their values come from the gateway, never from the engine)."""

    root: ua.NodeId
    by_id: dict[int, TagNode] = field(default_factory=dict)
    by_nodeid: dict[ua.NodeId, TagNode] = field(default_factory=dict)
    methods: dict[ua.NodeId, MethodInfo] = field(default_factory=dict)
    own: dict[str, TagNode] = field(default_factory=dict)


class _Objects:
    """The object nodes a set of paths needs, each described once."""

    def __init__(self, controller: str, ns: int, root: ua.NodeId) -> None:
        self.controller, self.ns = controller, ns
        self.nodes = {"": root}
        self.items: list[Object] = []

    def nodeid(self, path: str) -> ua.NodeId:
        return nodeid_of(self.controller, path, self.ns)

    def parent_of(self, path: str) -> ua.NodeId:
        segments = path.split("/")
        for k in range(1, len(segments)):
            opath = "/".join(segments[:k])
            if opath not in self.nodes:
                self.nodes[opath] = self.nodeid(opath)
                parent = self.nodes["/".join(segments[: k - 1])]
                self.items.append(Object(self.nodes[opath], segments[k - 1], parent))
        return self.nodes["/".join(segments[:-1])]


def nodeid_of(controller: str, path: str, ns: int) -> ua.NodeId:
    """``CTRL1`` + ``L1/MODE_BLK/TARGET`` → ``ns=<ns>;s=CTRL1.L1.MODE_BLK.TARGET``."""
    return node_id(f"{controller}.{path.replace('/', '.')}" if path else controller, ns)


async def build(
    server: Server,
    ns: int,
    hello: Hello,
    handler: MethodHandler,
    known: Callable[[AddressSpace], None],
    *,
    historised: Callable[[TagInfo], bool] = lambda tag: False,
    own: Sequence[TagInfo] = (),
) -> AddressSpace:
    """Add the nodes of ``hello`` under ``Objects``, each tag with its initial (waiting) value.

    ``known`` gets the tag nodes before any client can see them, so the write path routes every
    write on them to the engine from the first moment (never a direct write to the node). The
    tags ``historised`` says yes to are served as historizing (HistoryRead in their access levels);
    ``own`` are the gateway's own read-only tags (their ids are not the engine's).
    """
    c = hello.controller
    root = nodeid_of(c, "", ns)
    objects = _Objects(c, ns, root)
    now = datetime.now(UTC)
    space = AddressSpace(root)
    variables: list[tuple[Variable, TagNode | None]] = []
    for tag, engine_tag in [*((t, True) for t in hello.tags), *((t, False) for t in own)]:
        parent = objects.parent_of(tag.path)
        node = TagNode(tag, objects.nodeid(tag.path), KINDS[tag.kind], now)
        var = Variable(
            node.nodeid,
            tag.path.rsplit("/", 1)[1],
            parent,
            node.kind.type,
            writable=tag.writable and engine_tag,
            doc=tag.doc,
            eu_range=tag.eu,
            unit=tag.unit or None,
            historizing=engine_tag and historised(tag),
        )
        variables.append((var, node if engine_tag else None))
        if engine_tag:
            space.by_id[tag.id] = node
            space.by_nodeid[node.nodeid] = node
        else:
            space.own[tag.path] = node
    method_parents = [(m, objects.parent_of(m.path)) for m in hello.methods]
    space.methods = {objects.nodeid(m.path): m for m in hello.methods}
    known(space)
    # Straight into the address space, as one AddNodes call and a server write of each engine
    # tag's waiting value would leave it (edge.opcua.nodes.NodeInserter), in one go: no client
    # sees a half-built space. The gateway's own tags keep their type's default until shown.
    inserter = NodeInserter(server)
    inserter.object(Object(root, c, ns0(ua.ObjectIds.ObjectsFolder), reference=ua.ObjectIds.Organizes), ns)
    for obj in objects.items:
        inserter.object(obj, ns)
    for var, served in variables:
        inserter.variable(var, ns, served.data_value(now) if served is not None else None)
    for m, parent in method_parents:
        inserter.method(objects.nodeid(m.path), m.path.rsplit("/", 1)[1], parent, ns, handler(m.path), m.doc)
    return space
