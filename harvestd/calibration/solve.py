"""The camera's extrinsics (and the marker's offset on the tube) from the marker's corners seen
at several arm poses: a robust least-squares fit of the corners' reprojection. Pure.

Unknowns: the camera body's x, y, z (metres) and roll, pitch, yaw (radians; the convention of
``config/camera.py``), and, with ``solve_marker``, the plate centre's x, y, z in the tube frame
(metres, ``config/marker.py``). Data: per pose, the joint readings and the 4 corner pixels (u
column, v row; OpenCV's order: top-left, top-right, bottom-right, bottom-left as printed). The
fit starts from the configured values and minimises the corners' pixel residuals through the
pinhole intrinsics, under a soft L1 loss (a few bad corners do not drag it).

A solution is refused (``CalibrationRefused``, which carries it) when too few poses saw the
marker, a pose is an outlier, the RMS is too high, or the poses leave the extrinsics loose (a
covariance-based 1-sigma uncertainty above the limit, or a singular fit): ``CalibrationConfig``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from harvestd.calibration.model import corners_in_base
from harvestd.config.calibration import CalibrationConfig
from harvestd.config.camera import ExtrinsicsConfig
from harvestd.config.marker import MarkerConfig
from harvestd.control.kinematics import Joints, Links
from harvestd.drivers.interfaces import Intrinsics
from harvestd.errors import HarvestdError
from harvestd.perception.geometry import optical_rotation, project

FloatArray = npt.NDArray[np.float64]
XYZ = tuple[float, float, float]

_SINGULAR_CONDITION = 1e12  # of J^T J, scaled: beyond it the poses do not fix every unknown


class CalibrationRefused(HarvestdError):
    """A calibration that must not be used: ``reason`` says why; ``solution`` is what the fit
    found (None when it could not run)."""

    def __init__(self, reason: str, solution: Solution | None = None) -> None:
        self.reason = reason
        self.solution = solution
        super().__init__(reason)


@dataclass(frozen=True, slots=True)
class Observation:
    """One pose: the joint readings (the robot's, not the truth) and the marker's 4 corners
    (4, 2) in pixels, (u, v), in OpenCV's order."""

    joints: Joints
    corners_px: FloatArray

    def __post_init__(self) -> None:
        corners = np.asarray(self.corners_px, dtype=np.float64)
        if corners.shape != (4, 2):
            raise ValueError(f"corners_px must be 4 (u, v) pairs, got shape {corners.shape}")
        if not np.isfinite(corners).all():
            raise ValueError("corners_px holds a non-finite pixel")
        q = self.joints
        if not all(math.isfinite(v) for v in (q.pan_rad, q.tilt_rad, q.prismatic_m)):
            raise ValueError(f"joints hold a non-finite value: {q}")
        object.__setattr__(self, "corners_px", corners)


@dataclass(frozen=True, slots=True)
class Solution:
    """What the fit found. Extrinsics in the config's convention; the marker centre in the tube
    frame (m). Residuals: corner reprojection RMS in pixels, and the same in mm at the marker
    (pixel residual times depth over focal length); per pose likewise, in the order of the
    observations. ``sigma_*``: 1-sigma uncertainties from the fit's covariance."""

    extrinsics: ExtrinsicsConfig
    marker_m: XYZ
    marker_solved: bool
    poses: int
    rms_px: float
    rms_mm: float
    pose_rms_px: tuple[float, ...]
    pose_rms_mm: tuple[float, ...]
    sigma_position_mm: XYZ
    sigma_angles_deg: XYZ
    sigma_marker_mm: XYZ
    start_rms_px: float  # the configured values' RMS, before the fit
    iterations: int = field(default=0)

    @property
    def worst_pose(self) -> int:
        """The 0-based index of the pose with the largest RMS."""
        return int(np.argmax(self.pose_rms_px))


def _unpack(
    x: FloatArray, start_marker: FloatArray, solve_marker: bool
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(camera rotation (3, 3), camera position (3,), marker centre (3,)) of the unknowns."""
    rotation = optical_rotation(float(x[3]), float(x[4]), float(x[5]))
    marker = x[6:9] if solve_marker else start_marker
    return rotation, x[:3], marker


def _residuals_px(
    x: FloatArray,
    links: Links,
    observations: Sequence[Observation],
    intrinsics: Intrinsics,
    size_m: float,
    start_marker: FloatArray,
    solve_marker: bool,
) -> tuple[FloatArray, FloatArray]:
    """Predicted minus observed pixels (n, 4, 2), and the corners' depths (n, 4) in metres."""
    rotation, position, marker = _unpack(x, start_marker, solve_marker)
    points = np.stack([corners_in_base(links, o.joints, marker, size_m) for o in observations])
    optical = (points - position) @ rotation  # R^T (p - t), row by row
    observed = np.stack([o.corners_px for o in observations])
    predicted = project(optical, intrinsics)
    return predicted - observed, optical[..., 2]


def _start(extrinsics: ExtrinsicsConfig, marker: MarkerConfig, solve_marker: bool) -> FloatArray:
    camera = [
        extrinsics.x_m,
        extrinsics.y_m,
        extrinsics.z_m,
        math.radians(extrinsics.roll_deg),
        math.radians(extrinsics.pitch_deg),
        math.radians(extrinsics.yaw_deg),
    ]
    tail = [marker.x_m, marker.y_m, marker.z_m] if solve_marker else []
    return np.array(camera + tail, dtype=np.float64)


def _rms(values: FloatArray) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if values.size else 0.0


def solve(
    links: Links,
    intrinsics: Intrinsics,
    extrinsics: ExtrinsicsConfig,
    marker: MarkerConfig,
    observations: Sequence[Observation],
    limits: CalibrationConfig,
) -> Solution:
    """Fit the extrinsics (and, with ``limits.solve_marker``, the marker's centre) to the
    observations, starting from ``extrinsics`` and ``marker``; return the solution if it meets
    ``limits``, else raise ``CalibrationRefused`` naming the first limit it breaks."""
    if len(observations) < limits.min_poses_seen:
        raise CalibrationRefused(
            f"the marker was seen at {len(observations)} poses, fewer than "
            f"calibration.min_poses_seen ({limits.min_poses_seen})"
        )
    solve_marker = limits.solve_marker
    start_marker = np.array([marker.x_m, marker.y_m, marker.z_m], dtype=np.float64)
    x0 = _start(extrinsics, marker, solve_marker)
    args = (links, observations, intrinsics, marker.size_m, start_marker, solve_marker)

    def fun(x: FloatArray) -> FloatArray:
        return _residuals_px(x, *args)[0].ravel()

    start_rms = _rms(fun(x0))
    fit = least_squares(
        fun, x0, loss="soft_l1", f_scale=limits.loss_scale_px, x_scale="jac", method="trf"
    )
    x: FloatArray = fit.x
    residuals, depth = _residuals_px(x, *args)
    per_corner_px = np.linalg.norm(residuals, axis=-1)  # (n, 4)
    per_corner_mm = per_corner_px * depth / math.sqrt(intrinsics.fx_px * intrinsics.fy_px) * 1e3
    covariance = _covariance(np.asarray(fit.jac, dtype=np.float64), residuals.ravel())
    sigma = np.sqrt(np.clip(np.diag(covariance), 0.0, None)) if covariance is not None else None
    inf3 = (math.inf, math.inf, math.inf)

    def triple(values: FloatArray, scale: float) -> XYZ:
        return (float(values[0] * scale), float(values[1] * scale), float(values[2] * scale))

    solution = Solution(
        extrinsics=_extrinsics(x),
        marker_m=triple(x[6:9] if solve_marker else start_marker, 1.0),
        marker_solved=solve_marker,
        poses=len(observations),
        rms_px=_rms(per_corner_px),
        rms_mm=_rms(per_corner_mm),
        pose_rms_px=tuple(_rms(row) for row in per_corner_px),
        pose_rms_mm=tuple(_rms(row) for row in per_corner_mm),
        sigma_position_mm=triple(sigma[:3], 1e3) if sigma is not None else inf3,
        sigma_angles_deg=triple(sigma[3:6], math.degrees(1.0)) if sigma is not None else inf3,
        sigma_marker_mm=(
            triple(sigma[6:9], 1e3) if sigma is not None and solve_marker else (0.0, 0.0, 0.0)
        ),
        start_rms_px=start_rms,
        iterations=int(fit.nfev),
    )
    _check(solution, limits)
    return solution


def _covariance(jac: FloatArray, residuals: FloatArray) -> FloatArray | None:
    """s^2 (J^T J)^-1, s^2 the residual variance per degree of freedom; None if singular."""
    m, n = jac.shape
    if m <= n:
        return None
    jtj = jac.T @ jac
    scale = np.sqrt(np.diag(jtj))
    if not np.all(scale > 0.0):
        return None
    normalised = jtj / np.outer(scale, scale)
    if np.linalg.cond(normalised) > _SINGULAR_CONDITION:
        return None
    variance = float(residuals @ residuals) / (m - n)
    out: FloatArray = variance * np.linalg.inv(normalised) / np.outer(scale, scale)
    return out


def _extrinsics(x: FloatArray) -> ExtrinsicsConfig:
    """The unknowns' camera part in the config's convention (angles wrapped to +-180 deg)."""

    def wrapped(rad: float) -> float:
        return (math.degrees(rad) + 180.0) % 360.0 - 180.0

    return ExtrinsicsConfig(
        x_m=float(x[0]),
        y_m=float(x[1]),
        z_m=float(x[2]),
        roll_deg=wrapped(float(x[3])),
        pitch_deg=wrapped(float(x[4])),
        yaw_deg=wrapped(float(x[5])),
    )


def _check(solution: Solution, limits: CalibrationConfig) -> None:
    """Raise ``CalibrationRefused`` for the first limit ``solution`` breaks."""
    if math.isinf(solution.sigma_position_mm[0]):
        raise CalibrationRefused(
            "the poses do not fix every unknown (the fit is singular): spread them over the "
            "workspace (more poses, wider calibration margins or carriage range)",
            solution,
        )
    worst = solution.worst_pose
    if solution.pose_rms_px[worst] > limits.max_pose_rms_px:
        raise CalibrationRefused(
            f"pose {worst + 1} is an outlier: its corner RMS is "
            f"{solution.pose_rms_px[worst]:.2f} px > calibration.max_pose_rms_px "
            f"({limits.max_pose_rms_px:g}); check the marker is found right there, or drop it",
            solution,
        )
    if solution.rms_px > limits.max_rms_px:
        raise CalibrationRefused(
            f"the corner RMS is {solution.rms_px:.2f} px > calibration.max_rms_px "
            f"({limits.max_rms_px:g})",
            solution,
        )
    position, angles = max(solution.sigma_position_mm), max(solution.sigma_angles_deg)
    if position > limits.max_sigma_mm or angles > limits.max_sigma_deg:
        raise CalibrationRefused(
            f"the poses leave the camera loose: 1-sigma {position:.2f} mm, {angles:.3f} deg "
            f"(limits calibration.max_sigma_mm {limits.max_sigma_mm:g}, max_sigma_deg "
            f"{limits.max_sigma_deg:g}): spread the poses or add more",
            solution,
        )
