"""The tube mouth measured by the end-effector's marker, beside where the counters put it.

``measure_tube`` takes ``pick.marker_check.frames`` frames with the arm where it is, finds the
marker in each (``perception.marker``) and averages the mouth it gives; beside it, the mouth by
forward kinematics of the counted pan and tilt and the carriage's reading (``control.
kinematics.forward``), read at each frame and averaged too, and, on the simulated robot, the
plant's true mouth. Base frame, metres. It moves nothing: ``PickSession.measure`` calls it at rest,
the pick cycle after an approach (``pick.measure``).

The home check is differential: when home is declared, ``take_home_reference`` keeps the
marker's mouth in the camera's optical frame (``frames`` frames averaged) and the tube's axis
there; ``judge_home`` compares a later finding, the arm counted at home, against it. The same
camera sees the same pose, so the camera's extrinsics error cancels: what is left is the
finder's repeatability and how far the true home is from the counted one (steps lost). The
carriage, read absolutely, may be elsewhere (``pick.release_carriage: stay``): the reference is
moved along the tube's axis by the carriage's difference.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass
from typing import Any

from harvestd.config import HarvestdConfig
from harvestd.config.pick import PickConfig
from harvestd.control.kinematics import Links, forward
from harvestd.drivers import Robot
from harvestd.errors import Fault, FaultKind
from harvestd.feedback import Feedback
from harvestd.perception.marker import MarkerNotSeen, MarkerSeen
from harvestd.ports import MarkerFinder, PlantTruth
from harvestd.records import XYZ, Miss


@dataclass(frozen=True, slots=True)
class TubeMeasurement:
    """One measurement of the tube mouth (base frame, metres).

    ``by_marker_m``: the mean over the frames the marker was seen in (``seen`` of ``frames``),
    ``spread_m`` the farthest one frame's mouth was from it; ``by_counters_m``: forward
    kinematics of the counters and the carriage's reading; ``difference``: the marker's mouth
    against the counters' (total, (y, z), x); ``true_m``: the plant's mouth (simulation only,
    else None); ``last``: the last frame's finding (its corners, its pose)."""

    by_marker_m: XYZ
    by_counters_m: XYZ
    difference: Miss
    frames: int
    seen: int
    spread_m: float
    true_m: XYZ | None
    last: MarkerSeen


def _mean(points: list[XYZ]) -> XYZ:
    n = len(points)
    return (
        sum(p[0] for p in points) / n,
        sum(p[1] for p in points) / n,
        sum(p[2] for p in points) / n,
    )


async def measure_tube(
    config: HarvestdConfig,
    robot: Robot,
    feedback: Feedback,
    links: Links,
    find: MarkerFinder,
    truth: PlantTruth | None,
) -> TubeMeasurement | MarkerNotSeen:
    """Measure the tube mouth by the marker (module docstring); ``MarkerNotSeen`` (the last
    frame's reason) when no frame showed it."""
    if not config.marker.fitted:
        return MarkerNotSeen("no marker is fitted (marker.fitted is false)")
    loop = asyncio.get_running_loop()
    frames = config.pick.marker_check.frames
    by_marker: list[XYZ] = []
    by_counters: list[XYZ] = []
    true: list[XYZ] = []
    last: MarkerSeen | None = None
    reason = "no frame taken"
    for _ in range(frames):
        frame = await robot.camera.capture()
        q = await feedback.read(loop.time())
        p = forward(links, q)
        by_counters.append((p.x_m, p.y_m, p.z_m))
        if truth is not None:
            true.append(truth.tube_mouth_m())
        found = await find(frame)
        if isinstance(found, MarkerNotSeen):
            reason = found.reason
            continue
        by_marker.append(found.mouth_base_m)
        last = found
    if last is None:
        return MarkerNotSeen(reason)
    mouth = _mean(by_marker)
    counters = _mean(by_counters)
    return TubeMeasurement(
        by_marker_m=mouth,
        by_counters_m=counters,
        difference=Miss.between(mouth, counters),
        frames=frames,
        seen=len(by_marker),
        spread_m=max(math.dist(p, mouth) for p in by_marker),
        true_m=_mean(true) if true else None,
        last=last,
    )


@dataclass(frozen=True, slots=True)
class HomeReference:
    """The marker at the declared home, in the camera's optical frame (metres): the tube mouth
    (mean of ``seen`` frames, ``spread_m`` the farthest one was from it), the tube's axis toward
    the apple (unit) and the carriage's reading then."""

    mouth_camera_m: XYZ
    axis_camera: XYZ
    carriage_m: float
    seen: int
    spread_m: float


async def take_home_reference(
    config: HarvestdConfig, robot: Robot, feedback: Feedback, find: MarkerFinder
) -> HomeReference | MarkerNotSeen:
    """The home reference where the arm is now (``pick.marker_check.frames`` frames); the last
    frame's reason when no frame showed the marker."""
    loop = asyncio.get_running_loop()
    mouths: list[XYZ] = []
    carriage: list[float] = []
    last: MarkerSeen | None = None
    reason = "no frame taken"
    for _ in range(config.pick.marker_check.frames):
        frame = await robot.camera.capture()
        q = await feedback.read(loop.time())
        found = await find(frame)
        if isinstance(found, MarkerNotSeen):
            reason = found.reason
            continue
        mouths.append(found.mouth_camera_m)
        carriage.append(q.prismatic_m)
        last = found
    if last is None:
        return MarkerNotSeen(reason)
    mouth = _mean(mouths)
    axis = -last.marker_to_camera.rotation[:, 2]  # the plate faces back along the tube
    return HomeReference(
        mouth_camera_m=mouth,
        axis_camera=(float(axis[0]), float(axis[1]), float(axis[2])),
        carriage_m=sum(carriage) / len(carriage),
        seen=len(mouths),
        spread_m=max(math.dist(p, mouth) for p in mouths),
    )


def home_offset_m(ref: HomeReference, found: MarkerSeen, carriage_m: float) -> float:
    """How far the marker's mouth in ``found`` is from the reference's, the reference moved
    along the tube's axis by the carriage's difference (metres)."""
    shift = carriage_m - ref.carriage_m
    expected = tuple(
        m + shift * a for m, a in zip(ref.mouth_camera_m, ref.axis_camera, strict=True)
    )
    return math.dist(found.mouth_camera_m, expected)


def judge_home(ref: HomeReference, found: MarkerSeen, carriage_m: float, pick: PickConfig) -> float:
    """The home check's offset (``home_offset_m``); a ``Fault`` (``marker_mismatch``) beyond
    ``pick.marker_check.home_limit_m``: the counted home is not the declared one."""
    offset = home_offset_m(ref, found, carriage_m)
    limit = pick.marker_check.home_limit_m
    if offset > limit:
        raise Fault(
            FaultKind.MARKER_MISMATCH,
            f"at home the marker puts the tube mouth {offset * 1e3:.1f} mm from where it was "
            f"when home was declared (limit {limit * 1e3:.1f} mm): steps lost, or the camera "
            "moved",
        )
    return offset


def measurement_to_dict(m: TubeMeasurement) -> dict[str, Any]:
    """``m`` as ``harvestd measure --json`` prints it (docs/cli.md)."""
    d = m.difference
    return {
        "by_marker_m": list(m.by_marker_m),
        "by_counters_m": list(m.by_counters_m),
        "difference_m": {"total": d.total_m, "yz": d.yz_m, "x": d.x_m},
        "true_m": None if m.true_m is None else list(m.true_m),
        "frames": m.frames,
        "seen": m.seen,
        "spread_m": m.spread_m,
    }


def judge(m: TubeMeasurement, target: XYZ, pick: PickConfig) -> XYZ | None:
    """What the marker check makes of ``m`` after an approach to ``target`` (base frame, m):
    a ``Fault`` (``marker_mismatch``) if the marker's mouth is more than
    ``pick.marker_check.mismatch_limit_m`` from the counters'; with ``pick.measure: correct``,
    the target to command for the final move (``target`` shifted by the marker's error, so the
    true mouth lands on it), or a ``Fault`` (``marker_correction``) if that shift is beyond
    ``pick.marker_check.max_correction_m``; None: no move."""
    limits = pick.marker_check
    apart = m.difference.total_m
    if apart > limits.mismatch_limit_m:
        raise Fault(
            FaultKind.MARKER_MISMATCH,
            f"the marker puts the tube mouth {apart * 1e3:.1f} mm from the counters' "
            f"(limit {limits.mismatch_limit_m * 1e3:.1f} mm): steps lost, or the camera moved",
        )
    if pick.measure != "correct":
        return None
    shift = tuple(t - b for t, b in zip(target, m.by_marker_m, strict=True))
    size = math.hypot(*shift)
    if size > limits.max_correction_m:
        raise Fault(
            FaultKind.MARKER_CORRECTION,
            f"the marker asks a correction of {size * 1e3:.1f} mm "
            f"(limit {limits.max_correction_m * 1e3:.1f} mm): not moved",
        )
    return (target[0] + shift[0], target[1] + shift[1], target[2] + shift[2])


__all__ = [
    "HomeReference",
    "TubeMeasurement",
    "home_offset_m",
    "judge",
    "judge_home",
    "measure_tube",
    "measurement_to_dict",
    "take_home_reference",
]
