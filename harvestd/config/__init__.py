"""The YAML configuration, validated by pydantic. ``load_config(None)`` is the paper's robot."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from harvestd.config.loader import load_config, parse_config
    from harvestd.config.model import HarvestdConfig

__all__ = ["HarvestdConfig", "load_config", "parse_config"]

# Imported when first asked for: a module that needs one section (``harvestd.config.daemon``
# for the control socket's path) does not wait for the whole model, most of a third of a second.
_MODULE_OF = {
    "HarvestdConfig": "harvestd.config.model",
    "load_config": "harvestd.config.loader",
    "parse_config": "harvestd.config.loader",
}


def __getattr__(name: str) -> object:
    if name not in _MODULE_OF:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(_MODULE_OF[name]), name)
