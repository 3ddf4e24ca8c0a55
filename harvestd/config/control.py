"""The velocity loop: rate, law, gains, reference trajectory, tolerances and loop supervision."""

from __future__ import annotations

from typing import Literal, Self

from pydantic import Field, model_validator

from harvestd.config.base import Section

Law = Literal["lyapunov", "open_loop", "position"]


class TrajectoryConfig(Section):
    """The quintic reference (eq. 3-4) from the start (y, z) to the target (y, z)."""

    duration_s: float | Literal["fastest"] = Field(
        "fastest",
        description="fixed t_f in seconds, or 'fastest': the shortest t_f within the joint limits",
    )
    min_duration_s: float = Field(0.3, gt=0.0, le=30.0, description="floor for 'fastest'")
    headroom: float = Field(
        0.8,
        gt=0.0,
        le=1.0,
        description="share of each joint's velocity and acceleration limits a 'fastest' "
        "reference may use; the rest is left for the feedback term of eq. 8 (docs/control.md)",
    )


class ControlConfig(Section):
    """The revolute joints' velocity loop (eq. 8) and what ends an approach."""

    rate_hz: float = Field(200.0, ge=10.0, le=2000.0, description="velocity loop rate")
    law: Law = Field("lyapunov", description="lyapunov (eq. 8), open_loop (eq. 9), position")
    k1_per_s: float = Field(
        30.0, gt=0.0, le=1000.0, description="gain on e_y in eq. 8 (docs/control.md: why 30)"
    )
    k2_per_s: float = Field(
        30.0, gt=0.0, le=1000.0, description="gain on e_z in eq. 8 (docs/control.md: why 30)"
    )
    command_latency_s: float = Field(
        0.003,
        ge=0.0,
        le=0.1,
        description="a servo command's latency from the host's write to the pulses changing "
        "(USB frame + the pulse board's loop); eq. 8's feed-forward is taken this plus half a "
        "period ahead, when the command acts",
    )
    trajectory: TrajectoryConfig = TrajectoryConfig()
    settle_tolerance_m: float = Field(
        0.0005,
        gt=0.0,
        le=0.1,
        description="(y, z) error under which a move has settled once t >= t_f: the reference "
        "holds at the target and the loop regulates until then (with the carriage arrived)",
    )
    tolerance_m: float = Field(
        0.003,
        gt=0.0,
        le=0.1,
        description="(y, z) error within which a move that has not settled when "
        "settle_timeout_s runs out is still accepted (reported unsettled)",
    )
    prismatic_tolerance_m: float = Field(
        0.004, gt=0.0, le=0.2, description="carriage error that ends its move"
    )
    settle_timeout_s: float = Field(
        1.0, gt=0.0, le=30.0, description="time after t_f to settle before the move ends anyway"
    )
    prismatic_timeout_s: float = Field(2.0, gt=0.0, le=30.0, description="carriage settle limit")
    max_overruns_in_row: int = Field(5, ge=1, le=1000, description="missed ticks in a row = fault")
    tracking_error_limit_m: float = Field(
        0.05, gt=0.0, le=1.0, description="(y, z) error from the reference that is a fault"
    )
    feedback_timeout_periods: int = Field(
        3, ge=1, le=100, description="feedback older than this many periods is a fault"
    )

    @model_validator(mode="after")
    def _settle_within_tolerance(self) -> Self:
        if self.settle_tolerance_m > self.tolerance_m:
            raise ValueError(
                f"settle_tolerance_m ({self.settle_tolerance_m}) must not exceed "
                f"tolerance_m ({self.tolerance_m})"
            )
        return self

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz
