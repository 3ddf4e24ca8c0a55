"""The pick cycle: detaching with the vacuum, releasing, the harvest loop and phase timeouts."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from harvestd.config.base import Section


class DetachConfig(Section):
    """How the apple is taken off the tree once the tube mouth is on it."""

    mode: Literal["open_loop", "pressure"] = Field(
        "open_loop", description="vacuum for hold_s (paper), or judged from the pressure trace"
    )
    hold_s: float = Field(1.0, gt=0.0, le=10.0, description="vacuum time before pulling back")
    seal_timeout_s: float = Field(0.6, gt=0.0, le=10.0, description="pressure: wait for a seal")
    seal_kpa: float = Field(6.0, gt=0.0, le=50.0, description="pressure: vacuum that means sealed")
    pull_back_m: float = Field(0.08, gt=0.0, le=0.5, description="carriage travel while pulling")
    held_kpa: float = Field(4.0, gt=0.0, le=50.0, description="pressure: vacuum while holding")
    retries: int = Field(1, ge=0, le=5, description="extra attempts after no_seal or slipped")


class VacuumConfig(Section):
    """The shop vacuum behind the tube."""

    safe_state: Literal["off", "on"] = Field("off", description="state on any fault or stop")
    pressure_sensor_fitted: bool = True
    min_running_kpa: float = Field(
        0.4,
        ge=0.0,
        le=20.0,
        description="with the vacuum on, less than this (an open tube reads ~1 kPa) means it "
        "is not running: a fault",
    )
    release_s: float = Field(
        0.3, gt=0.0, le=10.0, description="vacuum off at home: time for the apple to drop"
    )


class PhaseTimeoutsConfig(Section):
    """Longest time each active state may take before it is a fault."""

    homing_s: float = Field(10.0, gt=0.0, le=120.0)
    detecting_s: float = Field(5.0, gt=0.0, le=120.0)
    planning_s: float = Field(2.0, gt=0.0, le=120.0)
    approaching_s: float = Field(10.0, gt=0.0, le=120.0)
    detaching_s: float = Field(10.0, gt=0.0, le=120.0)
    returning_s: float = Field(10.0, gt=0.0, le=120.0)
    releasing_s: float = Field(5.0, gt=0.0, le=120.0)
    calibrating_s: float = Field(
        20.0,
        gt=0.0,
        le=120.0,
        description="one calibration pose: the move, the rest and the frames (harvestd calibrate)",
    )


class MarkerCheckConfig(Section):
    """What a marker measurement takes and what it tolerates (``pick.measure``, ``harvestd
    measure``; docs/marker.md)."""

    frames: int = Field(
        3,
        ge=1,
        le=30,
        description="frames averaged per measurement (each frame's noise is its own)",
    )
    mismatch_limit_m: float = Field(
        0.008,
        gt=0.0,
        le=0.2,
        description="a tube mouth by the marker this far from the counters' is a fault "
        "(marker_mismatch: steps lost, or the camera moved); home must then be declared",
    )
    home_check: bool = Field(
        True,
        description="with a marker fitted: the marker at home, before each pick, against where "
        "it was when home was declared (same camera, same pose: calibration error cancels); "
        "off by more than home_limit_m is marker_mismatch",
    )
    home_limit_m: float = Field(
        0.002,
        gt=0.0,
        le=0.2,
        description="home check: the tube mouth at home this far (camera frame) from the "
        "declared home's is a fault (marker_mismatch: steps lost); home must then be declared",
    )
    max_correction_m: float = Field(
        0.015,
        gt=0.0,
        le=0.2,
        description="correct: a correction larger than this is a fault (marker_correction), "
        "not a move",
    )


class PickConfig(Section):
    """The harvest loop."""

    release_carriage: Literal["home", "stay"] = Field(
        "home",
        description="home: return the whole arm home to release (paper); stay: pan and tilt go "
        "home and the carriage stays, for a bin that rides the carriage",
    )
    measure: Literal["off", "check", "correct"] = Field(
        "off",
        description="after each approach, before the detach: off; check: measure the tube "
        "mouth by the marker, record its error and fault on a mismatch with the counters; "
        "correct: check, then a final move by the marker's error (docs/marker.md)",
    )
    marker_check: MarkerCheckConfig = MarkerCheckConfig()

    @field_validator("measure", mode="before")
    @classmethod
    def _yaml_off(cls, value: object) -> object:
        return "off" if value is False else value  # YAML 1.1 reads a bare off as false

    detach: DetachConfig = DetachConfig()
    vacuum: VacuumConfig = VacuumConfig()
    timeouts: PhaseTimeoutsConfig = PhaseTimeoutsConfig()
    max_attempts_per_apple: int = Field(
        1,
        ge=1,
        le=10,
        description="failed picks (each with its detach retries) before an apple is left",
    )
    max_picks: int = Field(1000, ge=1, le=100000, description="a harvest stops after this many")
