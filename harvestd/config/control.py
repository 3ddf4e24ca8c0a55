"""The velocity loop: rate, law, gains, reference trajectory, tolerances and loop supervision."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from harvestd.config.base import Section

Law = Literal["lyapunov", "open_loop", "position"]


class TrajectoryConfig(Section):
    """The quintic reference (eq. 3-4) from the start (y, z) to the target (y, z)."""

    duration_s: float | Literal["fastest"] = Field(
        "fastest",
        description="fixed t_f in seconds, or 'fastest': the shortest t_f within the joint limits",
    )
    min_duration_s: float = Field(0.3, gt=0.0, le=30.0, description="floor for 'fastest'")


class ControlConfig(Section):
    """The revolute joints' velocity loop (eq. 8) and what ends an approach."""

    rate_hz: float = Field(200.0, ge=10.0, le=2000.0, description="velocity loop rate")
    law: Law = Field("lyapunov", description="lyapunov (eq. 8), open_loop (eq. 9), position")
    k1_per_s: float = Field(8.0, gt=0.0, le=1000.0, description="gain on e_y in eq. 8")
    k2_per_s: float = Field(8.0, gt=0.0, le=1000.0, description="gain on e_z in eq. 8")
    trajectory: TrajectoryConfig = TrajectoryConfig()
    tolerance_m: float = Field(
        0.003, gt=0.0, le=0.1, description="(y, z) error that ends an approach once t >= t_f"
    )
    prismatic_tolerance_m: float = Field(
        0.004, gt=0.0, le=0.2, description="carriage error that ends its move"
    )
    settle_timeout_s: float = Field(
        1.0, gt=0.0, le=30.0, description="time after t_f to reach tolerance before giving up"
    )
    prismatic_timeout_s: float = Field(2.0, gt=0.0, le=30.0, description="carriage settle limit")
    max_overruns_in_row: int = Field(5, ge=1, le=1000, description="missed ticks in a row = fault")
    tracking_error_limit_m: float = Field(
        0.05, gt=0.0, le=1.0, description="(y, z) error from the reference that is a fault"
    )
    feedback_timeout_periods: int = Field(
        3, ge=1, le=100, description="feedback older than this many periods is a fault"
    )

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz
