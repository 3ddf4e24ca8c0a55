"""Background tasks with an owner: started with a name, ended by cancelling and awaiting them.

Every loop that runs beside the work (the supervisor, the feedback heartbeat, the systemd
watchdog, a serial link's supervisor and heartbeat, the simulator's keep-alive) is an
``OwnedLoop``, runs under ``owned``, or is started with ``start`` by an owner that stops it with
``stop_tasks`` when it closes, so none outlives what started it. A loop started by any of them
that crashes is logged the moment it ends; any other task that had failed is logged when it is
stopped. A task whose error is its result, raised to whoever waits on it (the tube watch's
sampler), is a ``TaskOwner``'s and is not logged.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Coroutine
from types import TracebackType
from typing import Any, ClassVar, Self, TypeVar

from harvestd.logs import get_logger

log = get_logger("harvestd.tasks")
T = TypeVar("T")


def _log_failure(task: asyncio.Task[Any]) -> None:
    exc = task.exception()
    error = f"{type(exc).__name__}: {exc}"
    log.error("background task had failed", task=task.get_name(), error=error, exc_info=exc)


def _report_crash(task: asyncio.Task[Any]) -> None:
    # A done callback: the loop's owner may not look at it until it is stopped, much later.
    if not task.cancelled() and task.exception() is not None:
        _log_failure(task)


def start(work: Coroutine[Any, Any, T], name: str) -> asyncio.Task[T]:
    """``work`` as the task ``name``, whose crash is logged as it happens."""
    task = asyncio.create_task(work, name=name)
    task.add_done_callback(_report_crash)
    return task


async def stop_tasks(*tasks: asyncio.Task[Any], report: bool = True) -> None:
    """Cancel ``tasks`` and wait until each has ended. Their own cancellation ends here; a
    cancellation of the caller still propagates. A task that had failed is logged, unless
    ``report`` is false (its crash was logged when it happened)."""
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    if report:
        for task in tasks:
            if not task.cancelled() and task.exception() is not None:
                _log_failure(task)


@contextlib.asynccontextmanager
async def owned(work: Coroutine[Any, Any, T], name: str) -> AsyncIterator[asyncio.Task[T]]:
    """Run ``work`` as the task ``name`` for the body of the ``async with``, then stop it."""
    task = start(work, name)
    try:
        yield task
    finally:
        await stop_tasks(task, report=False)


class TaskOwner:
    """Owns at most one task at a time (``_task``), stopped when its ``async with`` ends."""

    _task: asyncio.Task[Any] | None = None

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        task, self._task = self._task, None
        if task is not None:
            await stop_tasks(task, report=False)


class OwnedLoop(TaskOwner):
    """A loop (``run``) that runs as the task ``task_name`` while ``async with`` it lasts."""

    task_name: ClassVar[str]

    async def run(self) -> None:
        raise NotImplementedError

    @property
    def running(self) -> bool:
        """Whether the loop runs now (started, and not ended, failed or stopped)."""
        return self._task is not None and not self._task.done()

    async def __aenter__(self) -> Self:
        self._task = start(self.run(), self.task_name)
        return self
