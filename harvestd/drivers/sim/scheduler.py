"""The simulated OS scheduler: on virtual time, every timer wakes its task a little late.

On the wall clock a task sleeping until a deadline wakes after it: the kernel's wake-up path,
the timer's slack, another task holding the CPU (docs/performance.md, ``loop_timing``). On
virtual time the clock jumps exactly to the deadline, so a control loop would never be late and
open-loop integration would be perfect. ``WakeJitter`` puts the lateness back: installed on a
virtual-time loop, it delays every timer the loop is given (``call_at``, which ``call_later``,
``asyncio.sleep`` and timeouts go through) by a seeded draw. The control code
(``control/loop.py``) is unaware of it: its ticks simply wake late, as on the robot, and its
``LoopStats`` show it.

Lateness, seconds: ``floor_s`` + Exp(mean ``mean_s``), plus with probability
``spike_probability`` a spike uniform in [0, ``spike_max_s``) (``sim.scheduler``). One draw per
timer, from the generator given (the world's ``rng_for("scheduler")``): the same calls in the
same order give the same lateness.
"""

from __future__ import annotations

import asyncio
import contextvars
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from harvestd import clock
from harvestd.config.sim import SchedulerSimConfig


def lateness_s(config: SchedulerSimConfig, rng: np.random.Generator) -> float:
    """One wake-up's lateness (s), drawn from ``config``'s distribution."""
    late = config.floor_s
    if config.mean_s > 0.0:
        late += float(rng.exponential(config.mean_s))
    if config.spike_probability > 0.0 and float(rng.random()) < config.spike_probability:
        late += config.spike_max_s * float(rng.random())
    return late


class WakeJitter:
    """Seeded wake-up lateness for the timers of one virtual-time loop."""

    def __init__(self, config: SchedulerSimConfig, rng: np.random.Generator) -> None:
        self._config = config
        self._rng = rng
        self.wakeups = 0  # timers delayed so far

    def draw(self) -> float:
        """The next timer's lateness (s)."""
        self.wakeups += 1
        return lateness_s(self._config, self._rng)

    @contextmanager
    def installed(self, loop: asyncio.AbstractEventLoop) -> Iterator[None]:
        """Delay ``loop``'s timers while inside. ``ValueError`` for a wall-clock loop (its
        timers are late already). A loop that another ``WakeJitter`` already delays (a second
        simulated robot on it) keeps that one: its timers are not delayed twice."""
        if not clock.is_virtual(loop):
            raise ValueError("wake-up jitter is for a virtual-time loop only")
        if "call_at" in vars(loop):
            yield
            return
        original: Callable[..., asyncio.TimerHandle] = loop.call_at

        def call_at(
            when: float,
            callback: Callable[..., object],
            *args: Any,
            context: contextvars.Context | None = None,
        ) -> asyncio.TimerHandle:
            return original(when + self.draw(), callback, *args, context=context)

        setattr(loop, "call_at", call_at)  # noqa: B010 (an instance attribute shadows the method)
        try:
            yield
        finally:
            delattr(loop, "call_at")
