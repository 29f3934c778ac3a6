"""The plant server's whole address space, browsed from a client, against a golden description.

A three-unit lockstep plant (three plant kinds, two with a unit of measure, different ranges and
operating points) is started as a real process; a client walks every node of the plant's namespace
reachable from ``Objects/Plant``, reads every attribute of each (NodeId through AccessLevelEx: the
status, the variant type and the value; no timestamps) and browses every reference of each, both
directions, in the order the server returns them, plus the Objects folder's references into the
plant. The result must equal ``data/plant_address_space.json``, which was written by the builder as
it stood before the start-up work of issue 10 (commit c87342c). Doubles compare to a relative
1e-12: a PV at rest away from zero depends on the discretised model to rounding.

Regenerate (only for an intended change of the address space, and say so in the commit)::

    .venv/bin/python tests/test_plant_address_space.py
"""

from __future__ import annotations

import asyncio
import dataclasses
import enum
import json
import math
import sys
import tempfile
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml
from asyncua import Client, ua
from test_plant_server import CONFIG, PlantProcess, connect, plant_process

GOLDEN = Path(__file__).resolve().parent / "data" / "plant_address_space.json"
REL_TOL = 1e-12

UNITS = [
    # tag, model, u0, pv_range, mv_range, pv_unit, mv_unit
    ("FIC101", {"type": "fopdt", "k": 2.8, "tau_s": 36.0, "theta_s": 10.0}, 0.0, [-5, 5], [-20, 20], "", ""),
    ("TIC202", {"type": "sopdt", "k": 1.5, "tau_s": 20.0, "tau2_s": 8.0, "theta_s": 2.5}, 50.0,
     [0, 150], [0, 100], "degC", "%"),
    ("LIC303", {"type": "tf", "num": [0.5, 1.0], "den": [12.0, 7.0, 1.0], "theta_s": 0.4}, -1.0,
     [-10, 10], [-5, 5], "m", "%"),
]  # fmt: skip


def golden_config(tmp: Path) -> Path:
    """The shipped plant config with :data:`UNITS` instead of its one unit."""
    data = yaml.safe_load(CONFIG.read_text())
    base = data["units"][0]
    data["units"] = [
        {**base, "tag": tag, "plant": {**base["plant"], "model": model}, "u0": u0,
         "pv_range": pv, "mv_range": mv, "pv_unit": pu, "mv_unit": mu}
        for tag, model, u0, pv, mv, pu, mu in UNITS
    ]  # fmt: skip
    path = tmp / "plant_golden.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _plain(x: Any) -> Any:
    """A JSON value that says everything about ``x`` a client can see (timestamps left out)."""
    out: Any
    if isinstance(x, enum.Enum):
        out = f"{type(x).__name__}.{x.name}"
    elif x is None or isinstance(x, bool | int | float | str):
        out = x
    elif isinstance(x, ua.NodeId):
        out = x.to_string()
    elif isinstance(x, datetime):
        out = "<datetime>"
    elif isinstance(x, bytes):
        out = x.hex()
    elif isinstance(x, list | tuple):
        out = [_plain(v) for v in x]
    elif dataclasses.is_dataclass(x) and not isinstance(x, type):
        fields = {f.name: _plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
        out = {"_type": type(x).__name__, **fields}
    else:
        raise TypeError(f"no plain form for {type(x).__name__}: {x!r}")
    return out


def _attribute(dv: ua.DataValue) -> dict[str, Any]:
    out: dict[str, Any] = {"status": dv.StatusCode.name}
    if dv.Value is not None:
        out["type"] = dv.Value.VariantType.name
        out["value"] = _plain(dv.Value.Value)
        out["dims"] = _plain(dv.Value.Dimensions)
    return out


def _reference(r: ua.ReferenceDescription) -> dict[str, Any]:
    return {
        "type": _plain(r.ReferenceTypeId),
        "forward": r.IsForward,
        "node": _plain(r.NodeId),
        "browse_name": _plain(r.BrowseName),
        "display_name": _plain(r.DisplayName),
        "class": _plain(r.NodeClass),
        "type_definition": _plain(r.TypeDefinition),
    }


async def _references(client: Client, node: ua.NodeId, direction: ua.BrowseDirection) -> list[dict[str, Any]]:
    desc = ua.BrowseDescription(
        NodeId=node,
        BrowseDirection=direction,
        ReferenceTypeId=ua.NodeId(ua.ObjectIds.References),
        IncludeSubtypes=True,
        NodeClassMask=0,
        ResultMask=ua.BrowseResultMask.All,
    )
    (result,) = await client.uaclient.browse(ua.BrowseParameters(NodesToBrowse=[desc]))
    result.StatusCode.check()
    refs = list(result.References)
    point = result.ContinuationPoint
    while point:
        (more,) = await client.uaclient.browse_next(ua.BrowseNextParameters(ContinuationPoints=[point]))
        refs += more.References
        point = more.ContinuationPoint
    return [_reference(r) for r in refs]


async def describe(client: Client, ns: int) -> dict[str, Any]:
    """Every node of namespace ``ns`` reachable from ``Objects/Plant``: attributes and references."""
    start = ua.NodeId(ua.String("Plant"), ua.Int16(ns))
    nodes: dict[str, Any] = {}
    queue = [start]
    while queue:
        node = queue.pop(0)
        key = node.to_string()
        if key in nodes:
            continue
        reads = [ua.ReadValueId(NodeId=node, AttributeId=a) for a in ua.AttributeIds]
        values = await client.uaclient.read(ua.ReadParameters(NodesToRead=reads))
        refs = await _references(client, node, ua.BrowseDirection.Both)
        nodes[key] = {
            "attributes": {a.name: _attribute(dv) for a, dv in zip(ua.AttributeIds, values, strict=True)},
            "references": refs,
        }
        for r in refs:
            target = ua.NodeId.from_string(r["node"])
            if r["forward"] and target.NamespaceIndex == ns:
                queue.append(target)
    objects = await _references(client, ua.NodeId(ua.ObjectIds.ObjectsFolder), ua.BrowseDirection.Forward)
    into = [r for r in objects if ua.NodeId.from_string(r["node"]).NamespaceIndex == ns]
    return {"namespace_index": ns, "objects_folder_references_into_plant": into, "nodes": nodes}


def differences(want: Any, got: Any, path: str = "") -> list[str]:
    """Where ``got`` differs from ``want`` (floats to :data:`REL_TOL`), one line per place."""
    if isinstance(want, float) and isinstance(got, float):
        close = math.isclose(want, got, rel_tol=REL_TOL, abs_tol=REL_TOL)
        return [] if close or (math.isnan(want) and math.isnan(got)) else [f"{path}: {want!r} != {got!r}"]
    if isinstance(want, dict) and isinstance(got, dict):
        out = [f"{path}.{k}: missing" for k in want if k not in got]
        out += [f"{path}.{k}: unexpected" for k in got if k not in want]
        for k in want:
            if k in got:
                out += differences(want[k], got[k], f"{path}.{k}")
        return out
    if isinstance(want, list) and isinstance(got, list):
        if len(want) != len(got):
            return [f"{path}: {len(want)} items != {len(got)} items"]
        pairs = enumerate(zip(want, got, strict=True))
        return [d for i, (w, g) in pairs for d in differences(w, g, f"{path}[{i}]")]
    return [] if type(want) is type(got) and want == got else [f"{path}: {want!r} != {got!r}"]


async def _described(p: PlantProcess) -> dict[str, Any]:
    async with connect(p.url) as (client, ns):
        return await describe(client, ns)


def test_differences_sees_what_matters() -> None:
    """The comparison is not vacuous: an order, a type, a value and a missing key all show."""
    want = {"a": [1, 2], "b": 1.0, "c": "x", "d": {"e": True}}
    assert differences(want, json.loads(json.dumps(want))) == []
    assert differences(want, {**want, "b": 1.0 + 1e-15}) == []
    assert differences(want, {**want, "a": [2, 1]}) == [".a[0]: 1 != 2", ".a[1]: 2 != 1"]
    assert differences(want, {**want, "b": 1.0 + 1e-9}) != []
    assert differences(want, {**want, "d": {"e": 1}}) == [".d.e: True != 1"]
    assert differences(want, {k: v for k, v in want.items() if k != "c"}) == [".c: missing"]


async def test_address_space_is_the_golden_one(tmp_path: Path) -> None:
    """Every node, attribute and reference of a three-unit plant is as the golden file says."""
    with plant_process(tmp_path, "--mode", "lockstep", config=golden_config(tmp_path)) as p:
        got = await _described(p)
    want = json.loads(GOLDEN.read_text())
    assert len(want["nodes"]) == 3 * (1 + 6 + 2 * 2) + 1 + 2 + 1 + 5  # units, Plant, arrays, Simulation
    diff = differences(want, json.loads(json.dumps(got)))
    assert not diff, "\n".join(diff[:40])


def _regenerate() -> None:
    with tempfile.TemporaryDirectory() as tmp, (Path(tmp) / "stderr.txt").open("w+") as stderr:
        p = PlantProcess(["--mode", "lockstep"], stderr, golden_config(Path(tmp)))
        try:
            p.wait_for("plant_ready", 60.0)
            got = asyncio.run(_described(p))
        finally:
            p.kill()
    GOLDEN.parent.mkdir(exist_ok=True)
    GOLDEN.write_text(json.dumps(got, indent=1, ensure_ascii=False) + "\n")
    print(f"wrote {GOLDEN}: {len(got['nodes'])} nodes")


if __name__ == "__main__":
    sys.exit(_regenerate())
