"""The timed control loop: ticks on deadlines (``due += period``), never on a drifting sleep.

The same code runs on virtual time (the simulator) and on the wall clock. On a real-time Linux
loop the wake-up comes from a ``timerfd`` armed at the absolute deadline, because the selector's
timeout is rounded to whole milliseconds (on 2 cores: p99 ~0.9 ms with sleep, ~0.2 ms with timerfd).
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import math
import os
import sys
from dataclasses import dataclass, field
from types import TracebackType
from typing import Self

from harvestd import clock
from harvestd.errors import Fault, FaultKind

STATS_CAPACITY = 200_000  # ticks kept for percentiles by default (1000 s at 200 Hz)


@dataclass(slots=True)
class LoopCounts:
    """Ticks and overruns summed over many loops (every move of a session, for its metrics),
    counted as they happen: a loop a fault cuts short is counted too."""

    ticks: int = 0
    overruns: int = 0


@dataclass(slots=True)
class LoopStats:
    """Per-tick timing: lateness of each wake-up after its deadline, and compute time, seconds.

    Counts cover every tick; the samples only the first ``capacity`` (0: none kept)."""

    capacity: int = STATS_CAPACITY
    ticks: int = 0
    overruns: int = 0
    worst_overrun_run: int = 0
    lateness_s: list[float] = field(default_factory=list)
    compute_s: list[float] = field(default_factory=list)

    def _keep(self, bucket: list[float], value: float) -> None:
        if len(bucket) < self.capacity:
            bucket.append(value)

    def summary(self) -> dict[str, float]:
        """p50/p99/max of the period error and of the compute time, in milliseconds."""

        def pct(values: list[float], q: float) -> float:
            if not values:
                return 0.0
            ordered = sorted(values)
            return ordered[min(len(ordered) - 1, math.ceil(q * len(ordered)) - 1)] * 1e3

        return {
            "ticks": float(self.ticks),
            "overruns": float(self.overruns),
            "worst_overrun_run": float(self.worst_overrun_run),
            "period_error_p50_ms": pct(self.lateness_s, 0.50),
            "period_error_p99_ms": pct(self.lateness_s, 0.99),
            "period_error_max_ms": max(self.lateness_s, default=0.0) * 1e3,
            "compute_p50_ms": pct(self.compute_s, 0.50),
            "compute_p99_ms": pct(self.compute_s, 0.99),
            "compute_max_ms": max(self.compute_s, default=0.0) * 1e3,
        }


class _Timerfd:
    """A CLOCK_MONOTONIC timerfd armed at absolute deadlines (the clock of ``loop.time()``)."""

    _CLOCK_MONOTONIC = 1
    _TFD_TIMER_ABSTIME = 1
    _TFD_NONBLOCK = 0o4000
    _TFD_CLOEXEC = 0o2000000

    class _Itimerspec(ctypes.Structure):
        _fields_ = (("it_interval", ctypes.c_long * 2), ("it_value", ctypes.c_long * 2))

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        self._settime = libc.timerfd_settime
        fd = libc.timerfd_create(self._CLOCK_MONOTONIC, self._TFD_NONBLOCK | self._TFD_CLOEXEC)
        if fd < 0:
            raise OSError(ctypes.get_errno(), "timerfd_create failed")
        self.fd: int = fd
        self._loop = loop
        self._waiter: asyncio.Future[None] | None = None
        loop.add_reader(fd, self._on_expiry)

    def _on_expiry(self) -> None:
        try:
            os.read(self.fd, 8)
        except BlockingIOError:
            return
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    async def sleep_until(self, deadline_s: float) -> None:
        sec = int(deadline_s)
        spec = self._Itimerspec()
        spec.it_value[0] = sec
        spec.it_value[1] = max(1, int((deadline_s - sec) * 1e9))
        if self._settime(self.fd, self._TFD_TIMER_ABSTIME, ctypes.byref(spec), None) != 0:
            raise OSError(ctypes.get_errno(), "timerfd_settime failed")
        self._waiter = self._loop.create_future()
        try:
            await self._waiter
        finally:
            self._waiter = None

    def close(self) -> None:
        self._loop.remove_reader(self.fd)
        os.close(self.fd)


@dataclass(frozen=True, slots=True)
class Tick:
    """One control tick: its index, its deadline and when it really woke (loop clock, s)."""

    index: int
    due_s: float
    now_s: float


class Ticker:
    """Deadline ticker. ``await ticker.next()`` returns at the next deadline.

    A deadline already past when ``next()`` is called is an overrun: it is counted, the missed
    deadlines are skipped so the grid keeps its phase, and more than ``max_overruns_in_row`` in a
    row raise the fault ``overrun``. Use as ``async with Ticker(...) as ticker``. ``stats``
    keeps the timing of up to ``timing_samples`` ticks (0: counts only, for a loop nobody
    profiles); ``counts``, when given, sums ticks and overruns across tickers.
    """

    def __init__(
        self,
        period_s: float,
        max_overruns_in_row: int,
        *,
        timerfd: bool | None = None,
        timing_samples: int = STATS_CAPACITY,
        counts: LoopCounts | None = None,
    ):
        if period_s <= 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        if timing_samples < 0:
            raise ValueError(f"timing_samples must be >= 0, got {timing_samples}")
        self.period_s = period_s
        self.max_overruns_in_row = max_overruns_in_row
        self.stats = LoopStats(capacity=timing_samples)
        self.counts = counts if counts is not None else LoopCounts()
        self._want_timerfd = timerfd
        self._timer: _Timerfd | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._due = 0.0
        self._index = 0
        self._overruns_in_row = 0
        self._woke = 0.0

    async def __aenter__(self) -> Self:
        loop = asyncio.get_running_loop()
        self._loop = loop
        use_timerfd = self._want_timerfd
        if use_timerfd is None:
            use_timerfd = sys.platform == "linux" and not clock.is_virtual(loop)
        if use_timerfd:
            self._timer = _Timerfd(loop)
        self._due = loop.time()
        self._woke = self._due
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._timer is not None:
            self._timer.close()
            self._timer = None

    @property
    def uses_timerfd(self) -> bool:
        return self._timer is not None

    async def next(self) -> Tick:
        loop = self._loop
        if loop is None:
            raise RuntimeError("Ticker used outside 'async with'")
        now = loop.time()
        if self._index > 0:
            self.stats._keep(self.stats.compute_s, now - self._woke)
        self._due += self.period_s
        if now > self._due:
            missed = math.floor((now - self._due) / self.period_s) + 1
            self.stats.overruns += 1
            self.counts.overruns += 1
            self._overruns_in_row += 1
            self.stats.worst_overrun_run = max(self.stats.worst_overrun_run, self._overruns_in_row)
            if self._overruns_in_row > self.max_overruns_in_row:
                raise Fault(
                    FaultKind.OVERRUN,
                    f"control loop missed {self._overruns_in_row} deadlines in a row "
                    f"(period {self.period_s * 1e3:.2f} ms)",
                )
            self._due += missed * self.period_s
        else:
            self._overruns_in_row = 0
        if self._timer is not None:
            await self._timer.sleep_until(self._due)
        else:
            await asyncio.sleep(self._due - now)
        self._woke = loop.time()
        self.stats.ticks += 1
        self.counts.ticks += 1
        self.stats._keep(self.stats.lateness_s, max(0.0, self._woke - self._due))
        self._index += 1
        return Tick(self._index, self._due, self._woke)
