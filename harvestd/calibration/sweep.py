"""The calibration's motion: the arm visits each pose, rests, and the marker is looked for in a
few frames there; then the arm goes home. Runs as the session's command ``calibrate`` (from
``idle`` only: homed, not faulted); each pose is one ``calibrating`` state, its move the
session's motion, so a stop, an e-stop, a timeout or a fault ends it as it ends a pick.

The marker is found by the session's own finder (``ports.MarkerFinder``, the one ``measure``
uses), its corners taken from each ``MarkerSeen`` and averaged over the pose's frames. The
joint readings at rest (``Feedback.read``: the counted pan and tilt corrected for the backlash,
the carriage transducer or set-point) are what the solver is given: the robot's own belief, as
it will be used."""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from harvestd.calibration.solve import Observation
from harvestd.control.kinematics import Joints, forward
from harvestd.motion import move_to
from harvestd.perception.marker import MarkerSeen
from harvestd.ports import MarkerFinder

if TYPE_CHECKING:
    from harvestd.session import PickSession

FloatArray = npt.NDArray[np.float64]


@dataclass(slots=True)
class Sweep:
    """What the sweep saw: an observation per pose where the marker was found, and the 1-based
    numbers of the poses where it was not."""

    poses: int
    observations: list[Observation] = field(default_factory=list)
    seen_at: list[int] = field(default_factory=list)
    missed: list[int] = field(default_factory=list)


async def sweep(session: PickSession, poses: Sequence[Joints], find: MarkerFinder) -> Sweep:
    """Visit ``poses`` in order and look for the marker at each; home at the end."""
    s = session
    result = Sweep(len(poses))
    async with s.ends_work():
        for number, q in enumerate(poses, start=1):
            await s.fire("to_pose")
            seen = await s.run_motion("calibrate", _visit(s, q, find))
            await s.fire("at_pose")
            if seen is None:
                result.missed.append(number)
            else:
                result.observations.append(seen)
                result.seen_at.append(number)
        await s.fire("to_pose")
        await s.run_motion("calibrate", _home(s))
        await s.fire("at_pose")
    return result


async def _move(s: PickSession, q: Joints) -> None:
    await move_to(s.config, s.robot, s.feedback, s.carriage, forward(s.model.links, q))


async def _home(s: PickSession) -> None:
    await _move(s, s.model.home)


async def _visit(s: PickSession, q: Joints, find: MarkerFinder) -> Observation | None:
    """Move to ``q``, rest, read the joints, and average the corners over the frames in which
    the marker was found (None if in none)."""
    cal = s.config.calibration
    await _move(s, q)
    await asyncio.sleep(cal.settle_s)
    reading = await s.feedback.read(asyncio.get_running_loop().time())
    found: list[FloatArray] = []
    for _ in range(cal.frames_per_pose):
        frame = await s.robot.camera.capture()
        seen = await find(frame)
        if isinstance(seen, MarkerSeen):
            found.append(np.asarray(seen.corners_px, dtype=np.float64))
    if not found:
        return None
    return Observation(reading, np.mean(found, axis=0))
