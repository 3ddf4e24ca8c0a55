"""The last camera frame as the dashboard shows it: a JPEG with the apples perception found in
it boxed (with their scores) and the running pick's target marked.

The frame is the one perception was given (``PerceptionRunner.last``), kept by reference; it is
scaled, drawn and encoded on a thread of its own (Pillow releases the GIL while it resizes and
encodes), one image at a time, and each image is kept until the frame or the target changes.
"""

from __future__ import annotations

import asyncio
import io
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

from PIL import Image, ImageDraw, ImageFont

from harvestd.config.camera import ExtrinsicsConfig
from harvestd.perception.geometry import base_to_camera, project
from harvestd.vision import LastSight

XYZ = tuple[float, float, float]
FrameSource = Callable[[], tuple[LastSight | None, XYZ | None]]  # the last sight, the target
WIDTH_PX = 640  # frames wider than this are scaled down to it
JPEG_QUALITY = 80
BOX_COLOUR = (255, 214, 0)  # the apples found
TARGET_COLOUR = (255, 0, 200)  # where the tube mouth is sent
_MARK_PX = 14  # the target's cross, half its length


def draw_frame(
    sight: LastSight,
    target_base_m: XYZ | None,
    extrinsics: ExtrinsicsConfig,
    *,
    width_px: int = WIDTH_PX,
) -> bytes:
    """The JPEG of ``sight``'s frame with its sightings' boxes and, when given and in view,
    the target (base frame, m) projected into it."""
    frame = sight.frame
    image = Image.fromarray(frame.rgb)  # (H, W, 3) uint8: RGB
    scale = min(1.0, width_px / image.width)
    if scale < 1.0:
        size = (round(image.width * scale), round(image.height * scale))
        image = image.resize(size, Image.Resampling.BILINEAR)
    draw = ImageDraw.Draw(image)
    font = ImageFont.load_default(size=14)
    for seen in sight.sightings:
        if seen.box_px is None:
            continue
        x0, y0, x1, y1 = (c * scale for c in seen.box_px)
        draw.rectangle((x0, y0, x1 - 1, y1 - 1), outline=BOX_COLOUR, width=2)
        draw.text((x0 + 2, max(0.0, y0 - 16)), f"{seen.score:.2f}", fill=BOX_COLOUR, font=font)
    if target_base_m is not None:
        camera = base_to_camera(extrinsics).apply(target_base_m)
        if camera[2] > 0.0:
            u, v = (float(c) * scale for c in project(camera, frame.intrinsics))
            m = _MARK_PX
            draw.line((u - m, v, u + m, v), fill=TARGET_COLOUR, width=3)
            draw.line((u, v - m, u, v + m), fill=TARGET_COLOUR, width=3)
            draw.ellipse((u - m, v - m, u + m, v + m), outline=TARGET_COLOUR, width=2)
    out = io.BytesIO()
    image.save(out, "JPEG", quality=JPEG_QUALITY)
    return out.getvalue()


class FrameImages:
    """``await images.jpeg()``: the image of the last frame and the present target, or None
    before the first frame. ``close()`` stops its thread."""

    def __init__(self, source: FrameSource, extrinsics: ExtrinsicsConfig) -> None:
        self._source = source
        self._extrinsics = extrinsics
        self._executor = ThreadPoolExecutor(1, thread_name_prefix="harvestd-web-frame")
        self._lock = asyncio.Lock()
        self._drawn: tuple[LastSight | None, XYZ | None] = (None, None)  # what _jpeg shows
        self._jpeg = b""

    async def jpeg(self) -> bytes | None:
        async with self._lock:
            sight, target = self._source()
            if sight is None:
                return None
            if self._drawn[0] is not sight or self._drawn[1] != target:
                loop = asyncio.get_running_loop()
                self._jpeg = await loop.run_in_executor(
                    self._executor, draw_frame, sight, target, self._extrinsics
                )
                self._drawn = (sight, target)
            return self._jpeg

    def close(self) -> None:
        self._executor.shutdown(wait=True)
