"""The tube mouth measured by the end-effector's marker, beside where the counters put it.

``measure_tube`` takes ``pick.marker_check.frames`` frames with the arm where it is, finds the
marker in each (``perception.marker``) and averages the mouth it gives; beside it, the mouth by
forward kinematics of the counted pan and tilt and the carriage's reading (``control.
kinematics.forward``), read at each frame and averaged too, and, on the simulated robot, the
plant's true mouth. Base frame, metres. It moves nothing: ``PickSession.measure`` calls it at rest,
the pick cycle after an approach (``pick.measure``).
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass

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


__all__ = ["TubeMeasurement", "judge", "measure_tube"]
