"""Which apples the arm stands in front of, from its known pose: the arm's silhouette as the
camera sees it, for frames taken while the arm is out in the tree.

The arm is modelled as what it is made of, each grown by ``margin_m``: the tube, a capsule from
the pan/tilt pivot to the mouth (radius ``tube_radius_m``); an apple held at the mouth (a
sphere of ``apple_radius_m`` just beyond it, along the tube); and the marker plate, when one is
fitted (a sphere about its centre that holds the whole plate). An apple is behind the arm when
the line of sight from the camera to any point of it passes through one of those: the segment
from the camera to its centre comes within the part's radius plus the apple's. A sighting
behind the arm is not to be trusted (a part of the arm, the held apple, or a fruit seen only
in part), and a target behind it cannot be checked in that frame.

Base frame, metres. Pure: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import Joints, Links, forward, tube_axis, tube_rotation

XYZ = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Capsule:
    """A segment ``a``-``b`` grown by ``radius_m``; a sphere when ``a == b``."""

    a: XYZ
    b: XYZ
    radius_m: float


@dataclass(frozen=True, slots=True)
class ArmSilhouette:
    """The arm's parts at one pose, each a ``Capsule`` (base frame), and the camera's origin."""

    camera_m: XYZ
    parts: tuple[Capsule, ...]

    def hides(self, centre_m: XYZ, radius_m: float) -> bool:
        """Whether the arm stands between the camera and any of a sphere of ``radius_m`` about
        ``centre_m``, or overlaps it."""
        return any(
            segment_distance(self.camera_m, centre_m, part.a, part.b) < part.radius_m + radius_m
            for part in self.parts
        )


def arm_silhouette(config: HarvestdConfig, links: Links, q: Joints) -> ArmSilhouette:
    """The arm at joints ``q`` as ``pick.lookout`` models it, seen from the camera's optical
    centre (``camera.extrinsics``)."""
    rules = config.pick.lookout
    mount = config.camera.extrinsics
    camera_m = (mount.x_m, mount.y_m, mount.z_m)
    margin = rules.margin_m
    mouth = forward(links, q)
    tip = (mouth.x_m, mouth.y_m, mouth.z_m)
    axis = tube_axis(q)
    pivot = _along(tip, axis, -links.d3_m)
    held = _along(tip, axis, rules.apple_radius_m)
    parts = [
        Capsule(pivot, tip, rules.tube_radius_m + margin),
        Capsule(held, held, rules.apple_radius_m + margin),
    ]
    marker = config.marker
    if marker.fitted:
        rows = tube_rotation(q)
        offset = (marker.x_m, marker.y_m, marker.z_m)
        centre = tuple(t + sum(r * o for r, o in zip(row, offset, strict=True))
                       for t, row in zip(tip, rows, strict=True))  # fmt: skip
        half_diagonal = (marker.size_m / 2.0 + marker.border_m) * math.sqrt(2.0)
        plate = (centre[0], centre[1], centre[2])
        parts.append(Capsule(plate, plate, half_diagonal + margin))
    return ArmSilhouette(camera_m, tuple(parts))


def _along(p: XYZ, direction: XYZ, length_m: float) -> XYZ:
    return (
        p[0] + length_m * direction[0],
        p[1] + length_m * direction[1],
        p[2] + length_m * direction[2],
    )


def segment_distance(p0: XYZ, p1: XYZ, q0: XYZ, q1: XYZ) -> float:
    """The least distance between the segments ``p0``-``p1`` and ``q0``-``q1`` (metres; either
    may be a point)."""
    d1 = _sub(p1, p0)
    d2 = _sub(q1, q0)
    r = _sub(p0, q0)
    a, e, f = _dot(d1, d1), _dot(d2, d2), _dot(d2, r)
    eps = 1e-18
    if a <= eps and e <= eps:
        return math.dist(p0, q0)
    if a <= eps:
        s, t = 0.0, _clamp(f / e)
    else:
        c = _dot(d1, r)
        if e <= eps:
            s, t = _clamp(-c / a), 0.0
        else:
            b = _dot(d1, d2)
            denom = a * e - b * b
            s = _clamp((b * f - c * e) / denom) if denom > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = _clamp(-c / a), 0.0
            elif t > 1.0:
                s, t = _clamp((b - c) / a), 1.0
    on_p = _along(p0, d1, s)
    on_q = _along(q0, d2, t)
    return math.dist(on_p, on_q)


def _sub(a: XYZ, b: XYZ) -> XYZ:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _dot(a: XYZ, b: XYZ) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _clamp(x: float) -> float:
    return min(max(x, 0.0), 1.0)


__all__ = ["ArmSilhouette", "Capsule", "arm_silhouette", "segment_distance"]
