"""The Intel RealSense D435i (``camera.kind: realsense``, the ``realsense`` extra).

A pyrealsense2 pipeline streams depth (z16) and colour (rgb8) at the configured size and rate;
depth is aligned to colour (``rs.align(rs.stream.color)``), so the frame's intrinsics are the
colour stream's, read from the device. The SDK blocks, so a thread of its own waits for
framesets, aligns and converts them, and keeps only the newest; ``capture()`` awaits a frame
newer than the last one it returned.

Stamps: each frame's hardware timestamp (device clock, ms) is mapped onto the loop clock with
the smallest arrival delay seen so far (``_ClockMap``), so stamps keep the camera's own spacing
and are not jittered by USB and thread scheduling.

``RealSenseCamera(config, device=...)`` streams from a given device instead of the first one
connected: the tests use an ``rs.software_device`` that produces real framesets offline.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import threading
import time
from dataclasses import dataclass
from types import ModuleType
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import structlog

from harvestd.config import HarvestdConfig
from harvestd.drivers.interfaces import Camera, Frame, Intrinsics
from harvestd.errors import CameraUnavailable, DeviceTimeout, DriverError

log = structlog.get_logger(__name__)

Cause = Literal["no-sdk", "no-libusb", "no-camera", "start-failed"]


def sdk_error(exc: ImportError) -> CameraUnavailable:
    """What an ImportError of pyrealsense2 means for the operator."""
    text = str(exc)
    if "libusb" in text:
        return CameraUnavailable(
            "no-libusb",
            f"pyrealsense2 needs the system library libusb-1.0 (apt-get install libusb-1.0-0): "
            f"{text}",
        )
    return CameraUnavailable(
        "no-sdk", f"pyrealsense2 is not installed (pip install 'harvestd[realsense]'): {text}"
    )


def load_sdk() -> ModuleType:
    """pyrealsense2, or ``CameraUnavailable`` naming what is missing."""
    try:
        return importlib.import_module("pyrealsense2")
    except ImportError as exc:
        raise sdk_error(exc) from None


class _ClockMap:
    """Device time (s) to loop time (s): ``offset = min(arrival - device time)``, the path with
    the least delay, allowed to grow by ``drift`` per second so a slow clock is followed."""

    def __init__(self, drift: float = 1e-4) -> None:
        self._offset: float | None = None
        self._last_device_s = 0.0
        self._drift = drift

    def stamp(self, device_s: float, arrival_s: float) -> float:
        seen = arrival_s - device_s
        if self._offset is None:
            self._offset = seen
        else:
            grown = self._offset + self._drift * max(0.0, device_s - self._last_device_s)
            self._offset = min(grown, seen)
        self._last_device_s = device_s
        return device_s + self._offset


@dataclass(frozen=True, slots=True)
class _Raw:
    """One aligned frameset, converted, as the SDK thread hands it over."""

    number: int
    rgb: npt.NDArray[np.uint8]
    depth_m: npt.NDArray[np.float32]
    device_ms: float
    domain: str
    arrival_mono_s: float


@dataclass(frozen=True, slots=True)
class FrameInfo:
    """What the SDK said about the last frame ``capture()`` returned."""

    number: int
    device_ms: float
    domain: str


class RealSenseCamera(Camera):
    """Aligned RGB-D frames from a RealSense."""

    def __init__(self, config: HarvestdConfig, device: Any = None) -> None:
        self._config = config.camera
        self._device = device
        self._rs: Any = None
        self._pipeline: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._newest: _Raw | None = None
        self._arrived: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._returned = -1
        self._clock = _ClockMap()
        self._intrinsics: Intrinsics | None = None
        self.depth_scale_m = 0.0
        self.last_info: FrameInfo | None = None
        self.frames_received = 0

    @property
    def intrinsics(self) -> Intrinsics:
        if self._intrinsics is None:
            raise DriverError("camera: intrinsics before open()")
        return self._intrinsics

    async def _open(self) -> None:
        rs = self._rs = load_sdk()
        loop = asyncio.get_running_loop()
        # Every SDK call here blocks (USB enumeration, the streams starting): in the executor.
        pipeline, self._intrinsics, self.depth_scale_m = await loop.run_in_executor(
            None, self._start, rs
        )
        try:
            self._loop = loop
            self._arrived = asyncio.Event()
            self._stop.clear()
            self._thread = threading.Thread(
                target=self._run, args=(rs, pipeline), name="realsense-frames", daemon=True
            )
            self._thread.start()
        except BaseException:
            self._thread = None
            with contextlib.suppress(RuntimeError):
                await loop.run_in_executor(None, pipeline.stop)
            raise
        self._pipeline = pipeline
        log.info("camera.up", intrinsics=str(self._intrinsics), depth_scale_m=self.depth_scale_m)

    def _start(self, rs: Any) -> tuple[Any, Intrinsics, float]:
        """Find the camera and start its pipeline (blocking); the pipeline, the colour stream's
        intrinsics and the depth scale (m per unit). A pipeline that started is stopped again
        if anything after its start fails."""
        context = rs.context()
        if self._device is None and len(context.query_devices()) == 0:
            raise CameraUnavailable("no-camera", "no RealSense camera is connected (USB)")
        pipeline = rs.pipeline(context)
        if self._device is not None:
            pipeline.set_device(self._device)
        cfg = rs.config()
        width, height = self._config.intrinsics.width_px, self._config.intrinsics.height_px
        fps = round(self._config.fps)
        cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        try:
            profile = pipeline.start(cfg)
        except RuntimeError as exc:
            raise CameraUnavailable(
                "start-failed", f"cannot stream {width}x{height} at {fps} fps: {exc}"
            ) from None
        try:
            stream = profile.get_stream(rs.stream.color).as_video_stream_profile()
            colour = stream.get_intrinsics()
            intrinsics = Intrinsics(
                width_px=int(colour.width),
                height_px=int(colour.height),
                fx_px=float(colour.fx),
                fy_px=float(colour.fy),
                cx_px=float(colour.ppx),
                cy_px=float(colour.ppy),
            )
            depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        except BaseException:
            with contextlib.suppress(RuntimeError):
                pipeline.stop()
            raise
        return pipeline, intrinsics, depth_scale

    async def _close(self) -> None:
        pipeline, thread = self._pipeline, self._thread
        self._pipeline = None
        self._thread = None
        if pipeline is None:
            return
        self._stop.set()
        loop = asyncio.get_running_loop()
        if thread is not None:
            await loop.run_in_executor(None, thread.join)
        with contextlib.suppress(RuntimeError):
            await loop.run_in_executor(None, pipeline.stop)
        with self._lock:
            self._newest = None

    async def _capture(self) -> Frame:
        if self._arrived is None:
            raise DriverError("camera: capture() before open()")
        timeout_s = self._config.capture_timeout_s
        deadline = asyncio.get_running_loop().time() + timeout_s
        while True:
            with self._lock:
                raw = self._newest
            if raw is not None and raw.number != self._returned:
                return self._frame(raw)
            self._arrived.clear()
            remaining = deadline - asyncio.get_running_loop().time()
            if remaining <= 0:
                raise DeviceTimeout(f"camera: no new frame within {timeout_s:.3f} s")
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._arrived.wait(), remaining)

    def _frame(self, raw: _Raw) -> Frame:
        self._returned = raw.number
        loop_now = asyncio.get_running_loop().time()
        arrival = loop_now - (time.monotonic() - raw.arrival_mono_s)
        stamp = self._clock.stamp(raw.device_ms / 1000.0, arrival)
        self.last_info = FrameInfo(raw.number, raw.device_ms, raw.domain)
        return Frame(rgb=raw.rgb, depth_m=raw.depth_m, intrinsics=self.intrinsics, stamp_s=stamp)

    # ------------------------------------------------------------ the SDK's thread

    def _run(self, rs: Any, pipeline: Any) -> None:
        align = rs.align(rs.stream.color)
        wait_ms = max(1, round(self._config.capture_timeout_s * 1000))
        scale = self.depth_scale_m
        while not self._stop.is_set():
            try:
                ok, frames = pipeline.try_wait_for_frames(wait_ms)
                if not ok:
                    continue
                aligned = align.process(frames)
                depth = aligned.get_depth_frame()
                colour = aligned.get_color_frame()
                if not depth or not colour:
                    continue
                rgb = np.asanyarray(colour.get_data()).copy()
                depth_m = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(scale)
                raw = _Raw(
                    number=int(colour.get_frame_number()),
                    rgb=rgb,
                    depth_m=depth_m,
                    device_ms=float(colour.get_timestamp()),
                    domain=str(colour.get_frame_timestamp_domain()),
                    arrival_mono_s=time.monotonic(),
                )
            except RuntimeError as exc:  # the SDK's errors (device lost, frame dropped)
                log.warning("camera.frame_error", error=str(exc))
                continue
            with self._lock:
                self._newest = raw
                self.frames_received += 1
            self._notify()

    def _notify(self) -> None:
        loop, arrived = self._loop, self._arrived
        if loop is None or arrived is None:
            return
        with contextlib.suppress(RuntimeError):  # the loop is closing
            loop.call_soon_threadsafe(arrived.set)
