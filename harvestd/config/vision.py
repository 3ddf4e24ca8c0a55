"""How perception is run next to the control loop."""

from __future__ import annotations

from pydantic import Field

from harvestd.config.base import Section


class VisionConfig(Section):
    """On the wall clock perception runs in one worker process (the GIL would stall the control
    loop; a survey sends one frame at a time, so more would only idle); on virtual time it runs
    inline and the clock is charged ``modeled_latency_s``."""

    modeled_latency_s: float = Field(
        0.3, ge=0.0, le=10.0, description="virtual time charged per frame (paper: 0.3 s)"
    )
    marker_latency_s: float = Field(
        0.1,
        ge=0.0,
        le=10.0,
        description="virtual time charged per frame searched for the end-effector's marker "
        "(measured: ~0.1 s of detection and pose a 1280x720 frame on 2 shared cores)",
    )
