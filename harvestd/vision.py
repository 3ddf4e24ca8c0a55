"""Runs perception off the event loop: frame -> sighted apples in the camera and base frames.

On the wall clock the work goes to worker processes, so the control loop never waits on the GIL
(DESIGN.md: a thread pool costs the loop 2-6 ms p99). On virtual time a worker's wall time is
invisible to the clock and would break determinism, so the work runs inline and the clock is
charged a modeled latency instead.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import signal
from concurrent.futures import ProcessPoolExecutor
from types import TracebackType
from typing import Self

from harvestd import clock
from harvestd.config import HarvestdConfig
from harvestd.drivers import Frame
from harvestd.perception.pipeline import locate
from harvestd.planner import Sighting

# Perception workers yield the CPU to the control loop when both want it.
_WORKER_NICENESS = 10


def _worker_setup() -> None:
    """In each perception worker: yield the CPU to the control loop, and leave Ctrl-C (SIGINT
    to the whole process group) to the daemon, which shuts the pool down in order."""
    os.nice(_WORKER_NICENESS)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def sight_apples(frame: Frame, config: HarvestdConfig) -> list[Sighting]:
    """Detect and localise the apples in ``frame``; pure, picklable, CPU-bound."""
    radius = config.perception.apple_radius_m
    return [
        Sighting(found.centre_camera_m, found.centre_base_m, found.score, radius)
        for found in locate(
            frame.rgb, frame.depth_m, frame.intrinsics, config.perception, config.camera.extrinsics
        )
    ]


class PerceptionRunner:
    """``await runner(frame)`` -> sightings. Use as ``async with PerceptionRunner(config)``."""

    def __init__(self, config: HarvestdConfig) -> None:
        self._config = config
        self._pool: ProcessPoolExecutor | None = None
        self._virtual = True

    async def __aenter__(self) -> Self:
        self._virtual = clock.is_virtual(asyncio.get_running_loop())
        if not self._virtual:
            # forkserver: workers do not inherit the daemon's threads, sockets or serial ports.
            context = multiprocessing.get_context("forkserver")
            self._pool = ProcessPoolExecutor(
                self._config.vision.workers, mp_context=context, initializer=_worker_setup
            )
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    async def __call__(self, frame: Frame) -> list[Sighting]:
        if self._pool is None:
            sightings = sight_apples(frame, self._config)
            await asyncio.sleep(self._config.vision.modeled_latency_s)
            return sightings
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._pool, sight_apples, frame, self._config)
