"""The simulated robot's parameters (docs/simulation.md says what each one models)."""

from __future__ import annotations

from pydantic import Field

from harvestd.config.base import Section


class SimConfig(Section):
    """Seed, pacing and the plant models of the simulated robot."""

    seed: int = Field(1, ge=0, le=2**32 - 1)
    realtime: bool = Field(False, description="pace to the wall clock instead of virtual time")
