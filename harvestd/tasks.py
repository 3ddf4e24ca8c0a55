"""Background tasks with an owner: started with a name, ended by cancelling and awaiting them.

Every loop that runs beside the work (the supervisor, the feedback heartbeat, the systemd
watchdog, a serial link's heartbeat, the simulator's keep-alive) is an ``OwnedLoop`` or runs
under ``owned``, so none outlives what started it, and a loop that crashed is logged when it
is stopped rather than lost with its task.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Coroutine
from types import TracebackType
from typing import Any, ClassVar, Self

from harvestd.logs import get_logger

log = get_logger("harvestd.tasks")


async def stop_tasks(*tasks: asyncio.Task[Any]) -> None:
    """Cancel ``tasks`` and wait until each has ended. Their own cancellation ends here; a
    cancellation of the caller still propagates. A task that had failed is logged."""
    for task in tasks:
        task.cancel()
    results = await asyncio.gather(*tasks, return_exceptions=True)
    for task, result in zip(tasks, results, strict=True):
        if isinstance(result, Exception):
            log.error(
                "background task had failed",
                task=task.get_name(),
                error=f"{type(result).__name__}: {result}",
            )


@contextlib.asynccontextmanager
async def owned(work: Coroutine[Any, Any, None], name: str) -> AsyncIterator[asyncio.Task[None]]:
    """Run ``work`` as the task ``name`` for the body of the ``async with``, then stop it."""
    task = asyncio.create_task(work, name=name)
    try:
        yield task
    finally:
        await stop_tasks(task)


class OwnedLoop:
    """A loop (``run``) that runs as the task ``task_name`` while ``async with`` it lasts."""

    task_name: ClassVar[str]
    _task: asyncio.Task[None] | None = None

    async def run(self) -> None:
        raise NotImplementedError

    @property
    def running(self) -> bool:
        """Whether the loop runs now (started, and not ended, failed or stopped)."""
        return self._task is not None and not self._task.done()

    async def __aenter__(self) -> Self:
        self._task = asyncio.create_task(self.run(), name=self.task_name)
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        task, self._task = self._task, None
        if task is not None:
            await stop_tasks(task)
