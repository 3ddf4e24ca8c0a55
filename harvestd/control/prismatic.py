"""The prismatic PI: carriage position error (metres) to S2 valve command (volts)."""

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
