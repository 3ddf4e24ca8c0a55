"""The campaign's progress bar on the terminal: runs finished of those to compute, the rate
and the time left. Drawn in place on a TTY; elsewhere (a log, a pipe) nothing is written."""

from __future__ import annotations

import sys
import time
from typing import TextIO

_WIDTH = 30


def _duration(seconds: float) -> str:
    seconds = max(0, round(seconds))
    return f"{seconds // 60}m{seconds % 60:02d}s"


class ProgressBar:
    """A ``Progress`` callable: ``bar(done, total)``."""

    def __init__(self, stream: TextIO | None = None, *, force: bool = False) -> None:
        self._stream = stream if stream is not None else sys.stderr
        self._on = force or self._stream.isatty()
        self._start = time.perf_counter()

    def line(self, done: int, total: int, elapsed_s: float) -> str:
        """The bar's text after ``elapsed_s`` seconds."""
        filled = _WIDTH * done // total if total else _WIDTH
        text = f"campaign [{'#' * filled}{'.' * (_WIDTH - filled)}] {done}/{total} runs"
        if done:
            per_min = 60.0 * done / max(elapsed_s, 1e-9)
            left = (total - done) * elapsed_s / done
            text += f", {per_min:.1f} runs/min, {_duration(left)} left"
        return text

    def __call__(self, done: int, total: int) -> None:
        if not self._on:
            return
        text = self.line(done, total, time.perf_counter() - self._start)
        self._stream.write(f"\r{text}\x1b[K" + ("\n" if done >= total else ""))
        self._stream.flush()
