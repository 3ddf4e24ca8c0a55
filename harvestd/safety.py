"""The safe state, reached from any fault path: no pulses, carriage holding, vacuum defined.

Every step is attempted even if an earlier one fails (a lost link must not keep the vacuum on),
each under its own time limit; failures are logged and returned, never raised.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable

import structlog

from harvestd.config import HarvestdConfig
from harvestd.drivers import Robot

log = structlog.get_logger(__name__)

_STEP_TIMEOUT_S = 0.5


async def make_safe(robot: Robot, config: HarvestdConfig) -> list[str]:
    """Stop the servos, hold the carriage and put the vacuum in its configured safe state.

    Returns the steps that failed, as messages.
    """
    on = config.pick.vacuum.safe_state == "on"
    steps: list[tuple[str, Callable[[], Awaitable[None]]]] = [
        ("servos.stop", robot.servos.stop),
        ("prismatic.hold", robot.prismatic.hold),
        ("vacuum.set", lambda: robot.vacuum.set(on)),
    ]
    failures: list[str] = []
    for name, step in steps:
        try:
            async with asyncio.timeout(_STEP_TIMEOUT_S):
                await step()
        except Exception as exc:  # every step must be tried, whatever the last one raised
            failures.append(f"{name}: {type(exc).__name__}: {exc}")
            log.error("safe_state_step_failed", step=name, error=str(exc))
    return failures
