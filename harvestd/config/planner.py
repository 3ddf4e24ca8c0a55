"""How sighted apples become a pick queue."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from harvestd.config.base import Section


class PlannerConfig(Section):
    """Stand-off, duplicate merging and the move-time model used for ordering."""

    standoff_m: float = Field(
        0.0, ge=-0.05, le=0.1, description="tube mouth to apple surface at the target (metres)"
    )
    merge_distance_m: float = Field(
        0.04, ge=0.0, le=0.5, description="sightings closer than this are one apple"
    )
    order: Literal["shortest", "detection"] = Field(
        "shortest", description="pick order: shortest estimated harvest, or as detected"
    )
    carriage_speed_m_s: float = Field(
        0.7, gt=0.0, le=5.0, description="mean carriage speed for the ordering's time estimate"
    )
