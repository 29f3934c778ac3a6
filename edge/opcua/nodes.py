"""Address-space builders: objects, variables and their properties as ``AddNodesItem`` batches.

Built as AddNodesItems rather than with asyncua's ``instantiate``: every attribute (DataType,
AccessLevel, Description, ValueRank) is right from the first moment a client can see the node, a
whole address space is one AddNodes call, and no optional placeholders (InstrumentRange,
EUNumberRange, ValuePrecision, Definition) are created with null values to mislead an HMI. The
result is the same as ``instantiate(..., instantiate_optional=False)`` plus an EngineeringUnits
property — and building 500 plant units takes a fraction of a second instead of a minute.

A real variable is served as:

- ``AnalogItemType`` with ``EURange`` (and ``EngineeringUnits`` when it has a unit), if it has a range;
- ``AnalogUnitType`` with ``EngineeringUnits`` (mandatory there, EURange absent), if it has only a unit;

(a Double only; an empty unit string is served as EngineeringUnits "not available", UnitId −1);
- ``BaseDataVariableType`` otherwise.

Properties get string NodeIds ``<variable>.EURange`` / ``<variable>.EngineeringUnits`` and
namespace-0 browse names, as Part 8 defines them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, cast

from asyncua import Server, ua
from asyncua.server.address_space import AttributeValue, NodeData

from edge.opcua.units import eu_information
from edge.opcua.values import ValueType


def ns0(identifier: int) -> ua.NodeId:
    """A numeric NodeId of namespace 0 (the standard's types and objects)."""
    return ua.NodeId(ua.Int32(identifier))


def node_id(identifier: str, ns: int) -> ua.NodeId:
    """A string NodeId in namespace ``ns``."""
    return ua.NodeId(ua.String(identifier), ua.Int16(ns))


def object_item(
    nodeid: ua.NodeId,
    name: str,
    parent: ua.NodeId,
    ns: int,
    *,
    folder: bool = False,
    reference: int = ua.ObjectIds.HasComponent,
) -> ua.AddNodesItem:
    """An Object (``BaseObjectType``, or ``FolderType`` organised by its parent)."""
    attrs = ua.ObjectAttributes()
    attrs.DisplayName = ua.LocalizedText(name)
    attrs.Description = ua.LocalizedText(name)
    attrs.EventNotifier = 0
    item = ua.AddNodesItem()
    item.RequestedNewNodeId = nodeid
    item.BrowseName = ua.QualifiedName(name, ns)
    item.NodeClass = ua.NodeClass.Object
    item.ParentNodeId = parent
    item.ReferenceTypeId = ns0(ua.ObjectIds.Organizes if folder else reference)
    item.TypeDefinition = ns0(ua.ObjectIds.FolderType if folder else ua.ObjectIds.BaseObjectType)
    item.NodeAttributes = attrs
    return item


@dataclass(frozen=True)
class Variable:
    """One variable to build: where it goes, its type, its access, and for analog values range and unit."""

    nodeid: ua.NodeId
    name: str
    parent: ua.NodeId
    type: ValueType
    value: Any = None
    writable: bool = False
    doc: str = ""
    eu_range: tuple[float, float] | None = None
    unit: str | None = None
    """The EngineeringUnits to serve; None serves none (an empty unit is served as "not available")."""
    historizing: bool = False
    """The server keeps its history: Historizing is set, and HistoryRead in both access levels."""

    @property
    def analog(self) -> bool:
        return self.type.vtype == ua.VariantType.Double and (
            self.eu_range is not None or self.unit is not None
        )

    @property
    def typedef(self) -> int:
        if not self.analog:
            return ua.ObjectIds.BaseDataVariableType
        return ua.ObjectIds.AnalogItemType if self.eu_range is not None else ua.ObjectIds.AnalogUnitType

    @property
    def access(self) -> int:
        access: int = ua.AccessLevel.CurrentRead.mask
        if self.writable:
            access |= ua.AccessLevel.CurrentWrite.mask
        if self.historizing:
            access |= ua.AccessLevel.HistoryRead.mask
        return access


def _variable_item(
    nodeid: ua.NodeId,
    bname: ua.QualifiedName,
    parent: ua.NodeId,
    value: ua.Variant,
    datatype: int,
    typedef: int,
    access: int,
    doc: str,
    reference: int,
    length: int | None = None,
    historizing: bool = False,
) -> ua.AddNodesItem:
    attrs = ua.VariableAttributes()
    attrs.DisplayName = ua.LocalizedText(bname.Name)
    attrs.Description = ua.LocalizedText(doc)
    attrs.DataType = ns0(datatype)
    attrs.Value = value
    attrs.ValueRank = ua.ValueRank.Scalar if length is None else ua.ValueRank.OneDimension
    attrs.ArrayDimensions = [] if length is None else [length]
    attrs.AccessLevel = access
    attrs.UserAccessLevel = access
    attrs.WriteMask = 0
    attrs.UserWriteMask = 0
    attrs.Historizing = historizing
    item = ua.AddNodesItem()
    item.RequestedNewNodeId = nodeid
    item.BrowseName = bname
    item.NodeClass = ua.NodeClass.Variable
    item.ParentNodeId = parent
    item.ReferenceTypeId = ns0(reference)
    item.TypeDefinition = ns0(typedef)
    item.NodeAttributes = attrs
    return item


def _property_item(parent: ua.NodeId, name: str, value: Any, datatype: int) -> ua.AddNodesItem:
    return _variable_item(
        node_id(f"{parent.Identifier!s}.{name}", parent.NamespaceIndex),
        ua.QualifiedName(name, 0),
        parent,
        ua.Variant(value, ua.VariantType.ExtensionObject),
        datatype,
        ua.ObjectIds.PropertyType,
        ua.AccessLevel.CurrentRead.mask,
        "",
        ua.ObjectIds.HasProperty,
    )


def variable_items(var: Variable, ns: int) -> list[ua.AddNodesItem]:
    """The variable and, for an analog value, its EURange / EngineeringUnits properties."""
    t = var.type
    value = t.variant(t.default if var.value is None else var.value)
    items = [
        _variable_item(
            var.nodeid,
            ua.QualifiedName(var.name, ns),
            var.parent,
            value,
            t.datatype,
            var.typedef,
            var.access,
            var.doc,
            ua.ObjectIds.HasComponent,
            t.length,
            var.historizing,
        )
    ]
    if var.analog and var.eu_range is not None:
        lo, hi = var.eu_range
        items.append(_property_item(var.nodeid, "EURange", ua.Range(Low=lo, High=hi), ua.ObjectIds.Range))
    if var.analog and var.unit is not None:
        items.append(
            _property_item(
                var.nodeid, "EngineeringUnits", eu_information(var.unit), ua.ObjectIds.EUInformation
            )
        )
    return items


async def add_nodes(server: Server, items: Sequence[ua.AddNodesItem]) -> None:
    """Add every item in one AddNodes call; raise on the first item the server refused."""
    for result in await server.iserver.isession.add_nodes(list(items)):
        result.StatusCode.check()


# --- the same nodes, put straight into the address space -------------------------------------------


@dataclass(frozen=True)
class Object:
    """One object to build (what :func:`object_item` describes as an AddNodes item)."""

    nodeid: ua.NodeId
    name: str
    parent: ua.NodeId
    folder: bool = False
    reference: int = ua.ObjectIds.HasComponent


_HAS_TYPE_DEFINITION = ns0(ua.ObjectIds.HasTypeDefinition)
_NO_TYPEDEF = ua.ExpandedNodeId()
"""A method's: no HasTypeDefinition reference, and the null ExpandedNodeId in its parent's reference to it."""
_TARGET_ATTRS = (ua.AttributeIds.NodeClass, ua.AttributeIds.BrowseName, ua.AttributeIds.DisplayName)


def _attribute(data: NodeData, attr: int) -> Any:
    stored = data.attributes[ua.AttributeIds(attr)].value
    return stored.Value.Value if stored is not None and stored.Value is not None else None


def _typedef_of(nodeclass: Any, typedef: ua.NodeId | None) -> ua.ExpandedNodeId | ua.NodeId:
    """What a reference to a node of ``nodeclass`` carries as TypeDefinition (asyncua: only an
    Object's or a Variable's; else the null ExpandedNodeId)."""
    if nodeclass in (ua.NodeClass.Object, ua.NodeClass.Variable) and typedef is not None:
        return typedef
    return ua.ExpandedNodeId()  # one per target, shared by the references to it (never changed)


@dataclass(frozen=True, slots=True)
class _Target:
    """An existing node as a reference to it shows it (asyncua reads these on every AddNodes item)."""

    data: NodeData
    nodeclass: Any
    bname: Any
    dname: Any
    typedef: ua.NodeId | ua.ExpandedNodeId
    """The TypeDefinition a reference to it carries."""


@dataclass(frozen=True, slots=True)
class _Kind:
    """A variable's description but where it is and its value: the key of its :class:`_Shape`."""

    name: str
    ns: int
    datatype: int
    typedef: int
    access: int
    doc: str
    reference: int
    length: int | None
    historizing: bool


@dataclass(frozen=True, slots=True)
class _Shape:
    """What every node of one kind shares: its attributes but NodeId and Value (in asyncua's order),
    and what the references to it show."""

    attrs: dict[ua.AttributeIds, ua.DataValue]
    bname: ua.QualifiedName
    display: ua.LocalizedText
    nodeclass: ua.NodeClass
    reference: ua.NodeId
    typedef: ua.NodeId


class NodeInserter:
    """Puts objects and variables into a server's address space exactly as one AddNodes call of
    their :func:`object_item` / :func:`variable_items` would, at a fraction of the cost.

    asyncua's AddNodes path costs about 300 µs a node (every attribute through the service's
    generic machinery, each parent's references searched per child): a minute for the 186k nodes
    of 2000 loops. Here each node gets the same attributes, in the same order, with the same
    values, and the same references both ways (``tests/test_fast_nodes.py`` compares every node
    with asyncua's own result). What differs is only sharing: an attribute value that is the same
    on many nodes (a DataType, a browse name, a description) is one immutable ``DataValue`` read by
    all of them — asyncua replaces a stored ``DataValue`` on every write, it never changes one.
    Refusals are asyncua's: a NodeId that exists, a parent or type definition that does not.
    """

    def __init__(self, server: Server) -> None:
        self.aspace = server.iserver.aspace
        self._shared: dict[tuple[Any, ...], ua.DataValue] = {}
        self._targets: dict[ua.NodeId, _Target] = {}
        self._properties: dict[tuple[str, Any], ua.DataValue] = {}
        self._nulled: dict[tuple[Any, ...], ua.DataValue] = {}
        self._shapes: dict[Any, _Shape] = {}

    def _dv(self, value: Any, vtype: ua.VariantType, is_array: bool = False) -> ua.DataValue:
        key = (vtype, is_array, type(value), repr(value))
        dv = self._shared.get(key)
        if dv is None:
            dv = self._shared[key] = ua.DataValue(ua.Variant(value, vtype, is_array=is_array))
        return dv

    def _target(self, nodeid: ua.NodeId, missing: int) -> _Target:
        """What a reference to an existing node carries; ``missing``: the status if there is none."""
        found = self._targets.get(nodeid)
        if found is None:
            data = self.aspace.get(nodeid)
            if data is None:
                ua.StatusCode(ua.UInt32(missing)).check()
                raise AssertionError("unreachable: check() raised")
            typedef = None
            for ref in data.references:
                if ref.IsForward and ref.ReferenceTypeId == _HAS_TYPE_DEFINITION:
                    typedef = ref.NodeId
                    break
            nodeclass, bname, dname = (_attribute(data, a) for a in _TARGET_ATTRS)
            # Asked only of complete nodes (a parent once built, a type), which stay as they are.
            found = self._targets[nodeid] = _Target(
                data, nodeclass, bname, dname, _typedef_of(nodeclass, typedef)
            )
        return found

    def _node(
        self, nodeid: ua.NodeId, parent: ua.NodeId, shape: _Shape, value: ua.DataValue | None
    ) -> NodeData:
        aspace = self.aspace
        if nodeid in aspace:
            ua.StatusCode(ua.UInt32(ua.StatusCodes.BadNodeIdExists)).check()
        up = self._target(parent, ua.StatusCodes.BadParentNodeIdInvalid)
        typed = shape.typedef is not _NO_TYPEDEF
        kind = self._target(shape.typedef, ua.StatusCodes.BadTypeDefinitionInvalid) if typed else None
        data = NodeData(nodeid)
        a = data.attributes
        a[ua.AttributeIds.NodeId] = AttributeValue(ua.DataValue(ua.Variant(nodeid, ua.VariantType.NodeId)))
        for attr, dv in shape.attrs.items():
            a[attr] = AttributeValue(dv)
        if value is not None:
            a[ua.AttributeIds.Value] = AttributeValue(value)
        aspace[nodeid] = data
        up.data.references.append(
            ua.ReferenceDescription(
                shape.reference, True, nodeid, shape.bname, shape.display, shape.nodeclass, shape.typedef
            )
        )
        data.references.append(
            ua.ReferenceDescription(
                shape.reference, False, parent, up.bname, up.dname, up.nodeclass, up.typedef
            )
        )
        if kind is not None:
            data.references.append(
                ua.ReferenceDescription(
                    _HAS_TYPE_DEFINITION,
                    True,
                    shape.typedef,
                    kind.bname,
                    kind.dname,
                    kind.nodeclass,
                    kind.typedef,
                )
            )
        return data

    def _shaped(self, key: Any, make: Callable[[], _Shape]) -> _Shape:
        shape = self._shapes.get(key)
        if shape is None:
            shape = self._shapes[key] = make()
        return shape

    def _head(self, bname: ua.QualifiedName, nodeclass: ua.NodeClass) -> dict[ua.AttributeIds, ua.DataValue]:
        return {
            ua.AttributeIds.BrowseName: self._dv(bname, ua.VariantType.QualifiedName),
            ua.AttributeIds.NodeClass: self._dv(nodeclass, ua.VariantType.Int32),
        }

    def object(self, obj: Object, ns: int) -> None:
        """The object :func:`object_item` describes."""
        key = ("object", obj.name, ns, obj.folder, obj.reference)
        self._node(obj.nodeid, obj.parent, self._shaped(key, lambda: self._object_shape(obj, ns)), None)

    def _object_shape(self, obj: Object, ns: int) -> _Shape:
        text = ua.LocalizedText(obj.name)
        bname = ua.QualifiedName(obj.name, ns)
        attrs = {
            **self._head(bname, ua.NodeClass.Object),
            ua.AttributeIds.Description: self._dv(text, ua.VariantType.LocalizedText),
            ua.AttributeIds.DisplayName: self._dv(text, ua.VariantType.LocalizedText),
            ua.AttributeIds.EventNotifier: self._dv(0, ua.VariantType.Byte),
            ua.AttributeIds.UserWriteMask: self._dv(0, ua.VariantType.UInt32),
            ua.AttributeIds.WriteMask: self._dv(0, ua.VariantType.UInt32),
        }
        return _Shape(
            attrs, bname, text, ua.NodeClass.Object,
            ns0(ua.ObjectIds.Organizes if obj.folder else obj.reference),
            ns0(ua.ObjectIds.FolderType if obj.folder else ua.ObjectIds.BaseObjectType),
        )  # fmt: skip

    def method(
        self,
        nodeid: ua.NodeId,
        name: str,
        parent: ua.NodeId,
        ns: int,
        call: Callable[..., Any],
        doc: str = "",
    ) -> None:
        """A method without arguments, as ``parent.add_method(nodeid, name, call, [], [])`` makes
        it, with ``doc`` (if any) written as its Description after."""
        text = ua.LocalizedText(name)
        bname = ua.QualifiedName(name, ns)
        shape = self._shaped(("method", name, ns, doc), lambda: _Shape(
            {
                **self._head(bname, ua.NodeClass.Method),
                ua.AttributeIds.Description: self._dv(ua.LocalizedText(doc) if doc else text,
                                                      ua.VariantType.LocalizedText),
                ua.AttributeIds.DisplayName: self._dv(text, ua.VariantType.LocalizedText),
                ua.AttributeIds.Executable: self._dv(True, ua.VariantType.Boolean),
                ua.AttributeIds.UserExecutable: self._dv(True, ua.VariantType.Boolean),
                ua.AttributeIds.UserWriteMask: self._dv(0, ua.VariantType.UInt32),
                ua.AttributeIds.WriteMask: self._dv(0, ua.VariantType.UInt32),
            },
            bname, text, ua.NodeClass.Method, ns0(ua.ObjectIds.HasComponent), _NO_TYPEDEF,
        ))  # fmt: skip
        self._node(nodeid, parent, shape, None).call = call

    def variable(self, var: Variable, ns: int, value: ua.DataValue | None = None) -> None:
        """The variable and properties :func:`variable_items` describes; ``value``, if given, is
        its Value as a server write of it would store it (else the type's default, stamped now)."""
        t = var.type
        if value is None:
            value = self._initial(t.variant(t.default if var.value is None else var.value))
        kind = _Kind(var.name, ns, t.datatype, var.typedef, var.access, var.doc, ua.ObjectIds.HasComponent,
                     t.length, var.historizing)  # fmt: skip
        self._variable(var.nodeid, var.parent, kind, value)
        if var.analog and var.eu_range is not None:
            lo, hi = var.eu_range
            self._property(
                var.nodeid, "EURange", var.eu_range, lambda: ua.Range(Low=lo, High=hi), ua.ObjectIds.Range
            )
        if var.analog and var.unit is not None:
            unit = var.unit
            self._property(
                var.nodeid, "EngineeringUnits", unit, lambda: eu_information(unit), ua.ObjectIds.EUInformation
            )

    def _initial(self, variant: ua.Variant) -> ua.DataValue:
        now = cast(ua.DateTime, datetime.now(UTC))
        return ua.DataValue(
            variant, SourceTimestamp=now, ServerTimestamp=now if self.aspace.force_server_timestamp else None
        )

    def _property(
        self, parent: ua.NodeId, name: str, key: Any, value: Callable[[], Any], datatype: int
    ) -> None:
        """A property whose value ``value()`` makes: made once per ``(name, key)``, then shared
        (one DataValue per distinct range or unit, as immutable as the other shared ones)."""
        initial = self._properties.get((name, key))
        if initial is None:
            variant = ua.Variant(value(), ua.VariantType.ExtensionObject)
            initial = self._properties[name, key] = self._initial(variant)
        kind = _Kind(name, 0, datatype, ua.ObjectIds.PropertyType, ua.AccessLevel.CurrentRead.mask, "",
                     ua.ObjectIds.HasProperty, None, False)  # fmt: skip
        self._variable(node_id(f"{parent.Identifier!s}.{name}", parent.NamespaceIndex), parent, kind, initial)

    def _variable(self, nodeid: ua.NodeId, parent: ua.NodeId, kind: _Kind, value: ua.DataValue) -> None:
        shape = self._shaped(kind, lambda: self._variable_shape(kind))
        if value.StatusCode is not None and value.StatusCode.is_bad():
            value = self._null(value)
        self._node(nodeid, parent, shape, value)

    def _null(self, value: ua.DataValue) -> ua.DataValue:
        """A Bad value as a server write stores it: its value null (Part 4 §7.7.1); one per stamp."""
        key = (value.StatusCode.value if value.StatusCode is not None else None, value.SourceTimestamp,
               value.ServerTimestamp, value.SourcePicoseconds,
               value.ServerPicoseconds)  # fmt: skip
        nulled = self._nulled.get(key)
        if nulled is None:
            nulled = self._nulled[key] = dataclasses.replace(
                value, Value=ua.Variant(None, ua.VariantType.Null)
            )
        return nulled

    def _variable_shape(self, kind: _Kind) -> _Shape:
        """What every variable of one kind shares: its static attributes, in asyncua's order."""
        bname, display = ua.QualifiedName(kind.name, kind.ns), ua.LocalizedText(kind.name)
        access, length, dv = kind.access, kind.length, self._dv
        static = {
            **self._head(bname, ua.NodeClass.Variable),
            ua.AttributeIds.AccessLevel: dv(access, ua.VariantType.Byte),
            ua.AttributeIds.ArrayDimensions: dv(
                [] if length is None else [length], ua.VariantType.UInt32, True
            ),
            ua.AttributeIds.DataType: dv(ns0(kind.datatype), ua.VariantType.NodeId),
            ua.AttributeIds.Description: dv(ua.LocalizedText(kind.doc), ua.VariantType.LocalizedText),
            ua.AttributeIds.DisplayName: dv(display, ua.VariantType.LocalizedText),
            ua.AttributeIds.Historizing: dv(kind.historizing, ua.VariantType.Boolean),
            ua.AttributeIds.MinimumSamplingInterval: dv(0, ua.VariantType.Double),
            ua.AttributeIds.UserAccessLevel: dv(access, ua.VariantType.Byte),
            ua.AttributeIds.UserWriteMask: dv(0, ua.VariantType.UInt32),
            ua.AttributeIds.ValueRank: dv(
                ua.ValueRank.Scalar if length is None else ua.ValueRank.OneDimension, ua.VariantType.Int32
            ),
            ua.AttributeIds.WriteMask: dv(0, ua.VariantType.UInt32),
        }
        return _Shape(static, bname, display, ua.NodeClass.Variable, ns0(kind.reference), ns0(kind.typedef))
