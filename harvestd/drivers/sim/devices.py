"""The simulated robot's devices: the driver interfaces, on the world's firmware API.

The interfaces' public methods check, clamp and convert every command
(``harvestd.drivers.interfaces``); the hooks here only talk to the plant's boards. Each call
first advances the world to the running loop's time. Commands reach the board
``sim.link.command_latency_s`` later, plus with ``sim.disturbances.link_jitter`` a seeded
spread up to ``command_latency_spread_s``, never before the command written ahead of them on
the same line (they are written and the call returns, as on a serial line); readings are
sampled now and returned ``sim.link.read_latency_s`` later, stamped with their sampling time.
While a pulse-board device is open, its ``HostLink`` keeps the line alive with the serial
host's own ``KeepAlive`` (a PING when nothing else was written for
``drivers.link.heartbeat_ms``), so an idle healthy link never trips the board's watchdog (one
``HostLink`` per line: pass the same one to the servos, the carriage and the vacuum).

Under a ``link-loss`` fault on its board a call waits the serial host's whole ``ReplyBudget``
(``drivers.link.reply_timeout_ms`` times ``1 + retries``) and raises ``LinkLost``; nothing
reaches the board (its watchdog then makes it safe). ``close()`` sends the safe state and never
raises.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from typing import TypeVar

from harvestd.config import HarvestdConfig
from harvestd.drivers.interfaces import (
    CounterReading,
    Platform,
    PositionReading,
    PressureReading,
    PrismaticAxis,
    PulseCounter,
    RevoluteServos,
    Vacuum,
)
from harvestd.drivers.linkpolicy import KeepAlive, ReplyBudget
from harvestd.drivers.sim.world import World
from harvestd.tasks import start, stop_tasks

T = TypeVar("T")


class HostLink:
    """The host's side of the serial line to the pulse board, shared by the devices on it:
    it remembers when the host last wrote, and keeps the line alive while any device is open."""

    def __init__(self, world: World, config: HarvestdConfig) -> None:
        self._world = world
        link = config.sim.link
        self._latency_s = link.command_latency_s
        self._spread_s = (
            link.command_latency_spread_s if config.sim.disturbances.on("link_jitter") else 0.0
        )
        self._rng = world.rng_for("link.pulse")
        self._last_acts_s = -math.inf  # when the latest command written acts at the board
        self.keepalive = KeepAlive("sim pulse board", config.drivers.link, self._ping)
        self._users = 0
        self._task: asyncio.Task[None] | None = None

    @property
    def last_sent_s(self) -> float:
        return self.keepalive.last_sent_s

    def send(self, now: float, action: Callable[[], None]) -> None:
        """Write a frame at ``now``: it acts at the board after the link latency (and its
        seeded spread), in the order written."""
        self.keepalive.sent(now)
        acts = now + self._latency_s
        if self._spread_s > 0.0:
            acts += self._spread_s * float(self._rng.random())
        acts = max(acts, self._last_acts_s)
        self._last_acts_s = acts
        self._world.schedule(acts, action)

    def acquire(self) -> None:
        self._users += 1
        if self._task is None:
            self._task = start(self.keepalive.run(), "sim-pulse-board-keepalive")

    async def release(self) -> None:
        self._users -= 1
        if self._users > 0 or self._task is None:
            return
        task, self._task = self._task, None
        await stop_tasks(task, report=False)  # a crash was logged as it happened

    async def _ping(self) -> None:
        now = asyncio.get_running_loop().time()
        world = self._world
        world.advance_to(now)
        if not world.faults.link_lost("pulse"):  # else the write goes nowhere
            self.send(now, world.pulse_board.ping)


class _SimPort:
    """A device's end of its board's line: the clock, the link fault, the latencies."""

    def __init__(
        self, device: str, board: str, world: World, config: HarvestdConfig, host: HostLink
    ) -> None:
        self.device = device
        self.board = board
        self.world = world
        self.host = host
        self.budget = ReplyBudget.of(config.drivers.link)
        self.latency_s = config.sim.link.command_latency_s
        self.read_latency_s = config.sim.link.read_latency_s

    def now(self) -> float:
        now = asyncio.get_running_loop().time()
        self.world.advance_to(now)
        return now

    async def link(self, board: str | None = None) -> float:
        """Advance the world; the time the request got through to ``board`` (by default the
        device's own). As on the serial link, each attempt that finds the link cut waits out
        its reply timeout and the next is sent; ``LinkLost`` when every attempt did."""
        board = self.board if board is None else board
        for _ in range(self.budget.attempts):
            now = self.now()
            if not self.world.faults.link_lost(board):
                return now
            await asyncio.sleep(self.budget.timeout_s)
        raise self.budget.lost(f"{board} board", f"the {self.device}'s request")

    async def send(self, action: Callable[[], None]) -> None:
        """Write a command to the board (it acts after the link latency)."""
        now = await self.link()
        self.host.send(now, action)

    async def sample(self, read: Callable[[], T]) -> tuple[T, float]:
        """``read()`` from the board now, and its stamp, after the reply's trip back."""
        stamp = await self.link()
        value = read()
        if self.read_latency_s > 0.0:
            await asyncio.sleep(self.read_latency_s)
        return value, stamp

    async def open(self, keepalive: bool) -> None:
        await self.link()
        if keepalive:
            self.host.acquire()

    async def close(self, safe: Callable[[], None] | None, keepalive: bool) -> None:
        if safe is not None:
            now = self.now()
            if not self.world.faults.link_lost(self.board):
                self.host.send(now, safe)
        if keepalive:
            await self.host.release()


def _pulse_port(
    device: str, world: World, config: HarvestdConfig, link: HostLink | None
) -> _SimPort:
    """A port on the pulse board's line: ``link`` if it is shared, else a line of its own."""
    return _SimPort(
        device, "pulse", world, config, link if link is not None else HostLink(world, config)
    )


class SimServos(RevoluteServos):
    """Pan and tilt: step pulses/s and counts to the pulse board."""

    def __init__(self, world: World, config: HarvestdConfig, link: HostLink | None = None) -> None:
        super().__init__(config.arm)
        self._world = world
        self._port = _pulse_port(self.name, world, config, link)

    async def _open(self) -> None:
        await self._port.open(keepalive=True)

    async def _close(self) -> None:
        await self._port.close(self._world.pulse_board.stop_pulses, keepalive=True)

    async def _set_velocity(self, pan_steps_s: int, tilt_steps_s: int) -> None:
        board = self._world.pulse_board
        await self._port.send(lambda: board.set_step_rates(pan_steps_s, tilt_steps_s))

    async def _stop(self) -> None:
        await self._port.send(self._world.pulse_board.stop_pulses)

    async def _move_to(self, pan_counts: int, tilt_counts: int) -> None:
        """Targets are from the counter's zero: the pulse board's register is offset from the
        counter by what it generated since the counter was zeroed, so the host asks both."""
        now = await self._port.link()
        await self._port.link("counter")
        world = self._world
        reg_pan, reg_tilt = world.pulse_board.position_counts()
        cnt_pan, cnt_tilt = world.counter_board.read_counts()
        pan = reg_pan + pan_counts - cnt_pan
        tilt = reg_tilt + tilt_counts - cnt_tilt
        self._port.host.send(now, lambda: world.pulse_board.move_to_counts(pan, tilt))


class SimCounter(PulseCounter):
    """The Teensy's step counts."""

    def __init__(self, world: World, config: HarvestdConfig) -> None:
        self._world = world
        self._port = _SimPort(self.name, "counter", world, config, HostLink(world, config))

    async def _open(self) -> None:
        await self._port.open(keepalive=False)

    async def _close(self) -> None:
        await self._port.close(None, keepalive=False)

    async def _read(self) -> CounterReading:
        (pan, tilt), stamp = await self._port.sample(self._world.counter_board.read_counts)
        return CounterReading(pan, tilt, stamp)

    async def _zero(self) -> None:
        """Acknowledged: the counts read zero once this returns."""
        now = await self._port.link()
        world = self._world
        acts_s = world.acts_at(now + self._port.latency_s)
        world.schedule(acts_s, world.counter_board.zero_counts)
        # Until the plant has reached the zero's substep (a late wake-up may pass it, never
        # fall short of it), then the plant is brought there so the zero has acted.
        await asyncio.sleep(acts_s - asyncio.get_running_loop().time())
        world.advance_to(asyncio.get_running_loop().time())


class SimPrismatic(PrismaticAxis):
    """The carriage: S2 set-point, raw valve volts, hold; the BTL6 when fitted."""

    def __init__(self, world: World, config: HarvestdConfig, link: HostLink | None = None) -> None:
        super().__init__(config.arm.prismatic)
        self._world = world
        self._port = _pulse_port(self.name, world, config, link)

    async def _open(self) -> None:
        await self._port.open(keepalive=True)

    async def _close(self) -> None:
        await self._port.close(self._world.pulse_board.valve_hold, keepalive=True)

    async def _set_target(self, position_m: float) -> None:
        board = self._world.pulse_board
        await self._port.send(lambda: board.set_valve_setpoint(position_m))

    async def _set_valve(self, volts: float) -> None:
        board = self._world.pulse_board
        await self._port.send(lambda: board.set_valve_volts(volts))

    async def _hold(self) -> None:
        await self._port.send(self._world.pulse_board.valve_hold)

    async def _read_position(self) -> PositionReading:
        position, stamp = await self._port.sample(self._world.pulse_board.read_transducer_m)
        return PositionReading(position, stamp)


class SimVacuum(Vacuum):
    """The vacuum relay and the pressure sensor at the tube."""

    def __init__(self, world: World, config: HarvestdConfig, link: HostLink | None = None) -> None:
        super().__init__(config.pick.vacuum)
        self._world = world
        self._port = _pulse_port(self.name, world, config, link)

    async def _open(self) -> None:
        await self._port.open(keepalive=True)

    async def _close(self) -> None:
        on, board = self.safe_on, self._world.pulse_board
        await self._port.close(lambda: board.set_vacuum(on), keepalive=True)

    async def _set(self, on: bool) -> None:
        board = self._world.pulse_board
        await self._port.send(lambda: board.set_vacuum(on))

    async def _read_pressure(self) -> PressureReading:
        kpa, stamp = await self._port.sample(self._world.pulse_board.read_vacuum_kpa)
        return PressureReading(kpa, stamp)


class SimPlatform(Platform):
    """The vehicle: moving on takes ``sim.platform_move_s``, then a new tree section is there."""

    def __init__(self, world: World, config: HarvestdConfig) -> None:
        self._world = world
        self._move_s = config.sim.platform_move_s

    async def _open(self) -> None:
        pass

    async def _close(self) -> None:
        pass

    async def _advance(self) -> None:
        await asyncio.sleep(self._move_s)
        self._world.advance_to(asyncio.get_running_loop().time())
        self._world.next_tree()
