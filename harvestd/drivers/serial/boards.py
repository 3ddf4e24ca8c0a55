"""The devices on the two boards' links: servos, carriage valve and vacuum on the pulse board
(the Uno), the pulse counter on the counter board (the Teensy).

The interfaces' public methods check and clamp every command and convert joint units to steps
(``harvestd.drivers.interfaces``); the hooks here turn what they are given into frames (metres
and kPa to and from the millivolts on the wire). They do not open or close the links: the
backend does, around them.
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass

from harvestd.config import HarvestdConfig
from harvestd.drivers import limits, wire
from harvestd.drivers.interfaces import (
    CounterReading,
    PositionReading,
    PressureReading,
    PrismaticAxis,
    PulseCounter,
    RevoluteServos,
    Vacuum,
)
from harvestd.drivers.serial.link import SerialLink
from harvestd.errors import DriverError, EstopInput, SensorFault, ServoFault, WrongDevice

_ENABLE_BOTH = 0b11


def check_status(board: str, status: int) -> None:
    """``EstopInput`` if the status word reports the e-stop open, else ``ServoFault`` naming
    each servo fault line it reports."""
    flags = wire.Status(status)
    if flags & wire.Status.ESTOP:
        raise EstopInput(f"{board}: e-stop open")
    faults = [
        text
        for flag, text in (
            (wire.Status.PAN_FAULT, "pan servo fault line"),
            (wire.Status.TILT_FAULT, "tilt servo fault line"),
        )
        if flags & flag
    ]
    if faults:
        raise ServoFault(f"{board}: {', '.join(faults)}")


def require_features(link: SerialLink, needed: wire.Features, what: str) -> None:
    """``WrongDevice`` unless the board's firmware (from HELLO) has every feature in ``needed``."""
    hello = link.hello
    have = wire.Features(hello.features if hello is not None else 0)
    missing = needed & ~have
    if missing:
        raise WrongDevice(f"{link.name}: firmware lacks {missing!r}, needed for {what}")


@dataclass(frozen=True, slots=True)
class _Sample:
    message: wire.Message
    stamp_s: float


class _Stream:
    """A board's stream of one sample kind (``stream_hz`` > 0; 0 polls): started by the link's
    restore hook at every bring-up, stopped by ``stop()``; keeps the newest sample with its
    receive time (loop clock, s)."""

    def __init__(self, link: SerialLink, kind: type[wire.Message], stream_hz: float) -> None:
        self._link = link
        self._kind = kind
        self._period_us = round(1e6 / stream_hz) if stream_hz > 0 else 0
        self._stopped = False
        self._sample: _Sample | None = None
        # A sample is served while younger than two stream periods; older, the device polls.
        self.max_age_s = 2.0 / stream_hz if stream_hz > 0 else 0.0
        link.on_sample(self._on_sample)
        link.on_restore(self._restore)

    def _restore(self) -> list[wire.Message]:
        if not self._period_us or self._stopped:
            return []
        return [wire.Stream(self._period_us)]

    async def stop(self) -> None:
        """Stop the stream (best effort: a board that is gone has stopped it) and forget the
        last sample; from now on reads poll."""
        if self._period_us and not self._stopped:
            self._stopped = True
            with contextlib.suppress(DriverError):
                await self._link.request(wire.Stream(0), wire.Ack)
        self.clear()

    def _on_sample(self, message: wire.Message, stamp_s: float) -> None:
        if isinstance(message, self._kind):
            self._sample = _Sample(message, stamp_s)

    def get(self, now_s: float) -> _Sample | None:
        sample = self._sample
        if sample is None or now_s - sample.stamp_s > self.max_age_s:
            return None
        return sample

    def clear(self) -> None:
        self._sample = None


def _now() -> float:
    return asyncio.get_running_loop().time()


class PulseBoardInputs:
    """The pulse board's analog inputs (BTL6 and pressure), streamed or polled; shared by the
    carriage and the vacuum, which ``acquire`` it when they open and ``release`` it when they
    close: the last release stops the stream."""

    def __init__(self, link: SerialLink, stream_hz: float) -> None:
        self.link = link
        self._stream = _Stream(link, wire.AnalogSample, stream_hz)
        self._users = 0

    def acquire(self) -> None:
        self._users += 1

    async def release(self) -> None:
        self._users -= 1
        if self._users == 0:
            await self._stream.stop()

    async def read(self) -> tuple[wire.Analog, float]:
        """The newest ANALOG and its stamp (loop clock, s)."""
        sample = self._stream.get(_now())
        if sample is not None and isinstance(sample.message, wire.Analog):
            return sample.message, sample.stamp_s
        reply = await self.link.request(wire.ReadAnalog(), wire.Analog)
        return reply, _now()


class SerialServos(RevoluteServos):
    """Pan and tilt step pulses from the pulse board."""

    def __init__(self, link: SerialLink, config: HarvestdConfig, counter: SerialCounter) -> None:
        super().__init__(config.arm)
        self._link = link
        self._counter = counter
        self._enabled = False
        link.on_restore(self._restore)

    def _restore(self) -> list[wire.Message]:
        # A re-armed board must not resume the rates it had before its watchdog tripped.
        return [wire.SetRates(0, 0), wire.Enable(_ENABLE_BOTH)] if self._enabled else []

    async def _command(self, message: wire.Message) -> None:
        ack = await self._link.request(message, wire.Ack)
        check_status(self._link.name, ack.status)

    async def _open(self) -> None:
        require_features(self._link, wire.Features.STEP_PULSES, "the servos")
        hello = self._link.hello
        if hello is not None and hello.max_step_rate_sps < self._arm.max_step_rate_hz:
            raise WrongDevice(
                f"{self._link.name}: board makes at most {hello.max_step_rate_sps} steps/s, "
                f"arm.max_step_rate_hz is {self._arm.max_step_rate_hz:.0f}"
            )
        await self._command(wire.SetRates(0, 0))
        await self._command(wire.Enable(_ENABLE_BOTH))
        self._enabled = True

    async def _close(self) -> None:
        if not self._enabled:
            return
        self._enabled = False
        # Best effort: if the link is gone, the board's watchdog has stopped the pulses.
        with contextlib.suppress(DriverError):
            await self._link.request(wire.SetRates(0, 0), wire.Ack)
            await self._link.request(wire.Enable(0), wire.Ack)

    async def _set_velocity(self, pan_steps_s: int, tilt_steps_s: int) -> None:
        await self._command(wire.SetRates(pan_steps_s, tilt_steps_s))

    async def _stop(self) -> None:
        await self._command(wire.SetRates(0, 0))

    async def _move_to(self, pan_counts: int, tilt_counts: int) -> None:
        # The board steps to its own position register: align it with the counter's first.
        now = await self._counter.read()
        await self._command(wire.SetPosition(now.pan_counts, now.tilt_counts))
        await self._command(wire.MoveTo(pan_counts, tilt_counts, limits.move_rate_sps(self._arm)))


class SerialCounter(PulseCounter):
    """Step counts from the counter board, streamed (``stream_hz`` > 0) or polled."""

    def __init__(self, link: SerialLink, stream_hz: float) -> None:
        self._link = link
        self._stream = _Stream(link, wire.CountsSample, stream_hz)

    async def _open(self) -> None:
        # The stream was started by the restore hook when the link came up.
        require_features(self._link, wire.Features.COUNTS, "the pulse counter")

    async def _close(self) -> None:
        await self._stream.stop()

    async def _read(self) -> CounterReading:
        sample = self._stream.get(_now())
        if sample is not None and isinstance(sample.message, wire.Counts):
            counts, stamp = sample.message, sample.stamp_s
        else:
            counts = await self._link.request(wire.ReadCounts(), wire.Counts)
            stamp = _now()
        return CounterReading(counts.pan_counts, counts.tilt_counts, stamp)

    async def _zero(self) -> None:
        await self._link.request(wire.ZeroCounts(), wire.Ack)
        # Samples received up to the ACK predate the zero (the line keeps order).
        self._stream.clear()


class SerialPrismatic(PrismaticAxis):
    """The S2 valve command and the BTL6 reading, through the pulse board."""

    def __init__(self, inputs: PulseBoardInputs, config: HarvestdConfig) -> None:
        super().__init__(config.arm.prismatic)
        self._inputs = inputs
        self._link = inputs.link
        self._scale = config.drivers.transducer

    async def _command(self, message: wire.Message) -> None:
        await self._link.request(message, wire.Ack)

    async def _open(self) -> None:
        needed = wire.Features.VALVE
        if self.has_transducer:
            needed |= wire.Features.TRANSDUCER
        require_features(self._link, needed, "the carriage")
        await self._command(wire.ValveHold())
        self._inputs.acquire()

    async def _close(self) -> None:
        with contextlib.suppress(DriverError):
            await self._command(wire.ValveHold())
        await self._inputs.release()

    async def _set_target(self, position_m: float) -> None:
        await self._command(wire.ValveSetpoint(round(self._scale.millivolts(position_m))))

    async def _set_valve(self, volts: float) -> None:
        await self._command(wire.ValveVolts(round(volts * 1000.0)))

    async def _hold(self) -> None:
        await self._command(wire.ValveHold())

    async def _read_position(self) -> PositionReading:
        analog, stamp = await self._inputs.read()
        mv = analog.transducer_mv
        if not self._scale.in_range(mv):
            raise SensorFault(
                f"prismatic: BTL6 reads {mv} mV, outside [{self._scale.valid_min_mv:.0f}, "
                f"{self._scale.valid_max_mv:.0f}] mV"
            )
        return PositionReading(self._scale.position_m(mv), stamp)


class SerialVacuum(Vacuum):
    """The vacuum relay and the pressure sensor, through the pulse board."""

    def __init__(self, inputs: PulseBoardInputs, config: HarvestdConfig) -> None:
        super().__init__(config.pick.vacuum)
        self._inputs = inputs
        self._link = inputs.link
        self._scale = config.drivers.pressure_sensor

    async def _open(self) -> None:
        needed = wire.Features.VACUUM
        if self.has_pressure_sensor:
            needed |= wire.Features.PRESSURE
        require_features(self._link, needed, "the vacuum")
        await self._set(self.safe_on)
        self._inputs.acquire()

    async def _close(self) -> None:
        with contextlib.suppress(DriverError):
            await self._set(self.safe_on)
        await self._inputs.release()

    async def _set(self, on: bool) -> None:
        await self._link.request(wire.SetVacuum(int(on)), wire.Ack)

    async def _read_pressure(self) -> PressureReading:
        analog, stamp = await self._inputs.read()
        mv = analog.pressure_mv
        if not self._scale.in_range(mv):
            raise SensorFault(
                f"vacuum: pressure sensor reads {mv} mV, outside "
                f"[{self._scale.valid_min_mv:.0f}, {self._scale.valid_max_mv:.0f}] mV"
            )
        return PressureReading(self._scale.vacuum_kpa(mv), stamp)
