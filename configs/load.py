"""YAML files to validated models, with one clear message per problem: file, field, expected, got."""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from configs.live import ControllerConfig, PlantServerConfig
from configs.schema import ScenarioConfig
from runtime.errors import ConfigError

M = TypeVar("M", bound=BaseModel)


def _loc(loc: tuple[int | str, ...]) -> str:
    parts: list[str] = []
    for p in loc:
        if isinstance(p, int):
            parts.append(f"[{p}]")
        else:
            # Discriminated unions add the tag as a path element; it is noise to a reader.
            if p in ("fopdt", "sopdt", "tf", "step_test", "step", "ramp") and parts:
                continue
            parts.append(("." if parts else "") + p)
    return "".join(parts) or "(top level)"


def _expected(err: Any) -> str:
    msg = str(err.get("msg", ""))
    kind = err.get("type", "")
    if kind == "extra_forbidden":
        return "no such field (check the spelling)"
    if kind == "missing":
        return "this field (it is required)"
    if kind == "union_tag_invalid" or kind == "union_tag_not_found":
        ctx = err.get("ctx") or {}
        return f"'type' one of {ctx.get('expected_tags', '?')}"
    for prefix in ("Input should be ", "Value error, "):
        if msg.startswith(prefix):
            msg = msg[len(prefix) :]
    if msg.startswith("expected "):
        return msg[len("expected ") :]
    return msg


def format_errors(path: Path, exc: ValidationError) -> str:
    """One line per problem: ``file: field: expected …, got …``."""
    lines = []
    for err in exc.errors():
        where = _loc(tuple(err.get("loc", ())))
        expected = _expected(err)
        got = err.get("input")
        text = f"{path}: {where}: expected {expected}"
        ctx = err.get("ctx") or {}
        if err.get("type") == "union_tag_invalid" and "tag" in ctx:
            text += f", got {ctx['tag']!r}"
        elif "got" not in expected and err.get("type") != "missing" and not isinstance(got, dict):
            text += f", got {got!r}"
        lines.append(text)
    return "\n".join(lines)


def read_yaml(path: Path) -> dict[str, Any]:
    """The mapping in a YAML file; :class:`ConfigError` if unreadable, malformed or not a mapping."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}:{mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(f"{path}{where}: expected valid YAML, got a syntax error: {problem}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def validate(model: type[M], data: dict[str, Any], path: Path, context: dict[str, Any] | None = None) -> M:
    """Validate ``data`` as ``model``; :class:`ConfigError` with every problem on failure."""
    try:
        return model.model_validate(data, context=context)
    except ValidationError as exc:
        raise ConfigError(format_errors(path, exc)) from None


def load_scenario(path: str | Path) -> ScenarioConfig:
    """A scenario file (``softdcs sim``); relative paths inside it are relative to the file."""
    return _load(ScenarioConfig, Path(path), None)


def load_controller(path: str | Path, overrides: dict[str, Any] | None = None) -> ControllerConfig:
    """A controller file (``softdcs run``); ``overrides`` are dotted paths set before validation."""
    return _load(ControllerConfig, Path(path), overrides)


def load_plant_server(path: str | Path, overrides: dict[str, Any] | None = None) -> PlantServerConfig:
    """A plant simulator file (``softdcs plant``)."""
    return _load(PlantServerConfig, Path(path), overrides)


def _load(model: type[M], p: Path, overrides: dict[str, Any] | None) -> M:
    data = read_yaml(p)
    for dotted, value in (overrides or {}).items():
        _set_dotted(data, dotted, value)
    # Models that build step responses need the scan period before they are validated.
    ts = data.get("scan_period_s", 1.0)
    ts = ts if isinstance(ts, int | float) and ts > 0 else 1.0
    return validate(model, data, p, {"base_dir": p.resolve().parent, "scan_period_s": ts})


def _set_dotted(data: dict[str, Any], dotted: str, value: Any) -> None:
    keys = dotted.split(".")
    node = data
    for k in keys[:-1]:
        nxt = node.get(k)
        if not isinstance(nxt, dict):
            nxt = {}
            node[k] = nxt
        node = nxt
    node[keys[-1]] = value
