"""The arm: link lengths, joint limits, servo resolution and the home pose (paper, Table I).

Angles in the YAML are degrees (``_deg``); the properties give radians for the math.
"""

from __future__ import annotations

import math
from typing import Literal, Self

from pydantic import Field, model_validator

from harvestd.config.base import Section


class RevoluteJointConfig(Section):
    """A pan or tilt joint: a ClearPath servo behind a gearbox, driven by step pulses."""

    min_deg: float = Field(-25.0, ge=-90.0, le=90.0, description="lower position limit")
    max_deg: float = Field(25.0, ge=-90.0, le=90.0, description="upper position limit")
    max_velocity_deg_s: float = Field(
        400.0,
        gt=0.0,
        le=600.0,
        description="joint speed limit: the pulse board's step rate or the servo's 4000 rpm "
        "through the gearbox, whichever binds (docs/simulation.md, Joint limits)",
    )
    max_acceleration_deg_s2: float = Field(
        1600.0,
        gt=0.0,
        le=20000.0,
        description="joint acceleration limit: the gearbox's rated torque on the arm's "
        "inertia with an apple held, halved (docs/simulation.md, Joint limits)",
    )
    gear_ratio: float = Field(45.0, gt=0.0, le=1000.0, description="motor turns per joint turn")
    counts_per_rev: int = Field(800, ge=100, le=51200, description="step pulses per motor turn")
    backlash_deg: float = Field(
        0.10,
        ge=0.0,
        le=5.0,
        description="gearbox backlash, joint side: the counted angle is corrected for it by the "
        "last drive direction (docs/control.md)",
    )

    @model_validator(mode="after")
    def _min_below_max(self) -> Self:
        if self.min_deg >= self.max_deg:
            raise ValueError(f"min_deg ({self.min_deg}) must be below max_deg ({self.max_deg})")
        return self

    @property
    def min_rad(self) -> float:
        return math.radians(self.min_deg)

    @property
    def max_rad(self) -> float:
        return math.radians(self.max_deg)

    @property
    def max_velocity_rad_s(self) -> float:
        return math.radians(self.max_velocity_deg_s)

    @property
    def max_acceleration_rad_s2(self) -> float:
        return math.radians(self.max_acceleration_deg_s2)

    @property
    def backlash_rad(self) -> float:
        return math.radians(self.backlash_deg)

    @property
    def counts_per_rad(self) -> float:
        """Step pulses per radian of the joint (output side of the gearbox)."""
        return self.counts_per_rev * self.gear_ratio / (2.0 * math.pi)


class PanJointConfig(RevoluteJointConfig):
    """Pan (phi): a 45:1 parallel-shaft gearbox. 400 deg/s is 40,000 steps/s at 800 counts per
    motor turn (3000 rpm, under the servo's 4000); 1600 deg/s^2 is the gearbox's 10.02 N·m on
    0.18 kg·m^2, halved."""

    gear_ratio: float = Field(45.0, gt=0.0, le=1000.0, description="motor turns per joint turn")


class TiltJointConfig(RevoluteJointConfig):
    """Tilt (theta): an 80:1 worm gearbox. 225 deg/s is 40,000 steps/s at 800 counts per motor
    turn; 1000 deg/s^2 is the gearbox's 10.17 N·m, less the arm's weight, on 0.20 kg·m^2,
    halved."""

    max_velocity_deg_s: float = Field(
        225.0,
        gt=0.0,
        le=600.0,
        description="joint speed limit: the pulse board's step rate or the servo's 4000 rpm "
        "through the gearbox, whichever binds (docs/simulation.md, Joint limits)",
    )
    max_acceleration_deg_s2: float = Field(
        1000.0,
        gt=0.0,
        le=20000.0,
        description="joint acceleration limit: the gearbox's rated torque, less the arm's "
        "weight, on the arm's inertia with an apple held, halved (docs/simulation.md, Joint "
        "limits)",
    )
    gear_ratio: float = Field(80.0, gt=0.0, le=1000.0, description="motor turns per joint turn")
    backlash_deg: float = Field(
        0.20,
        ge=0.0,
        le=5.0,
        description="worm gearbox backlash, joint side: the counted angle is corrected for it "
        "by the last drive direction (docs/control.md)",
    )


class PrismaticPIConfig(Section):
    """Host PI on the BTL6 reading, driving the S2 valve command voltage."""

    kp_v_per_m: float = Field(30.0, gt=0.0, le=1000.0, description="volts per metre of error")
    ki_v_per_m_s: float = Field(6.0, ge=0.0, le=1000.0, description="volts per metre-second")
    output_min_v: float = Field(0.0, ge=-10.0, le=10.0, description="valve command floor")
    output_max_v: float = Field(10.0, ge=-10.0, le=10.0, description="valve command ceiling")
    null_v: float = Field(5.0, ge=-10.0, le=10.0, description="valve command that holds still")

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if not self.output_min_v < self.null_v < self.output_max_v:
            raise ValueError(
                f"need output_min_v < null_v < output_max_v, got "
                f"{self.output_min_v} / {self.null_v} / {self.output_max_v}"
            )
        return self


class PrismaticConfig(Section):
    """The pneumatic rodless cylinder carrying the pan-tilt module (stroke 0.61 m)."""

    min_m: float = Field(0.0, ge=0.0, le=2.0, description="carriage retracted end")
    max_m: float = Field(0.61, ge=0.0, le=2.0, description="carriage extended end (stroke)")
    mode: Literal["s2_setpoint", "host_pi"] = Field(
        "s2_setpoint", description="the S2's own set-point loop, or a host PI on the BTL6"
    )
    transducer_fitted: bool = Field(True, description="a BTL6 reads the carriage position")
    pi: PrismaticPIConfig = PrismaticPIConfig()
    s2_overrun_prior_m: float = Field(
        0.010,
        ge=-0.05,
        le=0.05,
        description="how far past its set-point the S2 stops, in the direction of travel, "
        "before a leg has measured it (the paper's S2 stopped at 0.111 / 0.208 / 0.311 m for "
        "0.1 / 0.2 / 0.3 m set-points); learnt from each leg after, and forgotten on reset",
    )
    s2_overrun_max_m: float = Field(
        0.05,
        gt=0.0,
        le=0.2,
        description="a learnt overrun beyond this is a disturbance, not the valve's steady error",
    )
    s2_overrun_legs: int = Field(
        8,
        ge=1,
        le=1000,
        description="the learnt overrun of a band of travel is the mean of its latest this "
        "many legs (1: the latest leg alone, which carries its spread into the next)",
    )
    s2_min_leg_m: float = Field(
        0.005,
        gt=0.0,
        le=0.1,
        description="the S2 makes no move for a set-point change within its dead band: "
        "the shortest leg sent",
    )

    @model_validator(mode="after")
    def _min_below_max(self) -> Self:
        if self.min_m >= self.max_m:
            raise ValueError(f"min_m ({self.min_m}) must be below max_m ({self.max_m})")
        if self.mode == "host_pi" and not self.transducer_fitted:
            raise ValueError("mode host_pi needs transducer_fitted: true (it closes on the BTL6)")
        return self


class HomeConfig(Section):
    """Where the arm waits between picks and releases the apple."""

    pan_deg: float = Field(0.0, ge=-90.0, le=90.0, description="home pan")
    tilt_deg: float = Field(0.0, ge=-90.0, le=90.0, description="home tilt")
    prismatic_m: float = Field(0.0, ge=0.0, le=2.0, description="home carriage position")


class ArmConfig(Section):
    """Links d1, d2, d3 of eq. 1, the three joints and the home pose."""

    d1_m: float = Field(0.0635, gt=0.0, le=2.0, description="height of the pan-tilt centre")
    d2_m: float = Field(0.0889, ge=-2.0, le=2.0, description="lateral offset of the centre")
    d3_m: float = Field(0.6985, gt=0.0, le=3.0, description="pan-tilt centre to tube mouth")
    pan: PanJointConfig = PanJointConfig()
    tilt: TiltJointConfig = TiltJointConfig()
    prismatic: PrismaticConfig = PrismaticConfig()
    home: HomeConfig = HomeConfig()
    max_step_rate_hz: float = Field(
        40000.0,
        gt=0.0,
        le=500000.0,
        description="highest pulse rate sent to the pulse board, per axis: 80 % of the "
        "firmware's 50,000 steps/s ceiling (both axes clean at it, docs/firmware.md)",
    )

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        problems: list[str] = []
        for name, joint in (("pan", self.pan), ("tilt", self.tilt)):
            rate = joint.max_velocity_rad_s * joint.counts_per_rad
            if rate > self.max_step_rate_hz:
                problems.append(
                    f"{name}: max_velocity_deg_s {joint.max_velocity_deg_s} needs {rate:.0f} "
                    f"steps/s, above max_step_rate_hz {self.max_step_rate_hz:.0f}"
                )
        home = self.home
        for name, value, lo, hi in (
            ("pan_deg", home.pan_deg, self.pan.min_deg, self.pan.max_deg),
            ("tilt_deg", home.tilt_deg, self.tilt.min_deg, self.tilt.max_deg),
            ("prismatic_m", home.prismatic_m, self.prismatic.min_m, self.prismatic.max_m),
        ):
            if not lo <= value <= hi:
                problems.append(f"home.{name} {value} is outside the joint's limits [{lo}, {hi}]")
        if problems:
            raise ValueError("; ".join(problems))
        return self
