"""Command-line overrides of a loaded configuration, validated like the file itself."""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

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
        raise ConfigError(
            [
                f"(command line): {'.'.join(str(p) for p in e['loc'])}: {e['msg']}"
                for e in exc.errors()
            ]
        ) from None
