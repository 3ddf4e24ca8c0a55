"""Running a coroutine on virtual time (the simulator's default) or on the wall clock.

Control code only ever awaits the running loop's clock (``loop.time()``, ``asyncio.sleep``), so
the same code runs in both. On virtual time the loop jumps to the next timer whenever nothing is
runnable: a harvest runs as fast as the CPU allows, and the same inputs give the same timeline.
"""

from __future__ import annotations

import asyncio
import selectors
import sys
from collections.abc import Callable, Coroutine
from concurrent.futures import Executor
from typing import Any, TypeVar, TypeVarTuple

T = TypeVar("T")
Ts = TypeVarTuple("Ts")

# The virtual clock counts whole microseconds: a sum of timer delays never drifts in floating
# point, and timelines are those of looptime (the library the simulator ran on before).
_TICKS_PER_S = 1_000_000


class _JumpingSelector(selectors.DefaultSelector):
    """The virtual-time loop's selector, and its clock (``now_ticks``, microseconds).

    Real descriptors are still polled on every turn (a socket between two tasks, a thread's
    ``call_soon_threadsafe``). When nothing is ready and a timer is due later, the clock jumps to
    it, unless work handed to an executor is still out: a thread's work takes wall time, so the
    loop then waits for it on the wall clock, up to the timer, and the clock moves only if
    nothing arrived meanwhile. With no timer at all, the loop waits for I/O."""

    def __init__(self, timer_due_now: Callable[[], bool]) -> None:
        super().__init__()
        self.now_ticks = 0
        self.jobs_out = 0  # executor jobs not yet done
        self._timer_due_now = timer_due_now
        # looptime first gave every jump one turn that polled I/O and did not move the clock;
        # only a timer due within the clock's resolution ran in it, and the next jump then came
        # without one. That turn is taken here only when it runs such a timer, so that the
        # timelines stay looptime's.
        self._idle_turn_taken = False

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        ready = super().select(0)
        if ready:
            self._idle_turn_taken = False
            return ready
        if timeout == 0:
            return ready
        if timeout is None or self.jobs_out:
            self._idle_turn_taken = False
            ready = super().select(timeout)
            if ready or timeout is None:
                return ready
        elif not self._idle_turn_taken and self._timer_due_now():
            self._idle_turn_taken = True
            return ready
        self._idle_turn_taken = False
        step = round(timeout * _TICKS_PER_S)
        if timeout < 1.0 / _TICKS_PER_S:
            step += 1  # a delay shorter than a tick still moves the clock past its timer
        self.now_ticks += step
        return ready


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """An event loop on virtual time starting at t = 0 s (``_JumpingSelector`` moves it)."""

    def __init__(self) -> None:
        self._clock = _JumpingSelector(self._timer_due_now)
        super().__init__(self._clock)

    def time(self) -> float:
        return self._clock.now_ticks / _TICKS_PER_S

    def run_in_executor(
        self, executor: Executor | None, func: Callable[[*Ts], T], *args: *Ts
    ) -> asyncio.Future[T]:
        future = super().run_in_executor(executor, func, *args)
        self._clock.jobs_out += 1
        future.add_done_callback(self._job_done)
        return future

    def _job_done(self, _: asyncio.Future[Any]) -> None:
        self._clock.jobs_out -= 1

    def _timer_due_now(self) -> bool:
        """Whether the next timer is due at the present time by asyncio's own test in
        ``_run_once`` (before the present plus the clock's resolution)."""
        scheduled: list[asyncio.TimerHandle] = self._scheduled  # type: ignore[attr-defined]
        resolution: float = self._clock_resolution  # type: ignore[attr-defined]
        return bool(scheduled) and scheduled[0].when() < self.time() + resolution


def new_loop(realtime: bool) -> asyncio.AbstractEventLoop:
    """A wall-clock loop, or a virtual-time loop starting at t = 0 s."""
    return asyncio.new_event_loop() if realtime else VirtualTimeLoop()


def is_virtual(loop: asyncio.AbstractEventLoop) -> bool:
    """Whether ``loop`` is a virtual-time loop: a ``VirtualTimeLoop``, or one of looptime's (the
    test suite's loops, under its pytest plugin, whether or not a test has it compact their
    time). The simulator takes its virtual-time paths on these: renders and perception inline
    and charged a modeled time, no timerfd, the seeded wake-up lateness."""
    if isinstance(loop, VirtualTimeLoop):
        return True
    looptime = sys.modules.get("looptime")  # not imported: no loop of it exists
    return looptime is not None and isinstance(loop, looptime.LoopTimeEventLoop)


def time_jumps(loop: asyncio.AbstractEventLoop) -> bool:
    """Whether ``loop``'s clock jumps ahead of the wall clock: a ``VirtualTimeLoop``'s always, a
    looptime loop's while its plugin compacts its time (``pytest.mark.looptime``). A backend
    paced by the wall clock (a serial port, the simulated AVR) refuses such a loop."""
    return isinstance(loop, VirtualTimeLoop) or bool(getattr(loop, "looptime_on", False))


def run(main: Coroutine[Any, Any, T], *, realtime: bool) -> T:
    """Run ``main`` to completion on a fresh loop, then close the loop. The loop is not made the
    thread's current loop, so whatever loop a caller (or a test runner) had stays untouched."""
    loop = new_loop(realtime)
    try:
        return loop.run_until_complete(main)
    finally:
        try:
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.run_until_complete(loop.shutdown_default_executor())
        finally:
            loop.close()
