"""Forward and inverse kinematics of the prismatic-pan-tilt arm (paper eq. 1 and 2).

Base frame: x forward along the carriage, y to the left, z up; metres and radians. The tube
mouth is at distance d3 from the pan-tilt centre, which rides the carriage at offset (D, d2, d1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from harvestd.config.arm import ArmConfig, RevoluteJointConfig
from harvestd.errors import UnreachableError


@dataclass(frozen=True, slots=True)
class Joints:
    """Joint values: pan phi and tilt theta in radians, prismatic D in metres."""

    pan_rad: float
    tilt_rad: float
    prismatic_m: float


@dataclass(frozen=True, slots=True)
class Point:
    """A point in the base frame, metres."""

    x_m: float
    y_m: float
    z_m: float


XYZRow = tuple[float, float, float]  # one row of a 3x3 rotation


@dataclass(frozen=True, slots=True)
class Links:
    """Link lengths of eq. 1, metres."""

    d1_m: float
    d2_m: float
    d3_m: float


@dataclass(frozen=True, slots=True)
class JointLimits:
    """Position, velocity and acceleration bounds of one joint (radians or metres)."""

    lower: float
    upper: float
    max_velocity: float
    max_acceleration: float


@dataclass(frozen=True, slots=True)
class ArmModel:
    """Links and joint limits: everything the math needs about the arm."""

    links: Links
    pan: JointLimits
    tilt: JointLimits
    prismatic_lower_m: float
    prismatic_upper_m: float
    home: Joints  # where the arm waits between picks; pan/tilt counts are zero there

    @classmethod
    def from_config(cls, arm: ArmConfig) -> ArmModel:
        """The model of ``arm``; built once per configuration (both are frozen), since the
        control code asks for it on every move and every counter reading."""
        return _model_of(arm)

    @classmethod
    def build(cls, arm: ArmConfig) -> ArmModel:
        """The model of ``arm``, built afresh (``from_config`` keeps them)."""

        def revolute(j: RevoluteJointConfig) -> JointLimits:
            return JointLimits(
                j.min_rad, j.max_rad, j.max_velocity_rad_s, j.max_acceleration_rad_s2
            )

        return cls(
            links=Links(arm.d1_m, arm.d2_m, arm.d3_m),
            pan=revolute(arm.pan),
            tilt=revolute(arm.tilt),
            prismatic_lower_m=arm.prismatic.min_m,
            prismatic_upper_m=arm.prismatic.max_m,
            home=Joints(
                math.radians(arm.home.pan_deg),
                math.radians(arm.home.tilt_deg),
                arm.home.prismatic_m,
            ),
        )


_MODELS: dict[int, tuple[ArmConfig, ArmModel]] = {}  # by the config's identity (hashing it costs)


def _model_of(arm: ArmConfig) -> ArmModel:
    kept = _MODELS.get(id(arm))
    if kept is None or kept[0] is not arm:
        if len(_MODELS) >= 64:
            _MODELS.clear()
        kept = _MODELS[id(arm)] = (arm, ArmModel.build(arm))
    return kept[1]


def forward(links: Links, q: Joints) -> Point:
    """Tube-mouth position for joints ``q`` (eq. 1)."""
    c_pan = math.cos(q.pan_rad)
    return Point(
        x_m=links.d3_m * math.cos(q.tilt_rad) * c_pan + q.prismatic_m,
        y_m=links.d3_m * math.sin(q.pan_rad) + links.d2_m,
        z_m=-links.d3_m * math.sin(q.tilt_rad) * c_pan + links.d1_m,
    )


def tube_axis(q: Joints) -> tuple[float, float, float]:
    """Unit vector along the tube, out of the mouth, base frame (d/d3 of eq. 1)."""
    c_pan = math.cos(q.pan_rad)
    return (math.cos(q.tilt_rad) * c_pan, math.sin(q.pan_rad), -math.sin(q.tilt_rad) * c_pan)


def tube_rotation(q: Joints) -> tuple[XYZRow, XYZRow, XYZRow]:
    """The tube frame's axes in the base frame, as the rows of the rotation ``Ry(tilt) @
    Rz(pan)`` (tilt about the centre's y, then pan about the tilted z; docs/simulation.md
    "Geometry"). Its columns are the tube frame's x (the tube's axis, ``tube_axis``), y and z;
    at zero pan and tilt they are the base frame's. The frame's origin is the mouth
    (``forward``)."""
    cp, sp = math.cos(q.pan_rad), math.sin(q.pan_rad)
    ct, st = math.cos(q.tilt_rad), math.sin(q.tilt_rad)
    return ((ct * cp, -ct * sp, st), (sp, cp, 0.0), (-st * cp, st * sp, ct))


def forward_yz(links: Links, pan_rad: float, tilt_rad: float) -> tuple[float, float]:
    """The (y, z) of the tube mouth, which only pan and tilt move."""
    return (
        links.d3_m * math.sin(pan_rad) + links.d2_m,
        -links.d3_m * math.sin(tilt_rad) * math.cos(pan_rad) + links.d1_m,
    )


def inverse_yz(links: Links, y_m: float, z_m: float) -> tuple[float, float]:
    """Pan and tilt that put the tube mouth at (y, z) (eq. 2, first two rows).

    Raises ``UnreachableError`` when no pan or tilt angle reaches that (y, z).
    """
    s_pan = (y_m - links.d2_m) / links.d3_m
    if not -1.0 < s_pan < 1.0:
        raise UnreachableError(
            "pan", None, f"|y - d2| < d3 = {links.d3_m:.4f} m", f"y = {y_m:.4f} m"
        )
    pan = math.asin(s_pan)
    s_tilt = (links.d1_m - z_m) / (links.d3_m * math.cos(pan))
    if not -1.0 <= s_tilt <= 1.0:
        raise UnreachableError(
            "tilt",
            None,
            f"|d1 - z| <= d3 cos(pan) = {links.d3_m * math.cos(pan):.4f} m",
            f"z = {z_m:.4f} m",
        )
    return pan, math.asin(s_tilt)


def inverse(links: Links, p: Point) -> Joints:
    """Joints that put the tube mouth at ``p`` (eq. 2), ignoring joint limits."""
    pan, tilt = inverse_yz(links, p.y_m, p.z_m)
    return Joints(pan, tilt, p.x_m - links.d3_m * math.cos(tilt) * math.cos(pan))


def jacobian_yz(
    links: Links, pan_rad: float, tilt_rad: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    """d(y, z)/d(pan, tilt) as rows ((dy/dpan, dy/dtilt), (dz/dpan, dz/dtilt)) (eq. 6)."""
    d3 = links.d3_m
    return (
        (d3 * math.cos(pan_rad), 0.0),
        (d3 * math.sin(tilt_rad) * math.sin(pan_rad), -d3 * math.cos(tilt_rad) * math.cos(pan_rad)),
    )


# Round-off of eq. 2 at a limit must not refuse a target exactly on it (rad or m).
_LIMIT_SLACK = 1e-9


def check_limits(model: ArmModel, q: Joints) -> Joints:
    """Return ``q`` if every joint is within its limits; else raise naming the first offender."""
    for name, value, lower, upper in (
        ("pan", q.pan_rad, model.pan.lower, model.pan.upper),
        ("tilt", q.tilt_rad, model.tilt.lower, model.tilt.upper),
    ):
        if not lower - _LIMIT_SLACK <= value <= upper + _LIMIT_SLACK:
            raise UnreachableError(
                name,
                math.degrees(value),
                f"[{math.degrees(lower):.2f}, {math.degrees(upper):.2f}] deg",
                unit="deg",
            )
    lower_m, upper_m = model.prismatic_lower_m, model.prismatic_upper_m
    if not lower_m - _LIMIT_SLACK <= q.prismatic_m <= upper_m + _LIMIT_SLACK:
        raise UnreachableError(
            "prismatic",
            q.prismatic_m,
            f"[{model.prismatic_lower_m:.3f}, {model.prismatic_upper_m:.3f}] m",
            unit="m",
        )
    return q


def solve(model: ArmModel, p: Point) -> Joints:
    """Joints for ``p`` within every limit; raises ``UnreachableError`` otherwise."""
    return check_limits(model, inverse(model.links, p))
