"""Camera geometry: pinhole projection and the camera's pose in the base frame.

Frames: the base frame is x forward, y left, z up; the camera body is posed in it by
``ExtrinsicsConfig`` (roll, pitch, yaw about the body's x, y, z, applied as
``Rz(yaw) @ Ry(pitch) @ Rx(roll)``, so pitch > 0 looks down); the optical frame is fixed to the
body with z forward (the body's x), x right (the body's -y) and y down (the body's -z).
Pixel coordinates: ``u`` is the column and ``v`` the row, and the centre of pixel (row i,
column j) is at (u, v) = (j, i). Depth ``z`` is the optical-frame z, metres (what an RGB-D camera
reports), not the range along the ray.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from harvestd.config.camera import ExtrinsicsConfig, IntrinsicsConfig
from harvestd.drivers.interfaces import Intrinsics

FloatArray = npt.NDArray[np.float64]

# Columns are the optical frame's axes written in the body frame.
_OPTICAL_IN_BODY: FloatArray = np.array(
    [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], dtype=np.float64
)


@dataclass(frozen=True, slots=True)
class RigidTransform:
    """``p_to = rotation @ p_from + translation`` (metres)."""

    rotation: FloatArray  # (3, 3), orthonormal
    translation: FloatArray  # (3,)

    def apply(self, points: npt.ArrayLike) -> FloatArray:
        """Transform one point (3,) or many (..., 3)."""
        p = np.asarray(points, dtype=np.float64)
        out: FloatArray = p @ self.rotation.T + self.translation
        return out

    def inverse(self) -> RigidTransform:
        rt = self.rotation.T
        return RigidTransform(rt, -(rt @ self.translation))

    def then(self, other: RigidTransform) -> RigidTransform:
        """This transform followed by ``other``."""
        return RigidTransform(
            other.rotation @ self.rotation, other.rotation @ self.translation + other.translation
        )


def body_rotation(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Rotation of the camera body in the base frame, ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    out: FloatArray = rz @ ry @ rx
    return out


def optical_rotation(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """The optical frame's axes (columns) in the base frame, for the body's roll, pitch, yaw."""
    out: FloatArray = body_rotation(roll_rad, pitch_rad, yaw_rad) @ _OPTICAL_IN_BODY
    return out


def camera_to_base(extrinsics: ExtrinsicsConfig) -> RigidTransform:
    """Optical-frame points to base-frame points."""
    rotation = optical_rotation(
        math.radians(extrinsics.roll_deg),
        math.radians(extrinsics.pitch_deg),
        math.radians(extrinsics.yaw_deg),
    )
    translation = np.array([extrinsics.x_m, extrinsics.y_m, extrinsics.z_m], dtype=np.float64)
    return RigidTransform(rotation, translation)


def base_to_camera(extrinsics: ExtrinsicsConfig) -> RigidTransform:
    """Base-frame points to optical-frame points."""
    return camera_to_base(extrinsics).inverse()


def intrinsics_from_config(config: IntrinsicsConfig) -> Intrinsics:
    return Intrinsics(
        width_px=config.width_px,
        height_px=config.height_px,
        fx_px=config.fx_px,
        fy_px=config.fy_px,
        cx_px=config.cx_px,
        cy_px=config.cy_px,
    )


def deproject(u_px: float, v_px: float, z_m: float, intrinsics: Intrinsics) -> FloatArray:
    """The optical-frame point (3,) at depth ``z_m`` seen at pixel (u, v)."""
    return np.array(
        [
            (u_px - intrinsics.cx_px) / intrinsics.fx_px * z_m,
            (v_px - intrinsics.cy_px) / intrinsics.fy_px * z_m,
            z_m,
        ],
        dtype=np.float64,
    )


def project(points: npt.ArrayLike, intrinsics: Intrinsics) -> FloatArray:
    """Pixel coordinates (..., 2) as (u, v) of optical-frame points (..., 3) with z > 0."""
    p = np.asarray(points, dtype=np.float64)
    u = intrinsics.fx_px * p[..., 0] / p[..., 2] + intrinsics.cx_px
    v = intrinsics.fy_px * p[..., 1] / p[..., 2] + intrinsics.cy_px
    out: FloatArray = np.stack([u, v], axis=-1)
    return out


def ray_directions(intrinsics: Intrinsics) -> tuple[FloatArray, FloatArray]:
    """Per-column x/z (W,) and per-row y/z (H,) of the rays through the pixel centres: the ray
    through pixel (row i, column j) is ``(xs[j], ys[i], 1)`` in the optical frame."""
    xs = (np.arange(intrinsics.width_px, dtype=np.float64) - intrinsics.cx_px) / intrinsics.fx_px
    ys = (np.arange(intrinsics.height_px, dtype=np.float64) - intrinsics.cy_px) / intrinsics.fy_px
    return xs, ys
