"""The supervisor: what it watches, how often, and its bounds."""

from __future__ import annotations

from pydantic import Field

from harvestd.config.base import Section


class SupervisorConfig(Section):
    """Checks that run beside the state machine, in every state, at ``rate_hz``; the feedback's
    staleness bound is the control loop's (``control.feedback_timeout_periods``)."""

    rate_hz: float = Field(50.0, ge=1.0, le=1000.0, description="how often the robot is checked")
    joint_margin_deg: float = Field(
        1.0, ge=0.0, le=10.0, description="a joint this far past its limit is a fault"
    )
    carriage_margin_m: float = Field(
        0.02, ge=0.0, le=0.5, description="the carriage this far outside its stroke is a fault"
    )
    carriage_drift_m: float = Field(
        0.02, gt=0.0, le=0.5, description="a holding carriage that moves this far (air loss)"
    )
