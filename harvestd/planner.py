"""From sighted apples to a pick queue: tube-mouth targets in the base frame, the unreachable
dropped with a reason, duplicates merged, the rest ordered to shorten the harvest."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import ArmModel, Joints, Point, inverse, solve, tube_axis
from harvestd.control.trajectory import QUINTIC_PEAK_ACCELERATION, QUINTIC_PEAK_VELOCITY
from harvestd.errors import UnreachableError

XYZ = tuple[float, float, float]

# Fixed-point iterations for the stand-off along the tube axis (converges in 2-3).
_STANDOFF_ITERATIONS = 4


@dataclass(frozen=True, slots=True)
class Sighting:
    """One localised apple: its centre in the camera and base frames (metres), its score, and
    the detector's box in the image (x0, y0, x1, y1 pixels, ends exclusive) when known."""

    centre_camera_m: XYZ
    centre_base_m: XYZ
    score: float
    radius_m: float = 0.04
    box_px: tuple[int, int, int, int] | None = None


@dataclass(frozen=True, slots=True)
class Target:
    """Where the tube mouth goes for one apple (base frame) and the joints that put it there."""

    sighting: Sighting
    point: Point
    joints: Joints


@dataclass(frozen=True, slots=True)
class Rejected:
    sighting: Sighting
    reason: str


# The order a queue is picked in: ``detection`` (as detected: ``planner.order: detection``, or
# no order is shorter), ``tour`` (the shortest joint-space tour found from the arm's pose),
# ``replanned`` (the rest of a queue re-ordered so from the arm's pose after a failed pick).
PickOrder = Literal["detection", "tour", "replanned"]


@dataclass(frozen=True, slots=True)
class Plan:
    queue: list[Target]
    rejected: list[Rejected]
    order: PickOrder = "detection"


@dataclass(frozen=True, slots=True)
class Mouth:
    """Where the tube mouth goes (base frame) and the joints, within their limits, that put it
    there."""

    point: Point
    joints: Joints


def _short_of(centre: XYZ, back_m: float, joints: Joints) -> Point:
    """The point ``back_m`` short of ``centre`` along the tube axis at ``joints``."""
    axis = tube_axis(joints)
    return Point(*(c - back_m * a for c, a in zip(centre, axis, strict=True)))


def mouth_target(model: ArmModel, centre: XYZ, radius_m: float, standoff_m: float) -> Mouth | str:
    """The tube-mouth point ``radius + standoff`` short of ``centre`` along the tube axis at that
    pose, with its joints; or the reason that point needs a joint beyond its limits.

    The iteration runs on the unchecked inverse kinematics: only the mouth's own joints are held
    to the limits, not those of the centre or of an intermediate guess (which lie further out).
    """
    back = radius_m + standoff_m
    try:
        joints = inverse(model.links, Point(*centre))
        for _ in range(_STANDOFF_ITERATIONS - 1):
            joints = inverse(model.links, _short_of(centre, back, joints))
        point = _short_of(centre, back, joints)
        return Mouth(point, solve(model, point))
    except UnreachableError as exc:
        return str(exc)


def merge_duplicates(sightings: list[Sighting], distance_m: float) -> list[Sighting]:
    """Sightings whose centres are closer than ``distance_m`` are one apple: keep the best."""
    kept: list[Sighting] = []
    for s in sorted(sightings, key=lambda s: -s.score):
        if all(math.dist(s.centre_base_m, k.centre_base_m) >= distance_m for k in kept):
            kept.append(s)
    return kept


def move_time_s(model: ArmModel, a: Joints, b: Joints, carriage_speed_m_s: float) -> float:
    """Estimated time from ``a`` to ``b``: the slowest joint, each on a quintic at its velocity
    and acceleration limits (peak 1.875 D/T and 5.774 D/T^2), the carriage at its mean speed."""
    times = [abs(a.prismatic_m - b.prismatic_m) / carriage_speed_m_s]
    for limits, d in ((model.pan, b.pan_rad - a.pan_rad), (model.tilt, b.tilt_rad - a.tilt_rad)):
        d = abs(d)
        times.append(
            max(
                QUINTIC_PEAK_VELOCITY * d / limits.max_velocity,
                math.sqrt(QUINTIC_PEAK_ACCELERATION * d / limits.max_acceleration),
            )
        )
    return max(times)


def clear_pose(q: Joints, clear_m: float, min_m: float) -> Joints:
    """Where the arm pulls back to after a detach at ``q`` with through-tube release: pan and
    tilt kept, the carriage ``clear_m`` toward the base (metres), not below ``min_m``."""
    return Joints(q.pan_rad, q.tilt_rad, max(min_m, q.prismatic_m - clear_m))


def order_queue(
    model: ArmModel,
    targets: list[Target],
    start: Joints,
    release_after: Callable[[Joints], Joints],
    carriage_speed_m_s: float,
) -> list[Target]:
    """Order targets to shorten the harvest: nearest-next by estimated move time, then 2-opt.

    After each pick the arm goes to ``release_after(target joints)``; the next approach starts
    there. With a fixed release pose every order costs the same and the detection order is kept.
    """
    n = len(targets)
    if n < 2:
        return list(targets)
    poses = [t.joints for t in targets]
    first = [move_time_s(model, start, p, carriage_speed_m_s) for p in poses]
    after = [release_after(p) for p in poses]
    step = [[move_time_s(model, after[i], p, carriage_speed_m_s) for p in poses] for i in range(n)]

    def tour(seq: list[int]) -> float:
        return first[seq[0]] + sum(step[i][j] for i, j in itertools.pairwise(seq))

    order = [min(range(n), key=lambda j: first[j])]
    while len(order) < n:
        here = order[-1]
        order.append(min((j for j in range(n) if j not in order), key=lambda j: step[here][j]))
    improved = True
    while improved:
        improved = False
        for i in range(n - 1):
            for j in range(i + 1, n):
                candidate = order[:i] + order[i : j + 1][::-1] + order[j + 1 :]
                if tour(candidate) < tour(order) - 1e-9:
                    order, improved = candidate, True
    if tour(order) >= tour(list(range(n))) - 1e-9:
        return list(targets)  # nothing to gain: keep the detection order
    return [targets[i] for i in order]


def target_for(config: HarvestdConfig, model: ArmModel, sighting: Sighting) -> Target | Rejected:
    """The target for one sighting (``planner.standoff_m`` short of it), or why there is
    none."""
    found = mouth_target(
        model, sighting.centre_base_m, sighting.radius_m, config.planner.standoff_m
    )
    if isinstance(found, str):
        return Rejected(sighting, found)
    return Target(sighting, found.point, found.joints)


def plan(
    config: HarvestdConfig,
    sightings: list[Sighting],
    start: Joints,
    release_after: Callable[[Joints], Joints],
) -> Plan:
    """Targets for ``sightings``, unreachable ones rejected with the reason, in pick order."""
    model = ArmModel.from_config(config.arm)
    rules = config.planner
    queue: list[Target] = []
    rejected: list[Rejected] = []
    for s in merge_duplicates(sightings, rules.merge_distance_m):
        found = target_for(config, model, s)
        if isinstance(found, Rejected):
            rejected.append(found)
        else:
            queue.append(found)
    if rules.order == "detection":
        return Plan(queue, rejected)
    ordered = order_queue(model, queue, start, release_after, rules.carriage_speed_m_s)
    return Plan(ordered, rejected, "detection" if ordered == queue else "tour")


def replan(
    config: HarvestdConfig,
    queue: list[Target],
    start: Joints,
    release_after: Callable[[Joints], Joints],
) -> Plan:
    """The rest of a queue after a failed pick, re-ordered for the shortest tour from
    ``start`` (where the arm is); as it was with ``planner.order: detection``."""
    rules = config.planner
    if rules.order == "detection":
        return Plan(list(queue), [])
    model = ArmModel.from_config(config.arm)
    ordered = order_queue(model, queue, start, release_after, rules.carriage_speed_m_s)
    return Plan(ordered, [], "replanned")
