"""The marker on the tube, as numbers: where its corners are in the tube frame, and in the base
frame at given joints. Pure: numpy only (the image side is ``perception/geometry.py``).

Frames: the base frame is x forward, y left, z up; the tube frame has its origin at the mouth
and its axes ``kinematics.tube_rotation`` (x along the tube); the marker plate faces back along
the tube (``config/marker.py``); the optical frame is x right, y down, z forward
(``perception/geometry.py``). Metres and radians.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from harvestd.control.kinematics import Joints, Links, forward, tube_rotation

FloatArray = npt.NDArray[np.float64]

# Corners about the plate's centre in the tube frame, per unit side, in OpenCV's order as the
# marker is printed: top-left, top-right, bottom-right, bottom-left. The plate's "right" (marker
# x) is the tube's -y and its "up" (marker y) the tube's +z.
_UNIT_CORNERS: FloatArray = np.array(
    [[0.0, 0.5, 0.5], [0.0, -0.5, 0.5], [0.0, -0.5, -0.5], [0.0, 0.5, -0.5]], dtype=np.float64
)
MARKER_NORMAL_IN_TUBE: FloatArray = np.array([-1.0, 0.0, 0.0])  # the plate faces the tube's -x


def corners_in_tube(centre_m: npt.ArrayLike, size_m: float) -> FloatArray:
    """The marker's 4 corners (4, 3) in the tube frame, its centre at ``centre_m`` (3,)."""
    out: FloatArray = np.asarray(centre_m, dtype=np.float64) + size_m * _UNIT_CORNERS
    return out


def tube_pose(links: Links, q: Joints) -> tuple[FloatArray, FloatArray]:
    """The tube frame in the base frame at joints ``q``: rotation (3, 3) and mouth (3,)."""
    mouth = forward(links, q)
    return (
        np.array(tube_rotation(q), dtype=np.float64),
        np.array([mouth.x_m, mouth.y_m, mouth.z_m], dtype=np.float64),
    )


def corners_in_base(links: Links, q: Joints, centre_m: npt.ArrayLike, size_m: float) -> FloatArray:
    """The marker's 4 corners (4, 3) in the base frame at joints ``q``."""
    rotation, mouth = tube_pose(links, q)
    out: FloatArray = corners_in_tube(centre_m, size_m) @ rotation.T + mouth
    return out
