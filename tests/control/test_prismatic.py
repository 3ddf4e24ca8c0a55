"""The prismatic PI: clamp, anti-windup, and convergence on a first-order carriage."""

from __future__ import annotations

import pytest

from harvestd.config.arm import PrismaticPIConfig
from harvestd.control.prismatic import PrismaticPI


def _carriage(pi: PrismaticPI, target: float, seconds: float, disturbance: float = 0.0) -> float:
    """Carriage speed (m/s) = 0.15 * (volts - null) + disturbance, saturating at 1 m/s."""
    x, dt, t = 0.0, 0.005, 0.0
    while t < seconds:
        u = pi.step(target, x, dt)
        speed = max(-1.0, min(1.0, 0.15 * (u - pi.null_v) + disturbance))
        x += speed * dt
        t += dt
    return x


def test_output_is_clamped() -> None:
    pi = PrismaticPI.from_config(PrismaticPIConfig())
    assert pi.step(0.6, 0.0, 0.005) == pi.output_max_v
    pi.reset()
    assert pi.step(0.0, 0.6, 0.005) == pi.output_min_v


def test_zero_error_holds_at_null() -> None:
    pi = PrismaticPI.from_config(PrismaticPIConfig())
    assert pi.step(0.3, 0.3, 0.005) == pytest.approx(pi.null_v)


def test_integral_removes_a_constant_disturbance() -> None:
    pi = PrismaticPI.from_config(PrismaticPIConfig())
    final = _carriage(pi, 0.3, 20.0, disturbance=-0.05)
    assert final == pytest.approx(0.3, abs=5e-4)


def test_anti_windup_limits_overshoot_after_saturation() -> None:
    cfg = PrismaticPIConfig(kp_v_per_m=30.0, ki_v_per_m_s=40.0)
    with_aw = PrismaticPI.from_config(cfg)
    x, dt, peak = 0.0, 0.005, 0.0
    for _ in range(2000):
        u = with_aw.step(0.5, x, dt)
        x += max(-1.0, min(1.0, 0.15 * (u - with_aw.null_v))) * dt
        peak = max(peak, x)
    # While saturated the integral was held: it never wound up past what one
    # unsaturated sample adds, so the overshoot stays small.
    assert peak < 0.5 + 0.03
    assert x == pytest.approx(0.5, abs=2e-3)
