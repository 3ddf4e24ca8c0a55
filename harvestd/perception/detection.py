"""What a detector returns, and the interface every detector implements.

Boxes are in pixels with exclusive ends (slice convention): ``rgb[y0:y1, x0:x1]`` is the box,
and the centre of pixel (row i, column j) is at (u, v) = (j, i), so the box centre is
``((x0 + x1 - 1) / 2, (y0 + y1 - 1) / 2)``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class Detection:
    """One apple seen in an image. ``mask``, when given, covers the box (shape
    ``(y1 - y0, x1 - x0)``) and marks the apple's own pixels."""

    x0: int
    y0: int
    x1: int
    y1: int
    score: float  # 0..1
    mask: BoolArray | None = None

    @property
    def width_px(self) -> int:
        return self.x1 - self.x0

    @property
    def height_px(self) -> int:
        return self.y1 - self.y0

    @property
    def centre_px(self) -> tuple[float, float]:
        """(u, v) of the box centre."""
        return (self.x0 + self.x1 - 1) / 2.0, (self.y0 + self.y1 - 1) / 2.0

    def box(self) -> tuple[int, int, int, int]:
        return self.x0, self.y0, self.x1, self.y1


class Detector(ABC):
    """Finds apples in an RGB image (H, W, 3) uint8."""

    @abstractmethod
    def detect(self, rgb: npt.NDArray[np.uint8]) -> list[Detection]:
        """Apples in ``rgb``, best score first."""
