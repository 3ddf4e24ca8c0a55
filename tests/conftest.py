"""Every test must leave nothing running: no task, no thread, no open file descriptor.

The autouse fixture ``no_leaks`` compares the process before and after each test, with a short
grace for things that are already shutting down. Tasks are checked inside the test's own loop
for async tests (before pytest-asyncio closes it); for loops a test runs itself (``clock.run``),
every loop ``harvestd.clock`` makes is recorded and its tasks checked after the test (and
asyncio's "Task was destroyed but it is pending!" report is caught too).
"""

from __future__ import annotations

import asyncio
import gc
import inspect
import logging
import os
import threading
import time
from collections.abc import AsyncIterator, Iterator

import pytest

from harvestd import clock

GRACE_S = 1.0


def _process_helper_fds() -> set[str]:
    """Descriptors of multiprocessing's process-wide helpers (the forkserver and the resource
    tracker): started by the first worker pool and kept for the life of the process, by design."""
    import multiprocessing.forkserver as forkserver
    import multiprocessing.resource_tracker as resource_tracker

    held = (
        getattr(forkserver._forkserver, "_forkserver_alive_fd", None),
        getattr(resource_tracker._resource_tracker, "_fd", None),
    )
    return {str(fd) for fd in held if fd is not None}


def _open_fds() -> dict[str, str]:
    out: dict[str, str] = {}
    for fd in os.listdir("/proc/self/fd"):
        try:
            out[fd] = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:  # closed between listdir and readlink (the listdir's own fd)
            continue
    return out


class _AsyncioErrors(logging.Handler):
    """Collects asyncio's reports of tasks destroyed while still pending."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        message = record.getMessage()
        if "destroyed but it is pending" in message:
            self.messages.append(message)


@pytest.fixture
async def _no_task_leaks() -> AsyncIterator[None]:
    yield
    me = asyncio.current_task()
    deadline = asyncio.get_running_loop().time() + GRACE_S
    while True:
        left = [t for t in asyncio.all_tasks() if t is not me and not t.done()]
        if not left or asyncio.get_running_loop().time() > deadline:
            break
        await asyncio.sleep(0.01)
    if left:
        names = ", ".join(sorted(t.get_name() for t in left))
        for task in left:
            task.cancel()
        pytest.fail(f"test left {len(left)} task(s) running: {names}")


@pytest.fixture(autouse=True)
def no_leaks(request: pytest.FixtureRequest) -> Iterator[None]:
    if inspect.iscoroutinefunction(getattr(request.node, "function", None)):
        # This brings up the test's loop first: pytest-asyncio closes it after this fixture's
        # teardown, so its own descriptors belong to the baseline.
        request.getfixturevalue("_no_task_leaks")
    else:
        # A sync test has no loop. Saying so stops looptime's plugin from making one on the
        # policy (``get_event_loop()``) that nobody would close.
        asyncio.set_event_loop(None)
    threads_before = set(threading.enumerate())
    fds_before = _open_fds()
    errors = _AsyncioErrors()
    asyncio_log = logging.getLogger("asyncio")
    asyncio_log.addHandler(errors)
    loops: list[asyncio.AbstractEventLoop] = []
    make_loop = clock.new_loop

    def recording_loop(realtime: bool) -> asyncio.AbstractEventLoop:
        loop = make_loop(realtime)
        loops.append(loop)
        return loop

    try:
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(clock, "new_loop", recording_loop)
            yield
    finally:
        asyncio_log.removeHandler(errors)
    orphans = [t for loop in loops for t in asyncio.all_tasks(loop) if not t.done()]
    grace = request.node.get_closest_marker("leak_grace")
    deadline = time.monotonic() + (grace.args[0] if grace is not None else GRACE_S)
    while True:
        gc.collect()
        threads = [t for t in threading.enumerate() if t not in threads_before and t.is_alive()]
        fds = {
            fd: target
            for fd, target in _open_fds().items()
            if fds_before.get(fd) != target
            and not target.startswith("/proc/")
            and fd not in _process_helper_fds()
        }
        if not (threads or fds) or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    problems = []
    if orphans:
        problems.append(
            "tasks pending in a closed loop: " + ", ".join(t.get_name() for t in orphans)
        )
    if threads:
        problems.append("threads: " + ", ".join(sorted(t.name for t in threads)))
    if fds:
        problems.append("open files: " + ", ".join(f"{fd} -> {t}" for fd, t in sorted(fds.items())))
    if errors.messages:
        problems.append("asyncio: " + "; ".join(errors.messages))
    if problems:
        pytest.fail("test left resources behind: " + " | ".join(problems))
