"""The simulated RGB-D camera: renders the world's tree as a D435i would see it.

It reads only a small part of the simulated world (``CameraWorld``): the scene, the clock hook,
the fault switchboard, the camera's true pose, a per-subsystem random generator, and the arm's
true joints and chain, which place the end-effector's marker plate (``marker:``) in the
picture. It renders from the true pose (``world.camera_extrinsics``), which the perception does
not know: it keeps ``camera.extrinsics``. Frames are stamped on the running loop's clock, so
they are the same on virtual and on real time.

With ``sim.disturbances.camera_frames`` the camera exposes on its own grid of ``camera.fps``
(seeded phase): ``capture()`` waits for the next exposure, a frame is lost with
``sim.camera.drop_probability`` (it waits for the one after), and the frame reaches the host
``frame_latency_s`` plus a seeded exponential lateness (mean ``late_mean_s``) after it was
exposed. Its stamp is the exposure, its picture the world then. Without, a capture renders the
world at once, stamped now.
"""

from __future__ import annotations

import asyncio
import math
from typing import Protocol

import numpy as np

from harvestd import clock
from harvestd.config import HarvestdConfig
from harvestd.config.camera import ExtrinsicsConfig
from harvestd.drivers.interfaces import Camera, Frame, Intrinsics
from harvestd.drivers.sim.geometry import ArmChain, JointTruth, marker_on_tube
from harvestd.drivers.sim.render import AppleTruth, Renderer, Rendering
from harvestd.drivers.sim.scene import Scene
from harvestd.errors import DeviceTimeout


class FaultSwitches(Protocol):
    def active(self, name: str) -> bool: ...


class CameraWorld(Protocol):
    """What the camera needs from the simulated world."""

    @property
    def scene(self) -> Scene: ...

    @property
    def faults(self) -> FaultSwitches: ...

    @property
    def camera_extrinsics(self) -> ExtrinsicsConfig: ...

    def advance_to(self, t_s: float) -> None: ...

    def rng_for(self, name: str) -> np.random.Generator: ...

    @property
    def arm(self) -> ArmChain: ...

    def joint_truth(self) -> JointTruth: ...


class SimCamera(Camera):
    """``capture()`` advances the world to now and renders it. ``last_truth`` holds the truth
    of the latest frame (apple ids, centres, visible masks) for tests and benchmarks."""

    def __init__(self, world: CameraWorld, config: HarvestdConfig) -> None:
        self._world = world
        self._timeout_s = config.camera.capture_timeout_s
        true_camera = config.camera.model_copy(update={"extrinsics": world.camera_extrinsics})
        self._renderer = Renderer(true_camera, world.rng_for("camera"), config.marker)
        self._marker_on_tube = marker_on_tube(config.marker) if config.marker.fitted else None
        self._frames = config.sim.camera if config.sim.disturbances.on("camera_frames") else None
        self._frame_s = 1.0 / config.camera.fps
        self._timing_rng = world.rng_for("camera.timing")
        self._phase_s = self._frame_s * float(self._timing_rng.random())
        self.dropped = 0  # frames lost so far
        self.last_rendering: Rendering | None = None

    @property
    def intrinsics(self) -> Intrinsics:
        return self._renderer.intrinsics

    @property
    def last_truth(self) -> tuple[AppleTruth, ...]:
        return self.last_rendering.truth if self.last_rendering is not None else ()

    async def _open(self) -> None:
        pass

    async def _close(self) -> None:
        pass

    async def _capture(self) -> Frame:
        if self._world.faults.active("camera-timeout"):
            await asyncio.sleep(self._timeout_s)
            raise DeviceTimeout(f"camera: no frame within {self._timeout_s:.3f} s")
        loop = asyncio.get_running_loop()
        now = loop.time()
        arrives = now
        frames = self._frames
        if frames is not None:
            now = self._next_exposure_s(now)
            while float(self._timing_rng.random()) < frames.drop_probability:
                self.dropped += 1
                now += self._frame_s
            late = float(self._timing_rng.exponential(frames.late_mean_s))
            arrives = now + frames.frame_latency_s + late
            await asyncio.sleep(now - loop.time())
        self._world.advance_to(now)
        marker = None
        if self._marker_on_tube is not None:  # the plate where the arm truly is
            marker = self._world.arm.mouth_frame(*self._world.joint_truth()) @ self._marker_on_tube
        if clock.is_virtual(loop):
            # Deterministic, charged no time.
            rendering = self._renderer.render(self._world.scene, marker)
        else:
            # On the wall clock a render (up to ~0.6 s for a new scene) must not stall the loop:
            # the boards' watchdogs and the control loop keep running meanwhile, as they would
            # beside a real camera's SDK thread.
            rendering = await asyncio.to_thread(self._renderer.render, self._world.scene, marker)
        self.last_rendering = rendering
        if arrives > loop.time():
            await asyncio.sleep(arrives - loop.time())
        return Frame(
            rgb=rendering.rgb,
            depth_m=rendering.depth_m,
            intrinsics=self._renderer.intrinsics,
            stamp_s=now,
        )

    def _next_exposure_s(self, now_s: float) -> float:
        """The first exposure on the camera's grid at or after ``now_s`` (loop clock, s)."""
        frames = math.ceil((now_s - self._phase_s) / self._frame_s)
        return self._phase_s + frames * self._frame_s
