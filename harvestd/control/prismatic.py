"""The carriage: the host PI (position error in metres to S2 valve volts) and the set-points
that land the S2's own positioning loop on a target despite its steady overrun."""

from __future__ import annotations

from dataclasses import dataclass

from harvestd.config.arm import PrismaticPIConfig


@dataclass(slots=True)
class PrismaticPI:
    """PI with an output clamp and conditional-integration anti-windup.

    Output = null + kp e + ki integral(e), clamped to [output_min, output_max]. While the
    output is saturated the integral does not grow in the direction that deepens saturation.
    """

    kp_v_per_m: float
    ki_v_per_m_s: float
    output_min_v: float
    output_max_v: float
    null_v: float
    integral_m_s: float = 0.0

    @classmethod
    def from_config(cls, pi: PrismaticPIConfig) -> PrismaticPI:
        return cls(pi.kp_v_per_m, pi.ki_v_per_m_s, pi.output_min_v, pi.output_max_v, pi.null_v)

    def reset(self) -> None:
        self.integral_m_s = 0.0

    def step(self, setpoint_m: float, measured_m: float, dt_s: float) -> float:
        """One update; returns the valve command in volts."""
        error = setpoint_m - measured_m
        trial = self.integral_m_s + error * dt_s
        raw = self.null_v + self.kp_v_per_m * error + self.ki_v_per_m_s * trial
        if (raw > self.output_max_v and error > 0.0) or (raw < self.output_min_v and error < 0.0):
            trial = self.integral_m_s  # saturated and pushing further: hold the integral
            raw = self.null_v + self.kp_v_per_m * error + self.ki_v_per_m_s * trial
        self.integral_m_s = trial
        return min(max(raw, self.output_min_v), self.output_max_v)


def s2_setpoint(
    target_m: float,
    position_m: float,
    overrun_m: float,
    min_leg_m: float,
    lower_m: float,
    upper_m: float,
) -> float:
    """The S2 set-point (metres) for the next leg of a carriage at rest at ``position_m`` toward
    ``target_m``, within the stroke [``lower_m``, ``upper_m``].

    The S2 stops ``overrun_m`` past its set-point in the direction of travel (negative: short of
    it) and makes no move shorter than ``min_leg_m``, so the set-point is moved back by the
    overrun. Where that leaves too short a leg (the carriage overshot by about the overrun), the
    set-point is a staging point instead, from which the next leg is long enough to land on the
    target: beyond the target if the stroke allows, else further back on this side.
    """
    ahead = 1.0 if target_m >= position_m else -1.0
    command = target_m - ahead * overrun_m
    if (command - position_m) * ahead < min_leg_m:
        reach = abs(overrun_m) + 2.0 * min_leg_m
        for stage in (
            target_m + ahead * reach,
            target_m - ahead * (abs(target_m - position_m) + reach),
        ):
            if lower_m <= stage <= upper_m:
                command = stage - (1.0 if stage >= position_m else -1.0) * overrun_m
                break
    return min(max(command, lower_m), upper_m)
