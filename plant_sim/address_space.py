"""The plant server's address space (drawn in :mod:`plant_sim.server`), built in one go.

Every node goes in through :class:`edge.opcua.nodes.NodeInserter`, as in the gateway: exactly the
nodes one AddNodes call would make, each with its first value, so each attribute is right from the
first moment a client can see the node; PV and MV are ``AnalogItemType`` with exactly EURange and
EngineeringUnits. (``instantiate`` and deleting its optional placeholders took over a minute for
500 units; AddNodes and a write per variable 0.8–2.8 s.)

:func:`build` also gives the write rules (:attr:`PlantNodes.types`): every variable of ours with its
:class:`~edge.opcua.values.ValueType` if a client may write it, None if it is read-only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import cast

from asyncua import Server, ua

from edge.opcua.nodes import NodeInserter, Object, Variable, node_id, ns0
from edge.opcua.values import DOUBLE, STRING, UINT32, ValueType, double_array
from plant_sim.config import SIMULATION, PlantServerConfig, PlantUnit
from plant_sim.simulator import PlantSimulator

PLANT = "Plant"
"""String NodeId and browse name of the folder that holds the whole plant."""

PV_ARRAY = f"{PLANT}.PV_ARRAY"
"""String NodeId of the Double[] of every unit's PV, in the config's unit order."""

MV_ARRAY = f"{PLANT}.MV_ARRAY"
"""String NodeId of the writable Double[] of every unit's MV, in the config's unit order."""

_GOOD = ua.StatusCode(ua.UInt32(ua.StatusCodes.Good))


def good(value: ua.Variant, source_ts: datetime, server_ts: datetime | None = None) -> ua.DataValue:
    """A Good value with both timestamps (``server_ts`` defaults to ``source_ts``)."""
    return ua.DataValue(
        value,
        _GOOD,
        SourceTimestamp=cast(ua.DateTime, source_ts),
        ServerTimestamp=cast(ua.DateTime, source_ts if server_ts is None else server_ts),
    )


@dataclass(frozen=True, slots=True)
class UnitNodes:
    """The variables of one unit, ``<tag>.<name>``."""

    pv: ua.NodeId
    mv: ua.NodeId
    mv_writes: ua.NodeId
    dist_step: ua.NodeId
    meas_noise_std: ua.NodeId
    act_noise_std: ua.NodeId


@dataclass(frozen=True, slots=True)
class SimulationNodes:
    """The variables of the simulation object, ``Simulation.<name>``."""

    sim_time: ua.NodeId
    time_scale: ua.NodeId
    mode: ua.NodeId
    step: ua.NodeId
    samples: ua.NodeId


@dataclass(frozen=True, slots=True)
class PlantNodes:
    """Every variable built, and how a client may write each (None: read-only)."""

    units: tuple[UnitNodes, ...]
    pv_array: ua.NodeId
    mv_array: ua.NodeId
    simulation: SimulationNodes
    types: dict[ua.NodeId, ValueType | None]


def _in_folder(nodeid: ua.NodeId, name: str, folder: ua.NodeId) -> Object:
    """An object a folder organises (a folder's references to what it holds are Organizes)."""
    return Object(nodeid, name, folder, reference=ua.ObjectIds.Organizes)


def _unit_variables(ucfg: PlantUnit, sim: PlantSimulator, ns: int) -> tuple[UnitNodes, list[Variable]]:
    tag = ucfg.tag
    obj = node_id(tag, ns)
    pcfg = ucfg.plant

    def var(
        name: str,
        vtype: ValueType,
        value: object,
        doc: str,
        *,
        writable: bool = False,
        eu_range: tuple[float, float] | None = None,
        unit: str | None = None,
    ) -> Variable:
        nodeid = node_id(f"{tag}.{name}", ns)
        return Variable(nodeid, name, obj, vtype, value, writable, doc, eu_range, unit)

    variables = [
        var("PV", DOUBLE, sim.measure(), "process value", eu_range=ucfg.pv_range, unit=ucfg.pv_unit),
        var(
            "MV",
            DOUBLE,
            float(ucfg.u0),
            "manipulated value, held from the current sample on",
            writable=True,
            eu_range=ucfg.mv_range,
            unit=ucfg.mv_unit,
        ),
        var("MV_WRITES", UINT32, 0, "accepted MV writes"),
        var("DIST_STEP", DOUBLE, 0.0, "write x: an output step of x from the next sample on", writable=True),
        var(
            "MEAS_NOISE_STD",
            DOUBLE,
            float(pcfg.measurement_noise_std),
            "measurement noise std, >= 0",
            writable=True,
        ),
        var(
            "ACT_NOISE_STD", DOUBLE, float(pcfg.actuator_noise_std), "actuator noise std, >= 0", writable=True
        ),
    ]
    return UnitNodes(*(v.nodeid for v in variables)), variables


def _array_variables(units: Sequence[PlantUnit], sims: Sequence[PlantSimulator], ns: int) -> list[Variable]:
    plant = node_id(PLANT, ns)
    array = double_array(len(units))
    tags = ", ".join(u.tag for u in units)
    return [
        Variable(
            node_id(PV_ARRAY, ns),
            "PV_ARRAY",
            plant,
            array,
            [sim.measure() for sim in sims],
            doc=f"every PV, element i = unit i: {tags}",
        ),
        Variable(
            node_id(MV_ARRAY, ns),
            "MV_ARRAY",
            plant,
            array,
            [sim.u for sim in sims],
            writable=True,
            doc=f"every MV (write all n at once), element i = unit i: {tags}",
        ),
    ]


def _simulation_variables(cfg: PlantServerConfig, ns: int) -> tuple[SimulationNodes, list[Variable]]:
    obj = node_id(SIMULATION, ns)
    variables = [
        Variable(node_id(f"{SIMULATION}.{name}", ns), name, obj, vtype, value, writable=writable, doc=doc)
        for name, vtype, value, writable, doc in (
            ("SIM_TIME_S", DOUBLE, 0.0, False, "simulation time k * sample_time_s, s"),
            ("TIME_SCALE", DOUBLE, float(cfg.time_scale), False, "simulated s per wall s"),
            ("MODE", STRING, cfg.mode, False, "realtime or lockstep"),
            (
                "STEP",
                UINT32,
                0,
                cfg.mode == "lockstep",
                "sample index k; in lockstep, write k' >= k to advance",
            ),
            ("SAMPLES", UINT32, 0, False, "samples simulated"),
        )
    ]
    return SimulationNodes(*(v.nodeid for v in variables)), variables


async def build(
    server: Server, ns: int, cfg: PlantServerConfig, sims: Sequence[PlantSimulator]
) -> PlantNodes:
    """Add the plant under ``Objects`` in one go; every value Good with both timestamps."""
    plant = node_id(PLANT, ns)
    objects = [Object(plant, PLANT, ns0(ua.ObjectIds.ObjectsFolder), folder=True)]
    variables: list[Variable] = []
    units: list[UnitNodes] = []
    for ucfg, sim in zip(cfg.units, sims, strict=True):
        objects.append(_in_folder(node_id(ucfg.tag, ns), ucfg.tag, plant))
        unit, unit_vars = _unit_variables(ucfg, sim, ns)
        units.append(unit)
        variables += unit_vars
    variables += _array_variables(cfg.units, sims, ns)
    objects.append(_in_folder(node_id(SIMULATION, ns), SIMULATION, plant))
    simulation, sim_vars = _simulation_variables(cfg, ns)
    variables += sim_vars
    inserter = NodeInserter(server)
    for obj in objects:
        inserter.object(obj, ns)
    now = datetime.now(UTC)
    for v in variables:
        inserter.variable(v, ns, good(v.type.variant(v.value), now))
    return PlantNodes(
        tuple(units),
        node_id(PV_ARRAY, ns),
        node_id(MV_ARRAY, ns),
        simulation,
        {v.nodeid: v.type if v.writable else None for v in variables},
    )
