"""Load YAML files into pydantic models with one-line errors naming the file and the key."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from qtm_live.errors import ConfigError

M = TypeVar("M", bound=BaseModel)


def describe_validation_error(source: str, exc: ValidationError) -> str:
    """One line per problem: `file: key.path: message`."""
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err["loc"])
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] == "value_error":
            # Our validators' own messages: drop pydantic's "Value error, " prefix; a
            # model-level check names its key itself, so no "<root>" location either.
            msg = msg.removeprefix("Value error, ")
        parts.append(f"{where}: {msg}" if where else msg)
    return f"{source}: " + "; ".join(parts)


def load_yaml_model(path: str | Path, model: type[M]) -> M:
    """Read `path` as YAML and validate it as `model`; every failure is a ConfigError."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        line = exc.object[: exc.start].count(b"\n") + 1
        raise ConfigError(
            f"{path}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at line {line})"
        ) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}: not valid YAML{where}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    _check_finite(path, data)
    try:
        result = model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(describe_validation_error(str(path), exc)) from None
    _check_finite(path, result.model_dump())  # also numbers written as text ("inf", "nan")
    return result


def _check_finite(path: Path, data: Any) -> None:
    """No infinite or NaN number anywhere (YAML's .inf/.nan): every range check passes them
    (inf > 0), and a stage given one runs and labels nothing."""
    where = _non_finite(data, ())
    if where is not None:
        key, value = where
        raise ConfigError(f"{path}: {key}: {value} is not a finite number")


def _non_finite(value: Any, at: tuple) -> tuple[str, float] | None:
    if isinstance(value, float) and not math.isfinite(value):
        return ".".join(map(str, at)) or "<top level>", value
    items = (
        value.items()
        if isinstance(value, dict)
        else enumerate(value)
        if isinstance(value, list | tuple)
        else ()
    )
    for key, item in items:
        found = _non_finite(item, (*at, key))
        if found is not None:
            return found
    return None
