"""Owned background tasks: a crash of an owned loop is logged as it happens, once; a task
stopped by ``stop_tasks`` alone is logged when it is stopped."""

from __future__ import annotations

import asyncio

import structlog

from harvestd.tasks import owned, stop_tasks


async def crash() -> None:
    await asyncio.sleep(0.01)
    raise ZeroDivisionError("tilt gain")


def errors(logs: list[dict[str, object]]) -> list[tuple[object, ...]]:
    return [(e["event"], e["task"], e["error"]) for e in logs if e["log_level"] == "error"]


async def test_an_owned_loop_that_crashes_is_logged_at_once_and_only_once() -> None:
    with structlog.testing.capture_logs() as logs:
        async with owned(crash(), "test-crash") as task:
            await asyncio.wait({task})
            at_once = errors(logs)
        after = errors(logs)
    assert at_once == [("background task had failed", "test-crash", "ZeroDivisionError: tilt gain")]
    assert after == at_once
    assert isinstance(logs[0]["exc_info"], ZeroDivisionError)  # with its traceback


async def test_a_task_stop_tasks_alone_owns_is_logged_when_stopped() -> None:
    with structlog.testing.capture_logs() as logs:
        task = asyncio.create_task(crash(), name="test-plain")
        await asyncio.wait({task})
        before = errors(logs)
        await stop_tasks(task)
    assert before == []
    assert errors(logs) == [
        ("background task had failed", "test-plain", "ZeroDivisionError: tilt gain")
    ]


async def test_a_loop_stopped_while_running_logs_nothing() -> None:
    with structlog.testing.capture_logs() as logs:
        async with owned(asyncio.sleep(10.0), "test-sleep") as task:
            await asyncio.sleep(0)
        await stop_tasks(task)  # a second stop of a cancelled task
    assert task.cancelled()
    assert errors(logs) == []
