"""Layering of blocks/: numpy and the standard library only, and every block's interface is consistent."""

from __future__ import annotations

import ast
import importlib
import inspect
import math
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

BLOCKS_DIR = Path(__file__).resolve().parents[1] / "blocks"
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
