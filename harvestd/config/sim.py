"""The simulated robot's parameters (docs/simulation.md says what each one models)."""

from __future__ import annotations

from typing import Self

from pydantic import Field, model_validator

from harvestd.config.base import Section


class SceneConfig(Section):
    """A seeded tree of apples in front of the arm (base frame, metres)."""

    apples: int = Field(14, ge=0, le=500, description="apples on one tree section")
    x_min_m: float = Field(0.80, ge=0.0, le=5.0, description="canopy face nearest the arm")
    x_max_m: float = Field(1.30, ge=0.0, le=5.0)
    y_min_m: float = Field(-0.30, ge=-5.0, le=5.0)
    y_max_m: float = Field(0.48, ge=-5.0, le=5.0)
    z_min_m: float = Field(-0.30, ge=-5.0, le=5.0)
    z_max_m: float = Field(0.42, ge=-5.0, le=5.0)
    radius_min_m: float = Field(0.035, gt=0.0, le=0.1)
    radius_max_m: float = Field(0.045, gt=0.0, le=0.1)
    min_spacing_m: float = Field(0.10, ge=0.0, le=1.0, description="centre-to-centre floor")

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        for lo, hi in (
            ("x_min_m", "x_max_m"),
            ("y_min_m", "y_max_m"),
            ("z_min_m", "z_max_m"),
            ("radius_min_m", "radius_max_m"),
        ):
            if getattr(self, lo) > getattr(self, hi):
                raise ValueError(
                    f"{lo} ({getattr(self, lo)}) must not exceed {hi} ({getattr(self, hi)})"
                )
        return self


class SimConfig(Section):
    """Seed, pacing and the plant models of the simulated robot."""

    seed: int = Field(1, ge=0, le=2**32 - 1)
    realtime: bool = Field(False, description="pace to the wall clock instead of virtual time")
    scene: SceneConfig = SceneConfig()
