"""Configuration is data: pydantic models loaded from TOML, with errors that name the field.

Every experiment's configuration is a pydantic model; :func:`load_toml_model` reads a TOML file
into one and turns pydantic's ``ValidationError`` into a :class:`ConfigError` whose message names
the file, the field, the value given and what is allowed.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError

M = TypeVar("M", bound=BaseModel)


class ConfigError(ValueError):
    """A configuration value is missing, malformed or out of its allowed range."""


class StrictModel(BaseModel):
    """Base for vitreo configuration models: unknown keys are errors, instances are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


def format_validation_error(err: ValidationError, source: str) -> str:
    """One line per problem: ``source: field.path = value: message``."""
    lines = [f"invalid configuration in {source}:"]
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "<root>"
        value = e.get("input", "<missing>")
        lines.append(f"  {loc} = {value!r}: {e['msg']}")
    return "\n".join(lines)


def validate_model(model: type[M], data: dict[str, Any], source: str = "<dict>") -> M:
    """Build ``model`` from ``data``, raising :class:`ConfigError` with a readable message."""
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None


def load_toml_model(model: type[M], path: str | Path) -> M:
    """Read a TOML file into ``model``. Missing file or bad TOML: :class:`ConfigError`."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text("utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"configuration file not found: {p}") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{p} is not valid TOML: {err}") from None
    return validate_model(model, data, str(p))


def packaged_config_text(*parts: str) -> str:
    """Text of a configuration file shipped inside the package, under ``vitreo/configs/``."""
    node = resources.files("vitreo.configs")
    for part in parts:
        node = node.joinpath(part)
    return node.read_text("utf-8")


def load_packaged_model(model: type[M], *parts: str) -> M:
    """A packaged TOML file (``vitreo/configs/<parts>``) read into ``model``."""
    source = "vitreo/configs/" + "/".join(parts)
    try:
        data = tomllib.loads(packaged_config_text(*parts))
    except FileNotFoundError:
        raise ConfigError(f"no packaged configuration {source}") from None
    return validate_model(model, data, source)
