"""The simulated robot's ground truth for the session (``ports.PlantTruth`` over its ``World``):
the true figures of ``harvestd.truth``. Every reading first advances the world to the running
loop's time, as the devices do. ``camera_extrinsics()`` is where the camera truly is (the
configured pose plus the seeded calibration error), for a calibration to be checked against."""

from __future__ import annotations

import asyncio
import math

from harvestd.config.camera import ExtrinsicsConfig
from harvestd.drivers import Robot
from harvestd.drivers.sim.backend import SimRobot
from harvestd.drivers.sim.scene import Apple, AppleState
from harvestd.drivers.sim.world import World
from harvestd.ports import PlantTruth, TrueApple
from harvestd.records import XYZ


class WorldTruth:
    """``PlantTruth`` of one world."""

    def __init__(self, world: World) -> None:
        self.world = world

    def _now(self) -> World:
        self.world.advance_to(asyncio.get_running_loop().time())
        return self.world

    def tube_mouth_m(self) -> XYZ:
        return self._now().tube_mouth_m()

    def rest_mouth_m(self) -> XYZ:
        return self._now().rest_mouth_m()

    def camera_extrinsics(self) -> ExtrinsicsConfig:
        """The camera's true pose in the base frame (it does not move)."""
        return self.world.camera_extrinsics

    def apple_near(self, point: XYZ, within_m: float) -> TrueApple | None:
        world = self._now()
        now = world.now_s

        # An apple the mouth already holds (it came off as the arm settled, the vacuum on from
        # the approach) is where it hung.
        def where(a: Apple) -> XYZ:
            if a.state is AppleState.ON_TREE:
                return world.apple_position(a, now)
            return (float(a.rest_m[0]), float(a.rest_m[1]), float(a.rest_m[2]))

        on_tree = [
            (where(a), a.radius_m)
            for a in world.scene.apples
            if a.state in (AppleState.ON_TREE, AppleState.HELD)
        ]
        if not on_tree:
            return None
        centre, radius = min(on_tree, key=lambda apple: math.dist(apple[0], point))
        return TrueApple(centre, radius) if math.dist(centre, point) <= within_m else None


def plant_truth(robot: Robot) -> PlantTruth | None:
    """The truth of a simulated robot's plant (any world behind it: in process, the emulated
    boards, the firmware); None for any other robot."""
    return WorldTruth(robot.world) if isinstance(robot, SimRobot) else None
