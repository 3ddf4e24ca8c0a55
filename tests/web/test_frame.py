"""The last camera frame as the dashboard shows it, and perception keeping it."""

from __future__ import annotations

import asyncio
import io

import numpy as np
from PIL import Image

from harvestd import clock
from harvestd.config import HarvestdConfig, parse_config
from harvestd.drivers import Frame, Intrinsics
from harvestd.drivers.sim.backend import open_sim_robot
from harvestd.perception.geometry import camera_to_base
from harvestd.planner import Sighting
from harvestd.vision import LastSight, PerceptionRunner
from harvestd.web.frame import BOX_COLOUR, TARGET_COLOUR, FrameImages, draw_frame

CONFIG = HarvestdConfig()
GREY = 90
INTRINSICS = Intrinsics(1280, 720, 900.0, 900.0, 640.0, 360.0)


def grey_sight(*sightings: Sighting) -> LastSight:
    frame = Frame(
        rgb=np.full((720, 1280, 3), GREY, dtype=np.uint8),
        depth_m=np.ones((720, 1280), dtype=np.float32),
        intrinsics=INTRINSICS,
        stamp_s=10.0,
    )
    return LastSight(frame, sightings, taken_s=10.1)


def base_point(optical: np.ndarray) -> tuple[float, float, float]:
    """The base-frame point of an optical-frame one (m)."""
    x, y, z = camera_to_base(CONFIG.camera.extrinsics).apply(optical)
    return float(x), float(y), float(z)


def near(pixel: tuple[int, ...], colour: tuple[int, int, int], tolerance: int = 60) -> bool:
    return all(abs(int(p) - c) <= tolerance for p, c in zip(pixel, colour, strict=False))


def test_boxes_and_the_target_are_drawn_on_the_scaled_frame() -> None:
    # The target: a point 1.2 m in front of the camera, seen at pixel (1000, 200) of the frame.
    optical = np.array([(1000 - 640) / 900 * 1.2, (200 - 360) / 900 * 1.2, 1.2])
    target = base_point(optical)
    box = Sighting((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), 0.87, box_px=(200, 100, 400, 300))
    jpeg = draw_frame(grey_sight(box), target, CONFIG.camera.extrinsics)
    image = Image.open(io.BytesIO(jpeg))
    assert (image.format, image.size) == ("JPEG", (640, 360))  # 1280 px wide, halved
    rgb = image.convert("RGB")
    assert near(rgb.getpixel((100, 100)), BOX_COLOUR)  # the box's left edge, x 200 / 2
    assert near(rgb.getpixel((199, 120)), BOX_COLOUR)  # its right edge, x 400 / 2 - 1
    assert near(rgb.getpixel((150, 100)), (GREY, GREY, GREY), 12)  # inside the box: the frame
    assert near(rgb.getpixel((500 + 8, 100)), TARGET_COLOUR)  # the cross through (500, 100)
    assert near(rgb.getpixel((500, 100 - 8)), TARGET_COLOUR)
    assert near(rgb.getpixel((600, 300)), (GREY, GREY, GREY), 12)  # untouched


def test_a_target_behind_the_camera_and_no_sightings_draw_nothing() -> None:
    behind = base_point(np.array([0.0, 0.0, -1.0]))
    jpeg = draw_frame(grey_sight(), behind, CONFIG.camera.extrinsics)
    pixels = np.asarray(Image.open(io.BytesIO(jpeg)).convert("RGB"), dtype=np.int16)
    assert np.abs(pixels - GREY).max() <= 12  # the grey frame only (JPEG noise)


async def test_images_are_drawn_once_per_frame_and_target() -> None:
    sight: LastSight | None = None
    target: tuple[float, float, float] | None = None
    images = FrameImages(lambda: (sight, target), CONFIG.camera.extrinsics)
    try:
        assert await images.jpeg() is None  # no frame yet
        sight = grey_sight()
        first = await images.jpeg()
        assert first is not None
        assert first is await images.jpeg()
        target = (1.0, 0.0, 0.0)
        moved = await images.jpeg()
        assert moved is not first
        sight = grey_sight()
        assert await images.jpeg() is not moved  # a new frame
    finally:
        images.close()


def test_perception_keeps_the_last_frame_it_was_given_with_its_boxes() -> None:
    config = parse_config("sim:\n  scene: {apples: 3}\n")

    async def main() -> tuple[Frame, list[Sighting], LastSight | None]:
        async with open_sim_robot(config) as robot, PerceptionRunner(config) as locate:
            frame = await robot.camera.capture()
            await asyncio.sleep(0.5)
            sightings = await locate(frame)
            return frame, sightings, locate.last

    frame, sightings, last = clock.run(main(), realtime=False)
    assert last is not None
    assert last.frame is frame  # kept by reference, not copied
    assert list(last.sightings) == sightings
    assert sightings
    assert last.taken_s - frame.stamp_s >= 0.5
    height, width = frame.depth_m.shape
    for seen in sightings:
        assert seen.box_px is not None
        x0, y0, x1, y1 = seen.box_px
        assert 0 <= x0 < x1 <= width
        assert 0 <= y0 < y1 <= height
