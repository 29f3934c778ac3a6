"""Layering: every arrow between the project's packages runs one way, and blocks/ stays pure.

::

    blocks    edge                   (import no project package)
      ▲  ▲     ▲ ▲ ▲
      │  │     │ │ └────────── plant_sim   (the field device: edge only)
      │  └─────┼─┼──────┐         ▲
      │        │ │    configs ────┘        (never runtime)
      │        │ │      ▲
      └─── runtime: graph ◄─ loop ◄─ engine ─► link ◄─ gateway   studies ─► graph, loop
                                     cli ─► everything

The table :data:`LAYERS` says, for each package, which project packages it may import; every
import in every module (function bodies included) is checked against it, and two subprocesses
check what the plant server and the gateway process actually load.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from blocks.analog_input import AnalogInput
from blocks.base import Port, defaults
from blocks.dead_time_shifter import DeadTimeShifter
from blocks.dmc import Dmc
from blocks.model_predictor import ModelPredictor
from blocks.output_limiter import OutputLimiter
from blocks.output_weighting import OutputWeighting
from blocks.peak_detector import PeakDetector
from blocks.setpoint import SetpointLimiter
from blocks.weight_updater import WeightUpdater

ROOT = Path(__file__).resolve().parents[1]
BLOCKS_DIR = ROOT / "blocks"
MODULES = sorted(BLOCKS_DIR.glob("*.py"))
ALLOWED = {"numpy", "blocks", "__future__"}
FORBIDDEN = {
    "asyncua",
    "asyncio",
    "structlog",
    "pydantic",
    "scipy",
    "logging",
    "time",
    "runtime",
    "plant_sim",
    "configs",
}


def _imported_top_level(path: Path) -> set[str]:
    """Top-level module names imported anywhere in a file (function bodies included)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            names.add("blocks" if node.level > 0 else (node.module or "").split(".")[0])
        elif (isinstance(node, ast.Call) and getattr(node.func, "id", None) == "__import__") or (
            isinstance(node, ast.Attribute) and node.attr == "import_module"
        ):
            names.add("<dynamic import>")
    return names


def test_blocks_directory_is_found() -> None:
    """The layering checks below see the real blocks package (a wrong path would make them vacuous)."""
    assert {p.name for p in MODULES} >= {"dmc.py", "base.py", "peak_detector.py", "weight_updater.py"}


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.name)
def test_block_module_imports_only_numpy_and_stdlib(path: Path) -> None:
    """A blocks/ module imports numpy, blocks, __future__ or the standard library, nothing else."""
    names = _imported_top_level(path)
    outside = {n for n in names if n not in ALLOWED and n not in sys.stdlib_module_names}
    assert not outside, f"{path.name} imports {sorted(outside)}"
    assert not names & FORBIDDEN, f"{path.name} imports {sorted(names & FORBIDDEN)}"


def test_import_checker_catches_forbidden_imports(tmp_path: Path) -> None:
    """The checker itself sees plain, dotted, from-, relative and function-level imports."""
    src = tmp_path / "bad.py"
    src.write_text(
        "import time\nimport scipy.linalg\nfrom runtime.qp import daqp_solver\nfrom . import base\n"
        "def f():\n    import logging\n    return __import__('asyncio')\n"
    )
    names = _imported_top_level(src)
    assert {"time", "scipy", "runtime", "blocks", "logging", "<dynamic import>"} <= names


def _block_classes() -> list[type[Any]]:
    """Every class defined in blocks/ that declares a port interface."""
    found: list[type[Any]] = []
    for path in MODULES:
        module = importlib.import_module(f"blocks.{path.stem}")
        for _, obj in inspect.getmembers(module, inspect.isclass):
            if obj.__module__ == module.__name__ and isinstance(getattr(obj, "INPUTS", None), tuple):
                found.append(obj)
    return found


BLOCK_CLASSES = _block_classes()

# A small valid instance of every block, for the checks that need to step one.
_STEP = np.array([0.0, 0.3, 0.6, 0.8, 0.9, 1.0])
FACTORIES: dict[type[Any], Any] = {
    AnalogInput: lambda: AnalogInput(0.0, 100.0),
    SetpointLimiter: lambda: SetpointLimiter(1.0, 0.0),
    Dmc: lambda: Dmc(_STEP, 1.0, 4, 2),
    ModelPredictor: lambda: ModelPredictor(_STEP),
    PeakDetector: lambda: PeakDetector(1.0, 20.0),
    WeightUpdater: lambda: WeightUpdater(n_max=5),
    OutputWeighting: lambda: OutputWeighting(1.0),
    DeadTimeShifter: lambda: DeadTimeShifter(5, 0.0),
    OutputLimiter: lambda: OutputLimiter(1.0, 0.0),
}


def test_every_block_class_is_covered() -> None:
    """The block classes found in blocks/ are exactly the ones the checks below instantiate."""
    assert set(BLOCK_CLASSES) == set(FACTORIES)


@pytest.mark.parametrize("cls", BLOCK_CLASSES, ids=lambda c: c.__name__)
def test_interface_is_consistent(cls: type[Any]) -> None:
    """INPUTS/OUTPUTS are unique Ports, FEEDTHROUGH maps outputs to inputs, next_scan outputs feed nothing."""
    assert all(isinstance(p, Port) for p in (*cls.INPUTS, *cls.OUTPUTS))
    in_names = [p.name for p in cls.INPUTS]
    out_names = [p.name for p in cls.OUTPUTS]
    assert len(set(in_names)) == len(in_names)
    assert len(set(out_names)) == len(out_names)
    assert isinstance(cls.FEEDTHROUGH, dict)
    for out, ins in cls.FEEDTHROUGH.items():
        assert out in out_names, f"{cls.__name__}.FEEDTHROUGH key {out!r} is not an output"
        assert set(ins) <= set(in_names), f"{cls.__name__}.FEEDTHROUGH[{out!r}] names non-inputs"
    for p in cls.OUTPUTS:
        if p.next_scan:
            assert p.name not in cls.FEEDTHROUGH, f"{cls.__name__}.{p.name} is next_scan but feeds through"
    assert not any(p.next_scan for p in cls.INPUTS), "next_scan is an output property"
    assert callable(getattr(cls, "initial_state", None))
    assert callable(getattr(cls, "step", None))


@pytest.mark.parametrize("cls", BLOCK_CLASSES, ids=lambda c: c.__name__)
def test_step_returns_every_declared_output(cls: type[Any]) -> None:
    """With default inputs, one step returns exactly the declared outputs and a state."""
    blk = FACTORIES[cls]()
    inputs = defaults(cls.INPUTS)
    for name, value in list(inputs.items()):
        if isinstance(value, float) and math.isnan(value) and name in ("y", "x", "u", "pv", "sp", "raw"):
            inputs[name] = 1.0
    out, state = blk.step(blk.initial_state(), inputs)
    assert set(out) == {p.name for p in cls.OUTPUTS}
    assert state is not None


# --- the arrows between packages ------------------------------------------------------------------

PROJECT = ("blocks", "configs", "edge", "plant_sim", "runtime")

LAYERS: dict[str, tuple[str, ...]] = {
    # package (the longest prefix of a module's name wins) → the project modules it may import
    "blocks": ("blocks",),
    "edge": ("edge",),
    "plant_sim": ("plant_sim", "edge"),
    "configs": ("configs", "blocks", "edge", "plant_sim"),
    "runtime": ("runtime",),
    "runtime.graph": ("runtime.graph", "blocks", "edge"),
    "runtime.link": ("runtime.link",),
    "runtime.loop": ("runtime.loop", "runtime.graph", "runtime.link", "blocks", "configs", "edge"),
    "runtime.engine": (
        "runtime.engine", "runtime.graph", "runtime.loop", "runtime.link", "blocks", "configs", "edge",
    ),
    # The gateway is a view: it knows the link, the OPC UA edge and the status codes, not the engine.
    "runtime.gateway": ("runtime.gateway", "runtime.link", "edge", "blocks.status"),
    "runtime.studies": ("runtime.studies", "runtime.graph", "runtime.loop", "blocks", "configs", "plant_sim"),
    "runtime.cli": PROJECT,
}  # fmt: skip


def _package_of(module: str) -> str:
    parts = module.split(".")
    for k in range(len(parts), 0, -1):
        if ".".join(parts[:k]) in LAYERS:
            return ".".join(parts[:k])
    raise KeyError(module)


def _project_imports(path: Path, module: str) -> set[str]:
    """Project modules imported anywhere in a file; ``from a import b`` counts as ``a.b`` if b is a module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if importlib.util.find_spec(base) and _is_module(sub) else base)
    return {m for m in found if m.split(".")[0] in PROJECT}


def _is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def _allowed(importer: str, imported: str) -> bool:
    return any(imported == a or imported.startswith(a + ".") for a in LAYERS[_package_of(importer)])


def _modules() -> list[tuple[Path, str]]:
    out = []
    for top in PROJECT:
        for path in sorted((ROOT / top).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out.append((path, ".".join(parts)))
    return out


MODULES_ALL = _modules()


def test_every_package_has_a_layer() -> None:
    """Each (sub)package of the project is in the table: a new room must say what it may import."""
    packages = {m for p, m in MODULES_ALL if p.name == "__init__.py"}
    assert packages - set(LAYERS) <= {"edge.opcua", "edge.security"}  # both are part of edge's layer
    assert len(MODULES_ALL) > 60  # the walk sees the real tree


@pytest.mark.parametrize(("path", "module"), MODULES_ALL, ids=[m for _, m in MODULES_ALL])
def test_imports_run_one_way(path: Path, module: str) -> None:
    """A module imports only what its package's layer allows (see the module docstring)."""
    bad = sorted(m for m in _project_imports(path, module) if not _allowed(module, m))
    assert not bad, f"{module} ({_package_of(module)}) imports {bad}; allowed: {LAYERS[_package_of(module)]}"


@pytest.mark.parametrize(
    ("module", "source", "forbidden"),
    [
        ("configs.schema", "from runtime.loop.template import build_loop\n", "runtime.loop.template"),
        ("plant_sim.server", "from blocks import status\n", "blocks.status"),
        ("plant_sim.server", "def f():\n    import configs.live\n", "configs.live"),
        ("edge.config", "from configs import models\n", "configs.models"),
        ("edge.security.pki", "from runtime.cli import procs\n", "runtime.cli.procs"),
        ("runtime.gateway.server", "from runtime.engine.scan import ScanEngine\n", "runtime.engine.scan"),
        ("runtime.graph.spec", "from runtime.loop import template\n", "runtime.loop.template"),
        ("runtime.studies.sim", "from runtime.engine import node\n", "runtime.engine.node"),
    ],
)
def test_a_forbidden_arrow_is_caught(tmp_path: Path, module: str, source: str, forbidden: str) -> None:
    """The checker sees each kind of forbidden import, so the table above cannot pass vacuously."""
    path = tmp_path / "mod.py"
    path.write_text(source)
    imported = _project_imports(path, module)
    assert forbidden in imported
    assert not _allowed(module, forbidden)


def _loaded_by(statement: str, tops: tuple[str, ...] = PROJECT) -> list[str]:
    """The modules of these top-level packages that ``statement`` loads in a fresh interpreter."""
    code = f"import sys, json; {statement}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True, timeout=60
    )
    loaded: list[str] = json.loads(out.stdout.strip().splitlines()[-1])
    return [m for m in loaded if m.split(".")[0] in tops]


def test_the_plant_server_loads_nothing_of_the_controller() -> None:
    """The field-device process loads no block, no runtime and no controller config: a bug in the
    controller cannot hide in the plant it is tested against."""
    loaded = _loaded_by("import plant_sim.server")
    assert "plant_sim.server" in loaded
    assert [m for m in loaded if m.split(".")[0] in ("blocks", "runtime", "configs")] == []


def test_the_plant_server_loads_only_what_it_needs() -> None:
    """Nothing heavy it does not need (issue 10: the plant's start is mostly imports): of scipy only
    scipy.linalg (the exact discretisation), no scipy.signal or scipy.stats, no plotting, no dask;
    numpy, pydantic and asyncua it does need."""
    loaded = _loaded_by("import plant_sim.server", ("scipy", "matplotlib", "dask", "numpy", "pydantic"))
    assert {m.split(".")[0] for m in loaded} == {"numpy", "pydantic", "scipy"}
    assert "scipy.linalg" in loaded
    assert [m for m in loaded if m.startswith(("scipy.signal", "scipy.stats", "scipy.optimize"))] == []


def test_the_softdcs_command_loads_nothing_before_it_dispatches() -> None:
    """``softdcs plant`` goes to plant_sim without the controller's modules being imported first:
    the command's module imports nothing of the project at its top."""
    assert _loaded_by("import runtime.cli.main") == ["runtime", "runtime.cli", "runtime.cli.main"]


def test_the_gateway_process_loads_no_engine() -> None:
    """The gateway process is a view: no executor, no loop, no DMC; of the blocks only the status table."""
    loaded = _loaded_by("import runtime.gateway.process")
    assert "runtime.gateway.server" in loaded
    assert [m for m in loaded if m.startswith(("runtime.engine", "runtime.loop", "runtime.graph"))] == []
    assert [m for m in loaded if m.split(".")[0] in ("blocks", "configs", "plant_sim")] == [
        "blocks",
        "blocks.status",
    ]
