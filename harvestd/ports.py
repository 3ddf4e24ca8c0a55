"""What the session needs from outside the cycle: perception (frame -> sighted apples) and the
pick log. The daemon and the simulator each plug in their own."""

from __future__ import annotations

from typing import Protocol

from harvestd.drivers import Frame
from harvestd.planner import Sighting
from harvestd.records import PickRecord, SessionRecord


class Locator(Protocol):
    """Frame -> sighted apples (base and camera frames); runs perception off the event loop."""

    async def __call__(self, frame: Frame) -> list[Sighting]: ...


class PickLogWriter(Protocol):
    async def commit_pick(self, record: PickRecord) -> None:
        """Return once the record's row is committed; ``PickLogError`` if it cannot be."""
        ...

    def write_session(self, record: SessionRecord) -> None: ...
