"""The YAML configuration, validated by pydantic. ``load_config(None)`` is the paper's robot."""

from harvestd.config.loader import load_config, parse_config
from harvestd.config.model import HarvestdConfig

__all__ = ["HarvestdConfig", "load_config", "parse_config"]
