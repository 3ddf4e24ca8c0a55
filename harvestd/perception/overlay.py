"""An image with the boxes a detector found drawn on it (``harvestd detect --overlay``)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw

from harvestd.perception.detection import Detection

BOX_COLOUR = (0, 255, 255)  # cyan: apart from the reds, greens and browns of an orchard
LABEL_TEXT = (0, 0, 0)


def draw_detections(rgb: npt.NDArray[np.uint8], detections: Sequence[Detection]) -> Image.Image:
    """``rgb`` with each detection's box (its exclusive ends as drawn lines) and its score."""
    image = Image.fromarray(np.ascontiguousarray(rgb), "RGB")
    draw = ImageDraw.Draw(image)
    width = max(1, round(min(image.size) / 320))  # 2 px on a 640 px tile
    for d in detections:
        draw.rectangle((d.x0, d.y0, d.x1 - 1, d.y1 - 1), outline=BOX_COLOUR, width=width)
        label = f"{d.score:.2f}"
        left, top, right, bottom = draw.textbbox((0, 0), label)
        # Above the box, or inside its top edge when the box touches the image's top.
        y = d.y0 - (bottom - top) - 2 if d.y0 >= bottom - top + 2 else d.y0
        draw.rectangle((d.x0, y, d.x0 + right - left + 2, y + bottom - top + 2), fill=BOX_COLOUR)
        draw.text((d.x0 + 1 - left, y + 1 - top), label, fill=LABEL_TEXT)
    return image
