"""The simulated robot's devices: the driver interfaces, on the world's firmware API.

Each call first advances the world to the running loop's time. Commands reach the board
``sim.link.command_latency_s`` later (they are written and the call returns, as on a serial
line); readings are sampled now and returned ``sim.link.read_latency_s`` later, stamped with
their sampling time. While a pulse-board device is open, its ``HostLink`` sends a keepalive
when nothing else was written for ``drivers.link.heartbeat_ms``, as the serial host does, so
an idle healthy link never trips the board's watchdog (one ``HostLink`` per line: pass the
same one to the servos, the carriage and the vacuum).

Under a ``link-loss`` fault on its board a call waits the serial host's whole reply budget
(``drivers.link.reply_timeout_ms`` times ``1 + retries``) and raises ``LinkLost``; nothing
reaches the board (its watchdog then makes it safe). ``close()`` sends the safe state, never
raises, and is idempotent. Commands are clamped to the arm's limits as the serial devices clamp
them (``harvestd.drivers.limits``).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable

from harvestd.config import HarvestdConfig
from harvestd.drivers import limits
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
from harvestd.drivers.sim.world import World
from harvestd.errors import DriverError, LinkLost, NotFitted, SensorFault
from harvestd.tasks import stop_tasks

# A BTL6 reading this far outside the stroke is a sensor fault, not a position.
_TRANSDUCER_MARGIN_M = 0.01


class HostLink:
    """The host's side of the serial line to the pulse board, shared by the devices on it:
    it remembers when the host last wrote, and keeps the line alive while any device is open
    (a ``PING`` when nothing else was sent for ``drivers.link.heartbeat_ms``)."""

    def __init__(self, world: World, config: HarvestdConfig) -> None:
        self._world = world
        self._heartbeat_s = config.drivers.link.heartbeat_ms / 1000.0
        self._latency_s = config.sim.link.command_latency_s
        self.last_sent_s = -math.inf
        self._users = 0
        self._task: asyncio.Task[None] | None = None

    def send(self, now: float, action: Callable[[], None]) -> None:
        """Write a frame at ``now``: it acts at the board after the link latency."""
        self.last_sent_s = now
        self._world.schedule(now + self._latency_s, action)

    def acquire(self) -> None:
        self._users += 1
        if self._task is None:
            self._task = asyncio.create_task(self._keep_alive(), name="sim-pulse-board-keepalive")

    async def release(self) -> None:
        self._users -= 1
        if self._users > 0 or self._task is None:
            return
        task, self._task = self._task, None
        await stop_tasks(task)

    async def _keep_alive(self) -> None:
        loop = asyncio.get_running_loop()
        world = self._world
        while True:
            wait = self.last_sent_s + self._heartbeat_s - loop.time()
            if wait > 0.0:
                await asyncio.sleep(wait)
                continue
            now = loop.time()
            world.advance_to(now)
            if world.faults.link_lost("pulse"):
                self.last_sent_s = now  # the write goes nowhere; try again a beat later
            else:
                self.send(now, world.pulse_board.ping)


class _SimDevice:
    """Shared plumbing: the clock, the link, the safe state on close."""

    name: str
    _board: str = "pulse"

    def __init__(self, world: World, config: HarvestdConfig, link: HostLink | None = None) -> None:
        self._world = world
        self._config = config
        self._host = link if link is not None else HostLink(world, config)
        link_cfg = config.drivers.link
        self._reply_budget_s = link_cfg.reply_timeout_ms / 1000.0 * (1 + link_cfg.retries)
        self._latency_s = config.sim.link.command_latency_s
        self._read_latency_s = config.sim.link.read_latency_s
        self._opened = False
        self._keeps_alive = False

    def _now(self) -> float:
        now = asyncio.get_running_loop().time()
        self._world.advance_to(now)
        return now

    async def _link(self, board: str | None = None) -> float:
        """Advance the world; wait out the reply budget and raise if the link to ``board``
        (by default the device's own) is cut."""
        board = self._board if board is None else board
        now = self._now()
        if self._world.faults.link_lost(board):
            await asyncio.sleep(self._reply_budget_s)
            raise LinkLost(
                f"{self.name}: no reply from the {board} board within "
                f"{self._reply_budget_s * 1000.0:.0f} ms"
            )
        return now

    def _require_open(self) -> None:
        if not self._opened:
            raise DriverError(f"{self.name}: used before open() or after close()")

    async def _send(self, action: Callable[[], None]) -> None:
        """Write a command to the board (it acts after the link latency)."""
        self._require_open()
        now = await self._link()
        self._host.send(now, action)

    async def _reply(self) -> None:
        """The reply's trip back to the host."""
        if self._read_latency_s > 0.0:
            await asyncio.sleep(self._read_latency_s)

    async def _open_link(self, keepalive: bool) -> None:
        if self._opened:
            return
        await self._link()
        self._opened = True
        if keepalive:
            self._host.acquire()
            self._keeps_alive = True

    async def _close_link(self, safe: Callable[[], None] | None) -> None:
        if not self._opened:
            return
        self._opened = False
        if safe is not None:
            now = self._now()
            if not self._world.faults.link_lost(self._board):
                self._host.send(now, safe)
        if self._keeps_alive:
            self._keeps_alive = False
            await self._host.release()


class SimServos(_SimDevice, RevoluteServos):
    """Pan and tilt: rad/s at the joint -> step pulses/s with ``counts_per_rad``."""

    async def open(self) -> None:
        await self._open_link(keepalive=True)

    async def close(self) -> None:
        await self._close_link(self._world.pulse_board.stop_pulses)

    async def set_velocity(self, pan_rad_s: float, tilt_rad_s: float) -> None:
        arm = self._config.arm
        pan = limits.steps_per_s(pan_rad_s, arm.pan, arm.max_step_rate_hz)
        tilt = limits.steps_per_s(tilt_rad_s, arm.tilt, arm.max_step_rate_hz)
        board = self._world.pulse_board
        await self._send(lambda: board.set_step_rates(pan, tilt))

    async def stop(self) -> None:
        await self._send(self._world.pulse_board.stop_pulses)

    async def move_to(self, pan_rad: float, tilt_rad: float) -> None:
        """Targets are from the counter's zero: the pulse board's register is offset from the
        counter by what it generated since the counter was zeroed, so the host asks both."""
        self._require_open()
        now = await self._link()
        await self._link("counter")
        world, arm = self._world, self._config.arm
        reg_pan, reg_tilt = world.pulse_board.position_counts()
        cnt_pan, cnt_tilt = world.counter_board.read_counts()
        pan = reg_pan + limits.joint_counts(pan_rad, arm.pan) - cnt_pan
        tilt = reg_tilt + limits.joint_counts(tilt_rad, arm.tilt) - cnt_tilt
        self._host.send(now, lambda: world.pulse_board.move_to_counts(pan, tilt))


class SimCounter(_SimDevice, PulseCounter):
    """The Teensy's step counts."""

    _board = "counter"

    async def open(self) -> None:
        await self._open_link(keepalive=False)

    async def close(self) -> None:
        await self._close_link(None)

    async def read(self) -> CounterReading:
        self._require_open()
        stamp = await self._link()
        pan, tilt = self._world.counter_board.read_counts()
        await self._reply()
        return CounterReading(pan, tilt, stamp)

    async def zero(self) -> None:
        """Acknowledged: the counts read zero once this returns."""
        self._require_open()
        now = await self._link()
        self._world.schedule(now + self._latency_s, self._world.counter_board.zero_counts)
        await asyncio.sleep(self._latency_s)


class SimPrismatic(_SimDevice, PrismaticAxis):
    """The carriage: S2 set-point, raw valve volts, hold; the BTL6 when fitted."""

    async def open(self) -> None:
        await self._open_link(keepalive=True)

    async def close(self) -> None:
        await self._close_link(self._world.pulse_board.valve_hold)

    @property
    def has_transducer(self) -> bool:
        return self._config.arm.prismatic.transducer_fitted

    async def set_target(self, position_m: float) -> None:
        target = limits.carriage_target_m(position_m, self._config.arm.prismatic)
        board = self._world.pulse_board
        await self._send(lambda: board.set_valve_setpoint(target))

    async def set_valve(self, volts: float) -> None:
        command = limits.valve_volts(volts, self._config.arm.prismatic.pi)
        board = self._world.pulse_board
        await self._send(lambda: board.set_valve_volts(command))

    async def hold(self) -> None:
        await self._send(self._world.pulse_board.valve_hold)

    async def read_position(self) -> PositionReading:
        self._require_open()
        if not self.has_transducer:
            raise NotFitted("prismatic: no transducer fitted (arm.prismatic.transducer_fitted)")
        stamp = await self._link()
        position = self._world.pulse_board.read_transducer_m()
        await self._reply()
        arm = self._config.arm.prismatic
        if not arm.min_m - _TRANSDUCER_MARGIN_M <= position <= arm.max_m + _TRANSDUCER_MARGIN_M:
            raise SensorFault(
                f"prismatic: BTL6 reads {position:.4f} m, outside the stroke "
                f"[{arm.min_m}, {arm.max_m}] m"
            )
        return PositionReading(position, stamp)


class SimVacuum(_SimDevice, Vacuum):
    """The vacuum relay and the pressure sensor at the tube."""

    async def open(self) -> None:
        await self._open_link(keepalive=True)

    async def close(self) -> None:
        on = self._config.pick.vacuum.safe_state == "on"
        board = self._world.pulse_board
        await self._close_link(lambda: board.set_vacuum(on))

    @property
    def has_pressure_sensor(self) -> bool:
        return self._config.pick.vacuum.pressure_sensor_fitted

    async def set(self, on: bool) -> None:
        board = self._world.pulse_board
        await self._send(lambda: board.set_vacuum(on))

    async def read_pressure(self) -> PressureReading:
        self._require_open()
        if not self.has_pressure_sensor:
            raise NotFitted(
                "vacuum: no pressure sensor fitted (pick.vacuum.pressure_sensor_fitted)"
            )
        stamp = await self._link()
        kpa = self._world.pulse_board.read_vacuum_kpa()
        await self._reply()
        return PressureReading(kpa, stamp)


class SimPlatform(_SimDevice, Platform):
    """The vehicle: moving on takes ``sim.platform_move_s``, then a new tree section is there."""

    async def open(self) -> None:
        self._opened = True

    async def close(self) -> None:
        self._opened = False

    async def advance(self) -> None:
        self._require_open()
        await asyncio.sleep(self._config.sim.platform_move_s)
        self._now()
        self._world.next_tree()
