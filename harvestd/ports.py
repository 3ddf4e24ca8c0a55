"""What the session needs from outside the cycle: perception (frame -> sighted apples), the pick
log, and, on the simulated robot only, the plant's ground truth. The daemon and the simulator
each plug in their own."""

from __future__ import annotations

from typing import NamedTuple, Protocol

from harvestd.config.camera import ExtrinsicsConfig
from harvestd.drivers import Frame
from harvestd.perception.marker import MarkerResult
from harvestd.planner import Sighting
from harvestd.records import XYZ, PickRecord, SessionRecord


class Locator(Protocol):
    """Frame -> sighted apples (base and camera frames); runs perception off the event loop."""

    async def __call__(self, frame: Frame) -> list[Sighting]: ...


class MarkerFinder(Protocol):
    """Frame -> the end-effector's marker and the tube mouth (``perception.marker``), or why it
    is not seen; runs off the event loop."""

    async def __call__(self, frame: Frame) -> MarkerResult: ...


class PickLogWriter(Protocol):
    async def commit_pick(self, record: PickRecord) -> None:
        """Return once the record's row is committed; ``PickLogError`` if it cannot be."""
        ...

    def write_session(self, record: SessionRecord) -> None: ...


class TrueApple(NamedTuple):
    """An apple as the plant has it: its true centre (base frame) and radius, metres."""

    centre_m: XYZ
    radius_m: float


class PlantTruth(Protocol):
    """Where things really are, which the robot's own sensors cannot tell (base frame, metres,
    at the running loop's time). Only a simulated plant has it; the real robot has none, and
    its true figures stay absent rather than estimated."""

    def tube_mouth_m(self) -> XYZ:
        """The true tube mouth now."""
        ...

    def rest_mouth_m(self) -> XYZ:
        """Where the true tube mouth comes to rest if nothing more is commanded (the servos'
        lag and backlash played out)."""
        ...

    def camera_extrinsics(self) -> ExtrinsicsConfig:
        """The camera's true pose (base frame), which a calibration is checked against."""
        ...

    def apple_near(self, point: XYZ, within_m: float) -> TrueApple | None:
        """The apple on the tree whose true centre now is nearest ``point``; None if none is
        within ``within_m`` of it."""
        ...
