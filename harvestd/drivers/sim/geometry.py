"""The plant's own geometry: where the tube mouth and the camera are, as chains of rigid motions.

The simulator must not borrow the geometry it checks. The controller's forward kinematics
(``control/kinematics.py``, eq. 1 written out) and the perception's camera model
(``perception/geometry.py``) are not used here: a sign error in either would otherwise move the
simulated robot the same wrong way and cancel out. This module builds the same physical robot
from its parts, as 4x4 homogeneous transforms (numpy, metres and radians), and the tests check
that the two derivations agree (``tests/sim/test_plant_geometry.py``).

Frames. Base: x forward along the carriage's rail, y to the left, z up. A transform ``T`` maps
points of a child frame into its parent's: ``p_parent = T @ (p_child, 1)``; its first three
columns are the child's axes and its last the child's origin, written in the parent.

The arm, base to mouth (``ArmChain``):

1. carriage: slides ``D`` along the base x axis;
2. pan-tilt centre: fixed on the carriage, ``d2`` to the left and ``d1`` up;
3. tilt joint: turns by ``theta`` about the centre's y axis (right-handed: theta > 0 takes the
   tube's far end down);
4. pan joint: carried by the tilt, turns by ``phi`` about the tilted frame's z axis (phi > 0
   turns the tube to the left);
5. tube: the mouth is ``d3`` along the pan frame's x axis, which is the tube's axis.

Tilt is the outer joint: the mouth's height then depends on pan (the paper's ``cos(phi)`` in
z) and its lateral offset does not depend on tilt, as eq. 1 has it.

The camera (``CameraGeometry``): the body sits at the configured (x, y, z) and is turned by
yaw about the base z, then pitch about the new y, then roll about the newest x (pitch > 0 looks
down). The optical frame rides on the body: its z looks forward (the body's x), its x points to
the image's right (the body's -y) and its y to the image's bottom (the body's -z). A pinhole
projects an optical-frame point (X, Y, Z) to column u = fx X / Z + cx and row v = fy Y / Z + cy,
the centre of pixel (row i, column j) being at (u, v) = (j, i).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from harvestd.config.arm import ArmConfig
from harvestd.config.camera import CameraConfig
from harvestd.config.marker import MarkerConfig
from harvestd.drivers.interfaces import Intrinsics

F64 = npt.NDArray[np.float64]
XYZ = tuple[float, float, float]


class JointTruth(NamedTuple):
    """The true tube-side joints: pan and tilt (rad), carriage (m)."""

    pan_rad: float
    tilt_rad: float
    prismatic_m: float


class Position(NamedTuple):
    """A point in the base frame, metres."""

    x_m: float
    y_m: float
    z_m: float


# --- rigid transforms -----------------------------------------------------------------------


def _identity(shape: tuple[int, ...]) -> F64:
    out = np.zeros((*shape, 4, 4))
    for i in range(4):
        out[..., i, i] = 1.0
    return out


def translation(x: npt.ArrayLike, y: npt.ArrayLike, z: npt.ArrayLike) -> F64:
    """A shift by (x, y, z); array arguments give a stack of transforms (..., 4, 4)."""
    xs, ys, zs = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (x, y, z)))
    out = _identity(xs.shape)
    out[..., 0, 3] = xs
    out[..., 1, 3] = ys
    out[..., 2, 3] = zs
    return out


def rotation(axis: int, angle_rad: npt.ArrayLike) -> F64:
    """A right-handed turn by ``angle_rad`` about axis 0 (x), 1 (y) or 2 (z) of the frame."""
    a = np.asarray(angle_rad, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    i, j = (axis + 1) % 3, (axis + 2) % 3  # the turn takes axis i towards axis j
    out = _identity(a.shape)
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., j, i] = s
    out[..., i, j] = -s
    return out


def inverse(t: F64) -> F64:
    """The inverse of a rigid transform (rotation transposed, origin taken back)."""
    out = _identity(t.shape[:-2])
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t[..., :3, 3])
    return out


def transform_points(t: F64, points: npt.ArrayLike) -> F64:
    """Points (3,) or (..., 3) of the child frame of ``t`` in its parent frame."""
    p = np.asarray(points, dtype=np.float64)
    out: F64 = p @ t[:3, :3].T + t[:3, 3]
    return out


# --- the arm --------------------------------------------------------------------------------

_X, _Y, _Z = 0, 1, 2


class ArmChain:
    """Base -> carriage -> pan-tilt centre -> tilt -> pan -> tube mouth (module docstring)."""

    def __init__(self, d1_m: float, d2_m: float, d3_m: float) -> None:
        self.d1_m, self.d2_m, self.d3_m = d1_m, d2_m, d3_m
        self._centre_on_carriage = translation(0.0, d2_m, d1_m)
        self._mouth_on_pan = translation(d3_m, 0.0, 0.0)

    @classmethod
    def from_config(cls, arm: ArmConfig) -> ArmChain:
        return cls(arm.d1_m, arm.d2_m, arm.d3_m)

    def mouth_frame(
        self, pan_rad: npt.ArrayLike, tilt_rad: npt.ArrayLike, carriage_m: npt.ArrayLike
    ) -> F64:
        """The mouth's frame in the base frame, (4, 4), or (n, 4, 4) for arrays of joints:
        column 3 is the mouth, column 0 the tube's axis pointing out of it."""
        zero = np.zeros_like(np.asarray(carriage_m, dtype=np.float64))
        carriage = translation(carriage_m, zero, zero)
        out: F64 = (
            carriage
            @ self._centre_on_carriage
            @ rotation(_Y, tilt_rad)
            @ rotation(_Z, pan_rad)
            @ self._mouth_on_pan
        )
        return out

    def pose(self, pan_rad: float, tilt_rad: float, carriage_m: float) -> tuple[XYZ, XYZ]:
        """The tube mouth (metres) and the unit vector along the tube out of it, base frame."""
        m = self.mouth_frame(pan_rad, tilt_rad, carriage_m).tolist()
        return (m[0][3], m[1][3], m[2][3]), (m[0][0], m[1][0], m[2][0])

    def mouth(self, pan_rad: float, tilt_rad: float, carriage_m: float) -> XYZ:
        """The tube mouth in the base frame, metres."""
        return self.pose(pan_rad, tilt_rad, carriage_m)[0]

    def axis(self, pan_rad: float, tilt_rad: float) -> XYZ:
        """Unit vector along the tube, out of the mouth, base frame (the carriage moves none)."""
        return self.pose(pan_rad, tilt_rad, 0.0)[1]

    def along_path(
        self, pans: list[float], tilts: list[float], carriages: list[float]
    ) -> tuple[list[XYZ], list[XYZ]]:
        """Mouths and tube axes at each of a run of joint values (one stacked product)."""
        m = self.mouth_frame(pans, tilts, carriages)
        mouths = [(x, y, z) for x, y, z in m[:, :3, 3].tolist()]
        axes = [(x, y, z) for x, y, z in m[:, :3, 0].tolist()]
        return mouths, axes


# --- the marker -----------------------------------------------------------------------------

# The marker frame's axes (columns x, y, z) in the tube frame, ``config/marker.py``'s
# convention: x (the pattern's right as the camera sees it) = tube -y, y (its up) = tube +z,
# z (out of the face, toward the camera) = tube -x.
_MARKER_AXES_ON_TUBE = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def marker_on_tube(marker: MarkerConfig) -> F64:
    """The marker frame in the tube (mouth) frame, (4, 4): origin at the plate's centre, x to
    the pattern's right, y up the pattern, z out of its face (OpenCV's marker frame)."""
    out = translation(marker.x_m, marker.y_m, marker.z_m)
    out[:3, :3] = _MARKER_AXES_ON_TUBE
    return out


# --- the camera -----------------------------------------------------------------------------

# The optical frame's axes (columns x, y, z) in the camera body: x = body -y (image right),
# y = body -z (image down), z = body x (forward).
_OPTICAL_ON_BODY = np.array(
    [
        [0.0, 0.0, 1.0, 0.0],
        [-1.0, 0.0, 0.0, 0.0],
        [0.0, -1.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


class CameraGeometry:
    """Where the configured camera is and how it images a point (module docstring)."""

    def __init__(self, camera: CameraConfig) -> None:
        e = camera.extrinsics
        body = (
            translation(e.x_m, e.y_m, e.z_m)
            @ rotation(_Z, math.radians(e.yaw_deg))
            @ rotation(_Y, math.radians(e.pitch_deg))
            @ rotation(_X, math.radians(e.roll_deg))
        )
        self.optical_to_base: F64 = body @ _OPTICAL_ON_BODY
        self.base_to_optical: F64 = inverse(self.optical_to_base)
        self.intrinsics = Intrinsics(**camera.intrinsics.model_dump())  # the same six fields

    def to_optical(self, points_base: npt.ArrayLike) -> F64:
        """Base-frame points (3,) or (..., 3) in the optical frame."""
        return transform_points(self.base_to_optical, points_base)

    def to_base(self, points_optical: npt.ArrayLike) -> F64:
        """Optical-frame points (3,) or (..., 3) in the base frame."""
        return transform_points(self.optical_to_base, points_optical)

    def pixel(self, point_optical: Sequence[float] | F64) -> tuple[float, float]:
        """(u, v) where the optical-frame point (x, y, z), z > 0, is imaged."""
        x, y, z = (float(c) for c in point_optical)
        k = self.intrinsics
        return k.fx_px * x / z + k.cx_px, k.fy_px * y / z + k.cy_px

    def ray_slopes(self) -> tuple[F64, F64]:
        """x/z per column (W,) and y/z per row (H,) of the rays through the pixel centres: the
        ray through pixel (row i, column j) is ``(xs[j], ys[i], 1)`` in the optical frame."""
        k = self.intrinsics
        xs: F64 = (np.arange(k.width_px, dtype=np.float64) - k.cx_px) / k.fx_px
        ys: F64 = (np.arange(k.height_px, dtype=np.float64) - k.cy_px) / k.fy_px
        return xs, ys
