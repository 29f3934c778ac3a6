"""edge.opcua.nodes.NodeInserter builds exactly the nodes asyncua's AddNodes builds from the same
descriptions (objects, variables with their properties, methods): every attribute (in order, with
its value), every reference both ways, a method's callback.

Two servers, the same objects and variables: one through ``add_nodes(object_item / variable_items)``
followed by a server write of each variable's value and ``add_method`` with a Description written
after (what the gateway did before), one through the inserter; then every node that either added
is compared, with its parents' references.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, cast

import pytest
from asyncua import Server, ua
from asyncua.server.address_space import NodeData

from edge.opcua import values
from edge.opcua.nodes import (
    NodeInserter,
    Object,
    Variable,
    add_nodes,
    node_id,
    ns0,
    object_item,
    variable_items,
)

NS_URI = "urn:test:fast-nodes"


def _objects(ns: int) -> list[Object]:
    root = node_id("C", ns)
    return [
        Object(root, "C", ns0(ua.ObjectIds.ObjectsFolder), reference=ua.ObjectIds.Organizes),
        Object(node_id("C.L1", ns), "L1", root),
        Object(node_id("C.L1.MODE_BLK", ns), "MODE_BLK", node_id("C.L1", ns)),
        Object(node_id("C.Area", ns), "Area", root, folder=True),
    ]


def _variables(ns: int) -> list[Variable]:
    l1, mode, area = node_id("C.L1", ns), node_id("C.L1.MODE_BLK", ns), node_id("C.Area", ns)
    return [
        Variable(node_id("C.L1.PV", ns), "PV", l1, values.REAL, doc="process value", eu_range=(-5.0, 5.0),
                 unit="m3/h", historizing=True),
        Variable(node_id("C.L1.SP", ns), "SP", l1, values.REAL, writable=True, eu_range=(0.0, 1.0), unit=""),
        Variable(node_id("C.L1.U", ns), "U", l1, values.REAL, unit="%"),
        Variable(node_id("C.L1.A", ns), "A", l1, values.REAL, eu_range=(0.1, 2.0)),
        Variable(node_id("C.L1.BIAS", ns), "BIAS", l1, values.REAL),
        Variable(node_id("C.L1.MODE_BLK.TARGET", ns), "TARGET", mode, values.INT32, writable=True, doc="t"),
        Variable(node_id("C.L1.ADAPT_ENABLE", ns), "ADAPT_ENABLE", l1, values.BOOLEAN, writable=True),
        Variable(node_id("C.L1.BLOCK_ERR", ns), "BLOCK_ERR", l1, values.UINT32),
        Variable(node_id("C.Area.MSG", ns), "MSG", area, values.STRING, value="hello"),
        Variable(node_id("C.Area.ARR", ns), "ARR", area, values.ValueType(
            ua.VariantType.Double, ua.ObjectIds.Double, [0.0, 0.0, 0.0], frozenset({ua.VariantType.Double}), 3
        ), writable=True),
    ]  # fmt: skip


def _methods(ns: int) -> list[tuple[ua.NodeId, str, ua.NodeId, str]]:
    l1 = node_id("C.L1", ns)
    return [(node_id("C.L1.ResetWeights", ns), "ResetWeights", l1, "a = b = 1, n = 0"),
            (node_id("C.L1.Rearm", ns), "Rearm", l1, "")]  # fmt: skip


async def _call(parent: ua.NodeId) -> None:
    return None


def _served(var: Variable, i: int, now: datetime) -> ua.DataValue:
    """A value as the gateway serves it: Good for some, Bad (nulled by the server) for others."""
    t = var.type
    code = ua.StatusCodes.Good if i % 2 else ua.StatusCodes.BadWaitingForInitialData
    return ua.DataValue(
        Value=t.variant(t.default),
        StatusCode=ua.StatusCode(ua.UInt32(code)),
        SourceTimestamp=cast(ua.DateTime, now),
        ServerTimestamp=cast(ua.DateTime, now),
    )


async def _server() -> tuple[Server, int]:
    server = Server()
    await server.init()
    return server, await server.register_namespace(NS_URI)


def _same_attributes(a: NodeData, b: NodeData, stamped: bool) -> None:
    assert list(a.attributes) == list(b.attributes), a.nodeid
    for attr, av in a.attributes.items():
        x, y = av.value, b.attributes[attr].value
        assert x is not None and y is not None
        if stamped and attr == ua.AttributeIds.Value:  # made "now" by each server: present on both
            assert (x.SourceTimestamp is None) == (y.SourceTimestamp is None)
            assert (x.ServerTimestamp is None) == (y.ServerTimestamp is None)
            x = ua.DataValue(x.Value, x.StatusCode)
            y = ua.DataValue(y.Value, y.StatusCode)
        assert x == y, (a.nodeid, attr)


def _refs(data: NodeData) -> list[Any]:
    return [(r.ReferenceTypeId, r.IsForward, r.NodeId, r.BrowseName, r.DisplayName, r.NodeClass,
             r.TypeDefinition, type(r.TypeDefinition)) for r in data.references]  # fmt: skip


async def test_inserter_builds_what_add_nodes_builds() -> None:
    (sa, ns), (sb, nsb) = await _server(), await _server()
    assert ns == nsb
    now = datetime.now(UTC)
    objects, variables = _objects(ns), _variables(ns)
    served = {v.nodeid: _served(v, i, now) for i, v in enumerate(variables)}
    items = [
        object_item(o.nodeid, o.name, o.parent, ns, folder=o.folder, reference=o.reference) for o in objects
    ]
    items += [item for v in variables for item in variable_items(v, ns)]
    await add_nodes(sa, items)
    for v in variables:
        await sa.write_attribute_value(v.nodeid, served[v.nodeid])
    methods = _methods(ns)
    for nodeid, name, parent, doc in methods:
        method = await sa.get_node(parent).add_method(nodeid, ua.QualifiedName(name, ns), _call, [], [])
        if doc:
            await method.write_attribute(
                ua.AttributeIds.Description, ua.DataValue(ua.Variant(ua.LocalizedText(doc)))
            )
    inserter = NodeInserter(sb)
    for o in objects:
        inserter.object(o, ns)
    for v in variables:
        inserter.variable(v, ns, served[v.nodeid])
    for nodeid, name, parent, doc in methods:
        inserter.method(nodeid, name, parent, ns, _call, doc)

    a, b = sa.iserver.aspace, sb.iserver.aspace
    added = [item.RequestedNewNodeId for item in items] + [m[0] for m in methods]
    assert all(b[m[0]].call is _call and a[m[0]].call is _call for m in methods)
    assert [n for n in added if n not in b] == []
    assert len(a.keys()) == len(b.keys())
    for nodeid in added:
        _same_attributes(a[nodeid], b[nodeid], stamped=nodeid not in served)
        assert _refs(a[nodeid]) == _refs(b[nodeid]), nodeid
    objects_folder = ns0(ua.ObjectIds.ObjectsFolder)
    assert _refs(a[objects_folder]) == _refs(b[objects_folder])
    # a Bad value is stored null, as a server write stores it
    target = b[node_id("C.L1.PV", ns)].attributes[ua.AttributeIds.Value].value
    assert target is not None and target.Value == ua.Variant(None, ua.VariantType.Null)


async def test_inserter_refuses_what_add_nodes_refuses() -> None:
    server, ns = await _server()
    inserter = NodeInserter(server)
    root = _objects(ns)[0]
    inserter.object(root, ns)
    with pytest.raises(ua.uaerrors.BadNodeIdExists):
        inserter.object(root, ns)
    with pytest.raises(ua.uaerrors.BadParentNodeIdInvalid):
        inserter.object(Object(node_id("C.X", ns), "X", node_id("C.nowhere", ns)), ns)
