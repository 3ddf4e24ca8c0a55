"""Where a simulated axis comes to rest: a copy of it played out, substep by substep, until it
is still. Truth for the figures (the tube's true position once the arm stops), never used by
the robot's code."""

from __future__ import annotations

import math
from collections.abc import Callable

CHUNK = 50  # substeps between two looks at whether the copy is still


def play_out(
    step: Callable[[int, float], None], still: Callable[[], bool], dt: float, horizon_s: float
) -> None:
    """Run ``step(n, dt)`` in chunks of ``CHUNK`` substeps of ``dt`` seconds until ``still()``,
    for at most ``horizon_s`` of simulated time (an axis under a fault may never be still)."""
    for _ in range(math.ceil(horizon_s / (CHUNK * dt))):
        if still():
            return
        step(CHUNK, dt)
