"""The limits every backend applies to a command before it leaves the host: the joint velocity
and position limits, the pulse board's step-rate cap, the carriage stroke and the valve's
output range (all from ``arm``). Pure functions; the serial and the simulated devices both call
them, so the simulated robot is guarded exactly as the real one.
"""

from __future__ import annotations

import math

from harvestd.config.arm import (
    ArmConfig,
    PrismaticConfig,
    PrismaticPIConfig,
    RevoluteJointConfig,
)


def _clamp(value: float, low: float, high: float) -> float:
    return max(low, min(high, value))


def steps_per_s(rad_s: float, joint: RevoluteJointConfig, max_step_rate_hz: float) -> int:
    """Signed step rate (steps/s) for a joint velocity (rad/s), clamped to the joint's velocity
    limit and to the pulse board's rate."""
    limit = joint.max_velocity_rad_s
    rate = round(_clamp(rad_s, -limit, limit) * joint.counts_per_rad)
    cap = math.floor(max_step_rate_hz)
    return max(-cap, min(cap, rate))


def joint_counts(rad: float, joint: RevoluteJointConfig) -> int:
    """Step counts from the counter's zero for a joint angle (rad), clamped to the joint's
    position limits."""
    return round(_clamp(rad, joint.min_rad, joint.max_rad) * joint.counts_per_rad)


def move_rate_sps(arm: ArmConfig) -> int:
    """The positioning move's step rate (steps/s): the slower joint's velocity limit, at most
    the pulse board's rate, at least 1."""
    rate = min(
        arm.max_step_rate_hz,
        arm.pan.max_velocity_rad_s * arm.pan.counts_per_rad,
        arm.tilt.max_velocity_rad_s * arm.tilt.counts_per_rad,
    )
    return max(1, math.floor(rate))


def carriage_target_m(position_m: float, axis: PrismaticConfig) -> float:
    """A carriage set-point (m), clamped to the stroke."""
    return _clamp(position_m, axis.min_m, axis.max_m)


def valve_volts(volts: float, pi: PrismaticPIConfig) -> float:
    """A raw valve command (V), clamped to the PI's output range."""
    return _clamp(volts, pi.output_min_v, pi.output_max_v)
