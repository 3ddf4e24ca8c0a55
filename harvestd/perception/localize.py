"""From a detection and the aligned depth map to the apple's centre in the camera optical frame
(metres). Depth pixels of 0 carry no measurement and are never used.

Two methods:

- ``paper`` (Section II.A): the mean depth over the bounding box, back-projected from the box
  centre. Faithful, so it inherits the method's biases: the box's corners hold leaves and the
  row behind, which pull the depth away from the fruit, and the depth is that of the visible
  surface, not the centre, so the point lies short by about two thirds of the radius even on
  a clean box.
- ``surface`` (the default): only the apple's own pixels (its mask, less the pixels whose
  depth puts them on something else); the centre's ray from a circle of the apple's apparent
  radius fitted to the part of the outline that is its own silhouette, not the edge of a leaf
  or fruit in front (``harvestd.perception.silhouette``), and the distance from the pixels'
  depths on a sphere around that ray. Under occlusion the visible pixels' centroid is off
  the centre by up to a radius; the silhouette is not.
- ``centroid``: only the apple's own pixels (its mask), holes and pixels far from the fruit's
  depth rejected; each pixel's surface point is carried to the front of the sphere on the ray
  through the mask's centroid (the sphere's profile, from the pixel's distance to the
  centroid), the median of those is the surface distance, and the centre is that surface point
  pushed one radius further along the viewing ray. Exact for a clear apple; a leaf over one
  side pulls the centroid, and the point, to the other.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import numpy.typing as npt

from harvestd.config.perception import SilhouetteConfig
from harvestd.drivers.interfaces import Intrinsics
from harvestd.perception.detection import BoolArray, Detection
from harvestd.perception.geometry import deproject
from harvestd.perception.silhouette import Fix, locate_centre

F64 = npt.NDArray[np.float64]
Method = Literal["surface", "centroid", "paper"]


def localize(
    depth_m: npt.NDArray[np.float32],
    intrinsics: Intrinsics,
    detection: Detection,
    method: Method = "surface",
    radius_m: float = 0.04,
    silhouette: SilhouetteConfig | None = None,
) -> F64 | None:
    """The apple's centre (3,) in the optical frame, or None if the box holds no depth."""
    found = localize_sphere(depth_m, intrinsics, detection, method, radius_m, silhouette)
    return None if found is None else found[0]


def localize_sphere(
    depth_m: npt.NDArray[np.float32],
    intrinsics: Intrinsics,
    detection: Detection,
    method: Method = "surface",
    radius_m: float = 0.04,
    silhouette: SilhouetteConfig | None = None,
) -> tuple[F64, float] | None:
    """The apple's centre (3,) in the optical frame and its radius (metres): the radius the
    silhouette fit settled on (``surface``), else the assumed ``radius_m``; None if the box
    holds no depth."""
    if method == "paper":
        centre = localize_paper(depth_m, intrinsics, detection)
    elif method == "centroid":
        centre = localize_centroid(depth_m, intrinsics, detection, radius_m)
    else:
        fix = localize_surface(depth_m, intrinsics, detection, radius_m, silhouette)
        return None if fix is None else (fix.centre_m, fix.radius_m)
    return None if centre is None else (centre, radius_m)


def localize_surface(
    depth_m: npt.NDArray[np.float32],
    intrinsics: Intrinsics,
    detection: Detection,
    radius_m: float,
    config: SilhouetteConfig | None = None,
) -> Fix | None:
    """The centre from the apple's silhouette and depth, with how much of the apple is seen.
    A detection without a mask stands for the ellipse inscribed in its box, whose edge lies
    ``box_edge_inset_px`` inside the outline."""
    config = config or SilhouetteConfig()
    if detection.mask is not None:
        return locate_centre(depth_m, intrinsics, detection, detection.mask, radius_m, config)
    boxed = config.model_copy(update={"edge_inset_px": config.box_edge_inset_px})
    return locate_centre(
        depth_m, intrinsics, detection, _inscribed_disc(detection), radius_m, boxed
    )


def localize_paper(
    depth_m: npt.NDArray[np.float32], intrinsics: Intrinsics, detection: Detection
) -> F64 | None:
    """Mean valid depth over the box, back-projected from the box centre."""
    box = depth_m[detection.y0 : detection.y1, detection.x0 : detection.x1]
    valid = box[box > 0.0]
    if valid.size == 0:
        return None
    u, v = detection.centre_px
    return deproject(u, v, float(valid.mean(dtype=np.float64)), intrinsics)


def localize_centroid(
    depth_m: npt.NDArray[np.float32],
    intrinsics: Intrinsics,
    detection: Detection,
    radius_m: float,
) -> F64 | None:
    """Robust front-surface depth over the apple's pixels, corrected to its centre on the ray
    through the mask's centroid."""
    mask = detection.mask if detection.mask is not None else _inscribed_disc(detection)
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return None
    u_c = float(cols.mean()) + detection.x0
    v_c = float(rows.mean()) + detection.y0
    z = depth_m[rows + detection.y0, cols + detection.x0].astype(np.float64)
    valid = z > 0.0
    if not np.any(valid):
        return None
    z, u, v = z[valid], cols[valid] + detection.x0, rows[valid] + detection.y0
    # Leaves in front and the row behind are far from the fruit's own depth.
    keep = np.abs(z - np.median(z)) <= 1.5 * radius_m
    if np.count_nonzero(keep) >= 3:
        z, u, v = z[keep], u[keep], v[keep]
    # Each pixel's surface point, measured along the centroid's ray and moved to where that
    # ray meets the sphere's front (the sphere's profile at the pixel's distance from the
    # centroid, in units of the apparent radius).
    k = intrinsics
    axis = deproject(u_c, v_c, 1.0, k)
    axis /= math.sqrt(float(axis @ axis))
    along = z * ((u - k.cx_px) / k.fx_px * axis[0] + (v - k.cy_px) / k.fy_px * axis[1] + axis[2])
    radius_px = k.fx_px * radius_m / float(np.median(along))
    rho2 = ((u - u_c) ** 2 + (v - v_c) ** 2) / radius_px**2
    inner = rho2 < 0.8
    if np.count_nonzero(inner) >= 3:
        along, rho2 = along[inner], rho2[inner]
    front = along - radius_m * (1.0 - np.sqrt(np.clip(1.0 - rho2, 0.0, 1.0)))
    centre: F64 = (float(np.median(front)) + radius_m) * axis
    return centre


def _inscribed_disc(detection: Detection) -> BoolArray:
    """The ellipse inscribed in the box, for detectors that give no mask."""
    h, w = detection.height_px, detection.width_px
    yy = (np.arange(h) + 0.5 - h / 2.0) / (h / 2.0)
    xx = (np.arange(w) + 0.5 - w / 2.0) / (w / 2.0)
    out: BoolArray = (yy[:, None] ** 2 + xx[None, :] ** 2) <= 1.0
    return out
