"""The prismatic PI (clamp, anti-windup, convergence on a first-order carriage) and the S2
set-points that allow for its overrun."""

from __future__ import annotations

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from harvestd.config.arm import PrismaticPIConfig
from harvestd.control.prismatic import PrismaticPI, s2_setpoint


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


STROKE = (0.0, 0.61)
MIN_LEG = 0.005


def _s2_lands(position: float, setpoint: float, overrun: float) -> float:
    """An S2 that stops ``overrun`` past its set-point in the direction of travel, and does not
    move for a change below ``MIN_LEG``; the stroke's ends stop it."""
    travel = setpoint - position
    if abs(travel) < MIN_LEG:
        return position
    return min(max(setpoint + (overrun if travel > 0 else -overrun), STROKE[0]), STROKE[1])


@given(
    st.floats(0.0, 0.61),
    st.floats(0.0, 0.61),
    st.floats(-0.02, 0.03),
)
def test_s2_setpoints_land_on_the_target_within_two_legs(
    target: float, start: float, overrun: float
) -> None:
    # An S2 that stops short of its set-point cannot be sent past the stroke to reach its end.
    assume(STROKE[0] - min(overrun, 0.0) <= target <= STROKE[1] + min(overrun, 0.0))
    position = start
    for _ in range(2):
        if abs(position - target) <= 1e-9:
            break
        setpoint = s2_setpoint(target, position, overrun, MIN_LEG, *STROKE)
        assert STROKE[0] <= setpoint <= STROKE[1]
        position = _s2_lands(position, setpoint, overrun)
    assert position == pytest.approx(target, abs=1e-9)


def test_a_carriage_that_overshot_by_its_overrun_is_staged_beyond_the_target() -> None:
    # 13 mm past 0.25 m: a 13 mm leg back would itself overrun 13 mm, so it stages below first.
    setpoint = s2_setpoint(0.25, 0.263, 0.013, MIN_LEG, *STROKE)
    staged = _s2_lands(0.263, setpoint, 0.013)
    assert staged < 0.25 - 0.013 - MIN_LEG
    assert _s2_lands(staged, s2_setpoint(0.25, staged, 0.013, MIN_LEG, *STROKE), 0.013) == (
        pytest.approx(0.25, abs=1e-12)
    )


def test_with_no_room_beyond_the_target_it_stages_on_the_near_side() -> None:
    # 10 mm below 0.60 m, an overrun of 12 mm: too close to go up, and no room above to stage.
    setpoint = s2_setpoint(0.60, 0.59, 0.012, MIN_LEG, *STROKE)
    staged = _s2_lands(0.59, setpoint, 0.012)
    assert staged < 0.59
    assert _s2_lands(staged, s2_setpoint(0.60, staged, 0.012, MIN_LEG, *STROKE), 0.012) == (
        pytest.approx(0.60, abs=1e-12)
    )
