"""The end-effector's fiducial marker in a frame: its corners, its pose and the tube mouth.

Pure: an RGB image (and its aligned depth), the colour intrinsics, ``MarkerConfig`` and the
camera's extrinsics in; a ``MarkerSeen`` or a ``MarkerNotSeen`` (with the reason) out.

1. ``cv2.aruco.ArucoDetector`` finds the marker of the configured dictionary and id, its four
   corners refined to sub-pixel (``CORNER_REFINE_SUBPIX``), in OpenCV's order: top-left,
   top-right, bottom-right, bottom-left as the pattern reads.
2. ``cv2.solvePnP`` (``SOLVEPNP_IPPE_SQUARE``) poses the square from its corners.
3. With depth, the pose is refined: a plane is fitted to the depth pixels of the plate (the
   square and most of its white border, ``marker.border_m``; least squares, one pass rejecting
   outliers beyond 3 sigma), the corner pixels' rays are met
   with that plane, and the marker frame is the rigid fit (Kabsch) of the model's corners to
   those four points. The depth fixes the marker's distance and its facing, which a corner
   fit alone resolves worst; the corners still fix where it is across the image.
4. A finding is refused (``MarkerNotSeen``, with the reason) when a quarter of the plate has
   more than ``_HIDDEN_MAX`` of its depth off the plane (something in front of it), or when
   the corners lie more than ``MAX_REPROJECTION_PX`` (RMS) from the posed square (a corner
   hidden or misread): a wrong measurement would be worse than none.
5. The tube mouth is where ``MarkerConfig`` puts it from the marker, taken to the base frame by
   the extrinsics.

Frames: the marker frame is OpenCV's (origin at the square's centre, x to the pattern's right,
y up it, z out of its face); the camera optical frame is x right, y down, z forward; the base
frame x forward, y left, z up. Metres and pixels.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import numpy.typing as npt

from harvestd.config.camera import ExtrinsicsConfig
from harvestd.config.marker import MarkerConfig
from harvestd.drivers.interfaces import Intrinsics
from harvestd.perception.geometry import RigidTransform, camera_to_base

FloatArray = npt.NDArray[np.float64]
XYZ = tuple[float, float, float]

MAX_REPROJECTION_PX = 1.0  # corners farther (RMS) from the posed square: one is hidden
MIN_DEPTH_POINTS = 30  # fewer valid depth pixels inside the square: the corners' pose alone
_INSET_PX = 3.0  # the depth is read this far inside the plate's edge (its holes, its blur)
_PLANE_TOL_M = 0.003  # depth this close to the corners' plane is always the plate's
_HIDDEN_MAX = 0.1  # more of a quarter of the plate off its plane: the marker is partly hidden


@dataclass(frozen=True, slots=True)
class MarkerSeen:
    """The marker, found.

    ``corners_px`` (4, 2): (u, v) of the black square's corners, OpenCV's order;
    ``marker_to_camera``: marker-frame points to optical-frame points; ``mouth_camera_m`` and
    ``mouth_base_m``: the tube mouth in the optical and base frames; ``depth_points``: the depth
    pixels the pose was refined with (0: from the corners alone); ``reprojection_px``: the RMS
    distance of the posed corners from the detected ones."""

    corners_px: FloatArray
    marker_to_camera: RigidTransform
    mouth_camera_m: XYZ
    mouth_base_m: XYZ
    depth_points: int
    reprojection_px: float


@dataclass(frozen=True, slots=True)
class MarkerNotSeen:
    """No usable marker in the frame; ``reason`` says why, for people."""

    reason: str


MarkerResult = MarkerSeen | MarkerNotSeen


def mouth_in_marker(marker: MarkerConfig) -> FloatArray:
    """The tube mouth in the marker frame (3,), metres. ``MarkerConfig`` puts the plate's centre
    at (x, y, z) in the tube frame, with the marker's x the tube's -y, its y the tube's +z and
    its z the tube's -x; the mouth, the tube frame's origin, is then at (y, -z, x)."""
    return np.array([marker.y_m, -marker.z_m, marker.x_m], dtype=np.float64)


def model_corners(size_m: float) -> FloatArray:
    """The black square's corners (4, 3) in the marker frame, OpenCV's order."""
    h = size_m / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]], dtype=np.float64)


@lru_cache(maxsize=8)
def _detector(dictionary: str) -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 4
    params.cornerRefinementMaxIterations = 50
    params.cornerRefinementMinAccuracy = 0.01
    return cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)), params
    )


def _check_frame(
    rgb: npt.NDArray[np.uint8], depth_m: npt.NDArray[np.float32] | None, intrinsics: Intrinsics
) -> None:
    shape = (intrinsics.height_px, intrinsics.width_px)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"marker: rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if rgb.shape[:2] != shape:
        raise ValueError(f"marker: rgb is {rgb.shape[:2]}, the intrinsics say {shape}")
    if depth_m is not None and depth_m.shape != shape:
        raise ValueError(f"marker: depth is {depth_m.shape}, the intrinsics say {shape}")


def detect_corners(rgb: npt.NDArray[np.uint8], marker: MarkerConfig) -> FloatArray | MarkerNotSeen:
    """The configured marker's corners (4, 2), sub-pixel, OpenCV's order; or why not."""
    gray = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    corners, ids, _ = _detector(marker.dictionary).detectMarkers(gray)
    found = [] if ids is None else [int(i) for i in ids.reshape(-1)]
    hits = [c for c, i in zip(corners, found, strict=True) if i == marker.id]
    if not hits:
        others = f" (ids seen: {', '.join(map(str, sorted(found)))})" if found else ""
        return MarkerNotSeen(f"marker {marker.dictionary} id {marker.id} not in view{others}")
    if len(hits) > 1:
        return MarkerNotSeen(f"marker id {marker.id} seen {len(hits)} times: ambiguous")
    out: FloatArray = np.asarray(hits[0], dtype=np.float64).reshape(4, 2)
    return out


def _camera_matrix(k: Intrinsics) -> FloatArray:
    return np.array(
        [[k.fx_px, 0.0, k.cx_px], [0.0, k.fy_px, k.cy_px], [0.0, 0.0, 1.0]], dtype=np.float64
    )


def _rays(corners_px: FloatArray, k: Intrinsics) -> FloatArray:
    """The rays (n, 3) through pixels (n, 2), scaled to optical z = 1."""
    return np.column_stack(
        [
            (corners_px[:, 0] - k.cx_px) / k.fx_px,
            (corners_px[:, 1] - k.cy_px) / k.fy_px,
            np.ones(len(corners_px)),
        ]
    )


def fit_plane(points: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    """The plane through points (n, 3) by least squares, one pass rejecting residuals beyond 3
    sigma: (its centroid, its unit normal pointing toward the camera, -z); None if degenerate."""
    keep = np.ones(len(points), dtype=np.bool_)
    centroid, normal = points.mean(axis=0), np.zeros(3)
    for _ in range(2):
        chosen = points[keep]
        if len(chosen) < 3:
            return None
        centroid = chosen.mean(axis=0)
        _, sv, vt = np.linalg.svd(chosen - centroid, full_matrices=False)
        if sv[1] <= 1e-12:
            return None
        normal = vt[2]
        residual = (points - centroid) @ normal
        sigma = float(np.sqrt(np.mean(residual[keep] ** 2)))
        keep = np.abs(residual) <= max(3.0 * sigma, 1e-6)
    if normal[2] > 0.0:
        normal = -normal
    return centroid, normal


def kabsch(model: FloatArray, measured: FloatArray) -> RigidTransform:
    """The rigid transform taking ``model`` points (n, 3) closest to ``measured`` (n, 3)."""
    mc, sc = model.mean(axis=0), measured.mean(axis=0)
    h = (model - mc).T @ (measured - sc)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return RigidTransform(rotation, sc - rotation @ mc)


def plate_window(corners_px: FloatArray, size_m: float, border_m: float) -> FloatArray:
    """The plate's corners (4, 2) from the square's, its border ``border_m`` out on every side
    less ``_INSET_PX`` pixels (scaled about the centre: exact enough for a small plate)."""
    centre = corners_px.mean(axis=0)
    side_px = float(np.mean(np.linalg.norm(np.roll(corners_px, 1, axis=0) - corners_px, axis=1)))
    scale = (size_m + 2.0 * border_m) / size_m - 2.0 * _INSET_PX / max(side_px, 1.0)
    out: FloatArray = centre + max(scale, 0.1) * (corners_px - centre)
    return out


def _depth_points(
    depth_m: npt.NDArray[np.float32], window_px: FloatArray, k: Intrinsics
) -> FloatArray:
    """The optical-frame points (n, 3) of the valid depth pixels inside the quadrilateral
    ``window_px`` (4, 2)."""
    inset = window_px
    u0, v0 = np.floor(inset.min(axis=0)).astype(int)
    u1, v1 = np.ceil(inset.max(axis=0)).astype(int) + 1
    u0, v0 = max(u0, 0), max(v0, 0)
    u1, v1 = min(u1, k.width_px), min(v1, k.height_px)
    if u0 >= u1 or v0 >= v1:
        return np.zeros((0, 3))
    mask = np.zeros((v1 - v0, u1 - u0), dtype=np.uint8)
    polygon = np.round((inset - (u0, v0)) * 16).astype(np.int32)
    cv2.fillConvexPoly(mask, polygon, 1, lineType=cv2.LINE_8, shift=4)
    z = depth_m[v0:v1, u0:u1].astype(np.float64)
    rows, cols = np.nonzero((mask > 0) & (z > 0.0) & np.isfinite(z))
    zs = z[rows, cols]
    xs = (cols + u0 - k.cx_px) / k.fx_px * zs
    ys = (rows + v0 - k.cy_px) / k.fy_px * zs
    return np.column_stack([xs, ys, zs])


def on_plane(points: FloatArray, pose: RigidTransform) -> npt.NDArray[np.bool_]:
    """Which depth points (n, 3) lie on the plate's plane as the corners posed it: within 3
    robust sigmas (the median absolute deviation) of the median distance from it, and at least
    ``_PLANE_TOL_M``. Something in front of the plate (a leaf) is left out."""
    normal = pose.rotation[:, 2]
    r = (points - pose.translation) @ normal
    median = float(np.median(r))
    sigma = 1.4826 * float(np.median(np.abs(r - median)))
    out: npt.NDArray[np.bool_] = np.abs(r - median) <= max(3.0 * sigma, _PLANE_TOL_M)
    return out


def hidden_quarter(
    points: FloatArray, on_plate: npt.NDArray[np.bool_], pose: RigidTransform
) -> float | None:
    """The share of a quarter of the plate (about the marker's x and y axes) whose depth is
    off its plane, if one has more than ``_HIDDEN_MAX``; None if every quarter is clear. A
    corner is found and refined in its quarter: hidden, its pixels cannot be trusted."""
    local = pose.inverse().apply(points)
    worst = 0.0
    for sx in (False, True):
        for sy in (False, True):
            quarter = ((local[:, 0] > 0.0) == sx) & ((local[:, 1] > 0.0) == sy)
            n = int(np.count_nonzero(quarter))
            if n == 0:
                return 1.0
            worst = max(worst, 1.0 - np.count_nonzero(on_plate & quarter) / n)
    return worst if worst > _HIDDEN_MAX else None


def pose_from_depth(
    corners_px: FloatArray, points: FloatArray, size_m: float, k: Intrinsics
) -> RigidTransform | None:
    """The marker pose from its corner pixels and depth points inside it (module docstring,
    step 3); None if the plane cannot be fitted or a corner's ray misses it."""
    plane = fit_plane(points)
    if plane is None:
        return None
    centroid, normal = plane
    rays = _rays(corners_px, k)
    along = rays @ normal
    if np.any(np.abs(along) < 1e-9):
        return None
    t = float(centroid @ normal) / along
    if np.any(t <= 0.0):
        return None
    return kabsch(model_corners(size_m), rays * t[:, None])


def find_marker(
    rgb: npt.NDArray[np.uint8],
    depth_m: npt.NDArray[np.float32] | None,
    intrinsics: Intrinsics,
    marker: MarkerConfig,
    extrinsics: ExtrinsicsConfig,
) -> MarkerResult:
    """The marker and the tube mouth in this frame (module docstring); ``depth_m`` None: from
    the corners alone. Raises ValueError for arrays that do not match the intrinsics."""
    _check_frame(rgb, depth_m, intrinsics)
    if not marker.fitted:
        return MarkerNotSeen("no marker is fitted (marker.fitted is false)")
    corners = detect_corners(rgb, marker)
    if isinstance(corners, MarkerNotSeen):
        return corners
    model = model_corners(marker.size_m)
    k = _camera_matrix(intrinsics)
    ok, rvec, tvec = cv2.solvePnP(model, corners, k, np.zeros(5), flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok:
        return MarkerNotSeen("marker found, but its pose could not be solved")
    rotation, _ = cv2.Rodrigues(rvec)
    pose = RigidTransform(
        np.asarray(rotation, dtype=np.float64), np.asarray(tvec, dtype=np.float64).reshape(3)
    )
    used = 0
    if depth_m is not None:
        window = plate_window(corners, marker.size_m, marker.border_m)
        points = _depth_points(depth_m, window, intrinsics)
        if len(points) >= MIN_DEPTH_POINTS:
            on_plate = on_plane(points, pose)
            hidden = hidden_quarter(points, on_plate, pose)
            if hidden is not None:
                return MarkerNotSeen(
                    f"marker partly hidden: {hidden:.0%} of a quarter of its plate is off its "
                    "plane (a leaf or an apple in front of it)"
                )
            refined = pose_from_depth(corners, points[on_plate], marker.size_m, intrinsics)
            if refined is not None:
                pose, used = refined, int(np.count_nonzero(on_plate))
    posed = pose.apply(model)
    reprojected = np.column_stack(
        [
            intrinsics.fx_px * posed[:, 0] / posed[:, 2] + intrinsics.cx_px,
            intrinsics.fy_px * posed[:, 1] / posed[:, 2] + intrinsics.cy_px,
        ]
    )
    rms = float(np.sqrt(np.mean(np.sum((reprojected - corners) ** 2, axis=1))))
    if rms > MAX_REPROJECTION_PX:
        return MarkerNotSeen(
            f"marker corners do not fit its square ({rms:.1f} px RMS, limit "
            f"{MAX_REPROJECTION_PX:.1f}): one is hidden or misread"
        )
    mouth_cam = pose.apply(mouth_in_marker(marker))
    mouth_base = camera_to_base(extrinsics).apply(mouth_cam)
    return MarkerSeen(
        corners_px=corners,
        marker_to_camera=pose,
        mouth_camera_m=_xyz(mouth_cam),
        mouth_base_m=_xyz(mouth_base),
        depth_points=used,
        reprojection_px=rms,
    )


def _xyz(p: FloatArray) -> XYZ:
    return (float(p[0]), float(p[1]), float(p[2]))


__all__ = [
    "MarkerNotSeen",
    "MarkerResult",
    "MarkerSeen",
    "find_marker",
    "fit_plane",
    "kabsch",
    "model_corners",
    "mouth_in_marker",
    "pose_from_depth",
]
