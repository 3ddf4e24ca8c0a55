"""Quintic reference trajectories (paper eq. 3 with the boundary conditions of eq. 4).

The reference moves the tube mouth's (y, z) from a start to a target in t_f seconds with zero
velocity and acceleration at both ends. Base frame, metres, seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harvestd.control.kinematics import ArmModel, inverse_yz

# Peak |s'| and |s''| of the normalised quintic s(u) = 10u^3 - 15u^4 + 6u^5 on [0, 1].
QUINTIC_PEAK_VELOCITY = 1.875
QUINTIC_PEAK_ACCELERATION = 10.0 / math.sqrt(3.0)  # 5.7735


def _blend(u: float) -> tuple[float, float, float]:
    """s(u), s'(u), s''(u) of the normalised quintic, u clamped to [0, 1]."""
    u = min(max(u, 0.0), 1.0)
    u2 = u * u
    u3 = u2 * u
    s = u3 * (10.0 - 15.0 * u + 6.0 * u2)
    ds = 30.0 * u2 * (1.0 - 2.0 * u + u2)
    dds = 60.0 * u * (1.0 - 3.0 * u + 2.0 * u2)
    return s, ds, dds


@dataclass(frozen=True, slots=True)
class ReferenceSample:
    """Reference (y_r, z_r) and its first two time derivatives at one instant."""

    y_m: float
    z_m: float
    vy_m_s: float
    vz_m_s: float
    ay_m_s2: float
    az_m_s2: float


@dataclass(frozen=True, slots=True)
class QuinticYZ:
    """A quintic from (y0, z0) to (y1, z1) over ``duration_s``. Holds the end after t_f."""

    y0_m: float
    z0_m: float
    y1_m: float
    z1_m: float
    duration_s: float

    def __post_init__(self) -> None:
        if not self.duration_s > 0.0:
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}")

    def coefficients(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(a_y0..a_y5, a_z0..a_z5) of eq. 3 in powers of t (seconds)."""
        tf = self.duration_s

        def coeffs(p0: float, p1: float) -> tuple[float, ...]:
            d = p1 - p0
            return (p0, 0.0, 0.0, 10.0 * d / tf**3, -15.0 * d / tf**4, 6.0 * d / tf**5)

        return coeffs(self.y0_m, self.y1_m), coeffs(self.z0_m, self.z1_m)

    def sample(self, t_s: float) -> ReferenceSample:
        tf = self.duration_s
        s, ds, dds = _blend(t_s / tf)
        dy = self.y1_m - self.y0_m
        dz = self.z1_m - self.z0_m
        return ReferenceSample(
            y_m=self.y0_m + dy * s,
            z_m=self.z0_m + dz * s,
            vy_m_s=dy * ds / tf,
            vz_m_s=dz * ds / tf,
            ay_m_s2=dy * dds / tf**2,
            az_m_s2=dz * dds / tf**2,
        )


def joint_path_peaks(
    model: ArmModel, y0_m: float, z0_m: float, y1_m: float, z1_m: float, samples: int = 2001
) -> tuple[tuple[float, float], tuple[float, float]]:
    """Peak joint |velocity| and |acceleration| of (pan, tilt) along the quintic with t_f = 1 s.

    Joint velocity scales as 1/t_f and acceleration as 1/t_f^2 along the same path, so these two
    pairs give the peaks for any duration.
    """
    u = np.linspace(0.0, 1.0, samples)
    s = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    pan = np.empty(samples)
    tilt = np.empty(samples)
    for i, si in enumerate(s):
        pan[i], tilt[i] = inverse_yz(
            model.links, y0_m + (y1_m - y0_m) * si, z0_m + (z1_m - z0_m) * si
        )
    du = u[1] - u[0]
    peaks_v = []
    peaks_a = []
    for q in (pan, tilt):
        dq = np.gradient(q, du, edge_order=2)
        ddq = np.gradient(dq, du, edge_order=2)
        peaks_v.append(float(np.max(np.abs(dq))))
        peaks_a.append(float(np.max(np.abs(ddq))))
    return (peaks_v[0], peaks_v[1]), (peaks_a[0], peaks_a[1])


def fastest_duration(
    model: ArmModel,
    y0_m: float,
    z0_m: float,
    y1_m: float,
    z1_m: float,
    floor_s: float = 0.0,
    headroom: float = 1.0,
) -> float:
    """The shortest t_f (s) whose peak pan and tilt velocity and acceleration are within
    ``headroom`` (0 < headroom <= 1) of the joint limits; the rest of each limit is left for the
    feedback term of the law, which ``saturate`` would otherwise clip."""
    if not 0.0 < headroom <= 1.0:
        raise ValueError(f"headroom must be in (0, 1], got {headroom}")
    (v_pan, v_tilt), (a_pan, a_tilt) = joint_path_peaks(model, y0_m, z0_m, y1_m, z1_m)
    return max(
        floor_s,
        v_pan / (headroom * model.pan.max_velocity),
        v_tilt / (headroom * model.tilt.max_velocity),
        math.sqrt(a_pan / (headroom * model.pan.max_acceleration)),
        math.sqrt(a_tilt / (headroom * model.tilt.max_acceleration)),
    )
