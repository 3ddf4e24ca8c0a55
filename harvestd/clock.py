"""Running a coroutine on virtual time (the simulator's default) or on the wall clock.

Control code only ever awaits the running loop's clock (``loop.time()``, ``asyncio.sleep``), so
the same code runs in both. On virtual time the loop jumps to the next timer whenever nothing is
runnable: a harvest runs as fast as the CPU allows, and the same inputs give the same timeline.
"""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Coroutine
from typing import Any, TypeVar

T = TypeVar("T")


def new_loop(realtime: bool) -> asyncio.AbstractEventLoop:
    """A wall-clock loop, or a virtual-time loop starting at t = 0 s."""
    if realtime:
        return asyncio.new_event_loop()
    # Imported here: a command on the wall clock (``harvestd estop``) need not wait for it.
    import looptime

    # noop_cycles=0: advance time as soon as nothing is ready (no wall-clock grace cycles).
    return looptime.new_event_loop(start=0.0, noop_cycles=0)


def is_virtual(loop: asyncio.AbstractEventLoop) -> bool:
    """Whether ``loop`` runs on virtual time."""
    looptime = sys.modules.get("looptime")  # not imported: no loop of it exists
    return looptime is not None and isinstance(loop, looptime.LoopTimeEventLoop)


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
