"""Perception off the event loop: the worker sees exactly the frame the camera gave."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from harvestd import clock
from harvestd.config import HarvestdConfig
from harvestd.drivers.sim.backend import open_sim_robot
from harvestd.vision import PerceptionRunner, sight_apples

# Paced by the wall clock: run after the others, among themselves (`make pytest`).
pytestmark = pytest.mark.wallclock


def test_worker_sightings_equal_inline_ones_and_the_shared_file_is_removed() -> None:
    config = HarvestdConfig()

    async def main() -> tuple[list[object], list[object], list[Path], bool]:
        async with open_sim_robot(config) as robot:
            frame = await robot.camera.capture()
        inline = sight_apples(frame, config)
        async with PerceptionRunner(config) as runner:
            first = await runner(frame)
            again = await runner(frame)  # the shared file is reused
            directory = Path(runner._dir.name) if runner._dir else None
            shared = sorted(directory.iterdir()) if directory else []
        await asyncio.sleep(0)
        return [inline, first], [again], shared, directory is not None and directory.exists()

    (inline, first), (again,), shared, left = clock.run(main(), realtime=True)
    assert len(inline) >= 5  # type: ignore[arg-type]
    assert first == inline
    assert again == inline
    assert [p.name for p in shared] == ["frame"]
    assert not left
