"""Command-line overrides of a loaded configuration, validated like the file itself."""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from harvestd.config.messages import explain
from harvestd.config.model import HarvestdConfig
from harvestd.errors import ConfigError


def _merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def with_overrides(config: HarvestdConfig, update: dict[str, Any]) -> HarvestdConfig:
    """``config`` with the nested ``update`` applied; errors name the option's field path."""
    data = _merge(config.model_dump(), update)
    try:
        return HarvestdConfig.model_validate(data)
    except ValidationError as exc:
        lines = []
        for error in exc.errors(include_url=False):
            loc, message = explain(error, HarvestdConfig)
            lines.append(f"(command line): {'.'.join(str(p) for p in loc)}: {message}")
        raise ConfigError(lines) from None
