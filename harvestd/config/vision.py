"""How perception is run next to the control loop."""

from __future__ import annotations

from pydantic import Field

from harvestd.config.base import Section


class VisionConfig(Section):
    """On the wall clock perception runs in worker processes (the GIL would stall the control
    loop); on virtual time it runs inline and the clock is charged ``modeled_latency_s``."""

    workers: int = Field(1, ge=1, le=8, description="perception worker processes (real time)")
    modeled_latency_s: float = Field(
        0.3, ge=0.0, le=10.0, description="virtual time charged per frame (paper: 0.3 s)"
    )
