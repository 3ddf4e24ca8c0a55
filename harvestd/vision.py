"""Runs perception off the event loop: frame -> sighted apples in the camera and base frames.

On the wall clock the work goes to worker processes, so the control loop never waits on the GIL
(measured: a thread pool costs the loop 2-6 ms p99). Pickling a 1280x720 RGB-D frame (6.4 MB)
to a worker would itself hold the GIL for milliseconds, so frames go through a shared memory
file instead, copied a slice at a time between control ticks; only its shape crosses the pipe.
On virtual time a worker's wall time is invisible to the clock and would break determinism, so
the work runs inline and the clock is charged a modeled latency instead. The learned detector's
ONNX Runtime session lives in the worker (``perception.learned.threads`` threads), loaded once.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import signal
import tempfile
import threading
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing.process import BaseProcess
from pathlib import Path
from types import TracebackType
from typing import Self

import numpy as np

from harvestd import clock
from harvestd.config import HarvestdConfig
from harvestd.drivers import Frame, Intrinsics
from harvestd.perception.marker import MarkerResult, find_marker
from harvestd.perception.pipeline import locate, make_detector
from harvestd.planner import Sighting

# Perception workers yield the CPU to the control loop when both want it.
_WORKER_NICENESS = 10
# Bytes copied into the shared frame between two yields to the loop (~50 us of memcpy).
_SLICE_BYTES = 512 * 1024

_worker_config: HarvestdConfig | None = None


def _worker_ready() -> bool:
    """Nothing: submitted once at bring-up, so the worker (its interpreter, imports and model)
    starts then, not in the first detect."""
    return True


def _worker_setup(config: HarvestdConfig) -> None:
    """In each perception worker: keep the configuration, yield the CPU to the control loop,
    leave Ctrl-C (SIGINT to the whole process group) to the daemon, and end with the daemon."""
    global _worker_config
    _worker_config = config
    os.nice(_WORKER_NICENESS)
    make_detector(config.perception)  # the model's session, before the first frame
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = multiprocessing.parent_process()
    if parent is not None:
        threading.Thread(
            target=_exit_with, args=(parent,), name="harvestd-parent-watch", daemon=True
        ).start()


def _exit_with(parent: BaseProcess) -> None:
    """Exit once the daemon is gone, however it ended (a kill -9 never shuts the pool down,
    and a worker blocked on its call queue would otherwise outlive it)."""
    parent.join()  # waits on the parent's sentinel: readable when its end of the pipe closes
    os._exit(0)


def sight_apples(frame: Frame, config: HarvestdConfig) -> list[Sighting]:
    """Detect and localise the apples in ``frame``; pure, picklable, CPU-bound."""
    return [
        Sighting(
            found.centre_camera_m,
            found.centre_base_m,
            found.score,
            found.radius_m,
            found.detection.box(),
        )
        for found in locate(
            frame.rgb, frame.depth_m, frame.intrinsics, config.perception, config.camera.extrinsics
        )
    ]


def find_tube_marker(frame: Frame, config: HarvestdConfig) -> MarkerResult:
    """The end-effector's marker and the tube mouth in ``frame``; pure, picklable, CPU-bound."""
    return find_marker(
        frame.rgb, frame.depth_m, frame.intrinsics, config.marker, config.camera.extrinsics
    )


@dataclass(frozen=True, slots=True)
class _SharedFrame:
    """Where a frame lies in the shared file: RGB (H, W, 3) uint8, then depth (H, W) float32."""

    path: str
    height: int
    width: int
    intrinsics: Intrinsics
    stamp_s: float

    @property
    def rgb_bytes(self) -> int:
        return self.height * self.width * 3

    @property
    def size(self) -> int:
        return self.rgb_bytes + self.height * self.width * 4


def _mapped(shared: _SharedFrame) -> Frame:
    """Worker side: the shared frame, copied out of the file."""
    raw = np.memmap(shared.path, dtype=np.uint8, mode="r", shape=(shared.size,))
    rgb = raw[: shared.rgb_bytes].reshape(shared.height, shared.width, 3)
    depth = raw[shared.rgb_bytes :].view(np.float32).reshape(shared.height, shared.width)
    return Frame(np.array(rgb), np.array(depth), shared.intrinsics, shared.stamp_s)


def _sight_shared(shared: _SharedFrame) -> list[Sighting]:
    """Worker side: map the shared frame and sight the apples in it."""
    assert _worker_config is not None, "worker started without its configuration"
    return sight_apples(_mapped(shared), _worker_config)


def _marker_shared(shared: _SharedFrame) -> MarkerResult:
    """Worker side: map the shared frame and find the marker in it."""
    assert _worker_config is not None, "worker started without its configuration"
    return find_tube_marker(_mapped(shared), _worker_config)


@dataclass(frozen=True, slots=True)
class LastSight:
    """The last frame perception was given (kept, not copied), what it sighted there, and
    when it was given it (loop clock, s)."""

    frame: Frame
    sightings: tuple[Sighting, ...]
    taken_s: float


class PerceptionRunner:
    """``await runner(frame)`` -> sightings. Use as ``async with PerceptionRunner(config)``.
    ``last``: the last frame and its sightings, for the dashboard."""

    def __init__(self, config: HarvestdConfig) -> None:
        self._config = config
        self.last: LastSight | None = None
        self._pool: ProcessPoolExecutor | None = None
        self._dir: tempfile.TemporaryDirectory[str] | None = None
        self._buffer: np.memmap | None = None
        self._lock = asyncio.Lock()  # one frame in the shared file at a time

    async def __aenter__(self) -> Self:
        # The detector is made here once, so a missing or corrupt model file is a ConfigError
        # at bring-up, not a failure on the first frame (the learned one is then cached for
        # the inline path; the worker loads its own as it starts).
        make_detector(self._config.perception)
        if not clock.is_virtual(asyncio.get_running_loop()):
            # /dev/shm when there is one: the frame never touches a disk.
            base = "/dev/shm" if os.path.isdir("/dev/shm") else None  # noqa: ASYNC240 - once
            self._dir = tempfile.TemporaryDirectory(prefix="harvestd-frames-", dir=base)
            # forkserver: the worker does not inherit the daemon's threads, sockets or serial
            # ports. One worker: one frame at a time goes through the shared file.
            self._pool = ProcessPoolExecutor(
                1,
                mp_context=multiprocessing.get_context("forkserver"),
                initializer=_worker_setup,
                initargs=(self._config,),
            )
            pool = self._pool
            # Off the loop: starting the worker takes seconds on a loaded machine, and the
            # executor starts it in the thread that submits.
            try:
                await asyncio.to_thread(lambda: pool.submit(_worker_ready).result())
            except BaseException:
                await self.__aexit__(None, None, None)
                raise
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._pool is not None:
            # Off the loop: a frame still being sighted must not stall the links' heartbeats.
            await asyncio.to_thread(self._pool.shutdown, wait=True, cancel_futures=True)
            self._pool = None
        self._buffer = None
        if self._dir is not None:
            self._dir.cleanup()
            self._dir = None

    async def _share(self, frame: Frame) -> _SharedFrame:
        assert self._dir is not None
        height, width = frame.depth_m.shape
        shared = _SharedFrame(
            str(Path(self._dir.name) / "frame"), height, width, frame.intrinsics, frame.stamp_s
        )
        if self._buffer is None or self._buffer.size != shared.size:
            self._buffer = np.memmap(shared.path, dtype=np.uint8, mode="w+", shape=(shared.size,))
        parts = (
            np.ascontiguousarray(frame.rgb).reshape(-1).view(np.uint8),
            np.ascontiguousarray(frame.depth_m, dtype=np.float32).reshape(-1).view(np.uint8),
        )
        at = 0
        for part in parts:
            for start in range(0, part.size, _SLICE_BYTES):
                piece = part[start : start + _SLICE_BYTES]
                self._buffer[at : at + piece.size] = piece
                at += piece.size
                await asyncio.sleep(0)  # let a control tick in between slices
        return shared

    async def __call__(self, frame: Frame) -> list[Sighting]:
        loop = asyncio.get_running_loop()
        taken_s = loop.time()
        if self._pool is None:
            sightings = sight_apples(frame, self._config)
            await asyncio.sleep(self._config.vision.modeled_latency_s)
        else:
            async with self._lock:
                shared = await self._share(frame)
                sightings = await loop.run_in_executor(self._pool, _sight_shared, shared)
        self.last = LastSight(frame, tuple(sightings), taken_s)
        return sightings

    async def find_marker(self, frame: Frame) -> MarkerResult:
        """The end-effector's marker in ``frame`` (``perception.marker``), off the loop as the
        apples are: in the worker on the wall clock, inline and charged
        ``vision.marker_latency_s`` on virtual time."""
        if self._pool is None:
            found = find_tube_marker(frame, self._config)
            await asyncio.sleep(self._config.vision.marker_latency_s)
            return found
        loop = asyncio.get_running_loop()
        async with self._lock:
            shared = await self._share(frame)
            return await loop.run_in_executor(self._pool, _marker_shared, shared)
