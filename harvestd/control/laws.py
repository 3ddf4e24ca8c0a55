"""Velocity laws for pan and tilt, as pure functions of (measured joints, reference, gains).

``lyapunov`` is eq. 8 of the paper; ``open_loop`` is its feed-forward part alone (eq. 9).
Both return joint velocities in rad/s; ``saturate`` then clamps them to the joint limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from harvestd.control.kinematics import JointLimits, Links, forward_yz, jacobian_yz
from harvestd.control.trajectory import ReferenceSample

LAWS = ("lyapunov", "open_loop", "position")

# cos(pan) or cos(tilt) below this makes eq. 8 singular; the joint limits keep us far from it.
_MIN_COS = 0.05


@dataclass(frozen=True, slots=True)
class JointVelocity:
    """Commanded joint velocities, rad/s."""

    pan_rad_s: float
    tilt_rad_s: float


def tracking_error(
    links: Links, pan_rad: float, tilt_rad: float, ref: ReferenceSample
) -> tuple[float, float]:
    """(e_y, e_z) = (y - y_r, z - z_r) of eq. 7, metres."""
    y, z = forward_yz(links, pan_rad, tilt_rad)
    return y - ref.y_m, z - ref.z_m


def _decouple(links: Links, pan_rad: float, tilt_rad: float, vy: float, vz: float) -> JointVelocity:
    """Joint velocities that produce tube-mouth velocity (vy, vz): eq. 6, J omega = v, solved by
    substitution (J is lower triangular)."""
    (dy_dpan, _), (dz_dpan, dz_dtilt) = jacobian_yz(links, pan_rad, tilt_rad)
    # dy/dpan = d3 cos(pan) and dz/dtilt = -d3 cos(tilt) cos(pan).
    if dy_dpan < _MIN_COS * links.d3_m or -dz_dtilt < _MIN_COS * dy_dpan:
        raise ValueError(f"pan {pan_rad:.3f} rad / tilt {tilt_rad:.3f} rad is near a singularity")
    w_pan = vy / dy_dpan
    return JointVelocity(w_pan, (vz - dz_dpan * w_pan) / dz_dtilt)


def lyapunov(
    links: Links,
    pan_rad: float,
    tilt_rad: float,
    ref: ReferenceSample,
    k1: float,
    k2: float,
    feedforward: ReferenceSample | None = None,
) -> JointVelocity:
    """Eq. 8: feed-forward of (y_r', z_r') plus feedback -k1 e_y, -k2 e_z, so dV/dt <= 0.

    The error is taken against ``ref`` (the reference when the joints were read); the
    feed-forward velocity is ``feedforward``'s (default ``ref``'s), which may be sampled later,
    when the command will act."""
    ff = ref if feedforward is None else feedforward
    e_y, e_z = tracking_error(links, pan_rad, tilt_rad, ref)
    return _decouple(links, pan_rad, tilt_rad, -k1 * e_y + ff.vy_m_s, -k2 * e_z + ff.vz_m_s)


def open_loop(links: Links, pan_rad: float, tilt_rad: float, ref: ReferenceSample) -> JointVelocity:
    """Eq. 9: the reference velocity alone, no feedback of the error."""
    return _decouple(links, pan_rad, tilt_rad, ref.vy_m_s, ref.vz_m_s)


def saturate_joint(
    limits: JointLimits, position: float, velocity: float, previous: float, dt_s: float
) -> float:
    """Clamp one joint's velocity command to its limits.

    The result is within +-max_velocity, changes from ``previous`` by at most max_acceleration *
    dt, and never drives the joint past a position limit: toward a limit, the speed is capped so
    the joint can still stop before it at max_acceleration, and so one period cannot cross it.
    """
    v = min(max(velocity, -limits.max_velocity), limits.max_velocity)
    step = limits.max_acceleration * dt_s
    v = min(max(v, previous - step), previous + step)
    room_up = limits.upper - position
    room_down = position - limits.lower
    v_up = min(math.sqrt(2.0 * limits.max_acceleration * max(room_up, 0.0)), room_up / dt_s)
    v_down = min(math.sqrt(2.0 * limits.max_acceleration * max(room_down, 0.0)), room_down / dt_s)
    return min(max(v, -v_down), v_up)


def saturate(
    pan: JointLimits,
    tilt: JointLimits,
    pan_rad: float,
    tilt_rad: float,
    command: JointVelocity,
    previous: JointVelocity,
    dt_s: float,
) -> JointVelocity:
    """``saturate_joint`` on both revolute joints."""
    return JointVelocity(
        saturate_joint(pan, pan_rad, command.pan_rad_s, previous.pan_rad_s, dt_s),
        saturate_joint(tilt, tilt_rad, command.tilt_rad_s, previous.tilt_rad_s, dt_s),
    )
