"""The devices on the two boards' links: servos, carriage valve and vacuum on the pulse board
(the Uno), the pulse counter on the counter board (the Teensy).

The devices do the unit conversions (rad/s to steps/s with ``counts_per_rad``, metres and kPa to
and from the millivolts on the wire) and clamp every command to the configured limits before it
is sent. They do not open or close the links: the backend does, around them.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from dataclasses import dataclass

from harvestd.config import HarvestdConfig
from harvestd.config.arm import RevoluteJointConfig
from harvestd.drivers import wire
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
from harvestd.errors import DriverError, NotFitted, SensorFault, WrongDevice

_ENABLE_BOTH = 0b11


def steps_per_s(rad_s: float, joint: RevoluteJointConfig, max_step_rate_hz: float) -> int:
    """Signed step rate for a joint velocity, clamped to the joint's velocity limit and to the
    pulse board's rate."""
    limit = joint.max_velocity_rad_s
    clamped = max(-limit, min(limit, rad_s))
    rate = round(clamped * joint.counts_per_rad)
    cap = math.floor(max_step_rate_hz)
    return max(-cap, min(cap, rate))


def check_status(board: str, status: int) -> None:
    """``DriverError`` naming each fault line the status word reports."""
    flags = wire.Status(status)
    faults = [
        text
        for flag, text in (
            (wire.Status.PAN_FAULT, "pan servo fault line"),
            (wire.Status.TILT_FAULT, "tilt servo fault line"),
            (wire.Status.ESTOP, "e-stop open"),
        )
        if flags & flag
    ]
    if faults:
        raise DriverError(f"{board}: {', '.join(faults)}")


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


class _Latest:
    """The newest streamed sample of one kind, with its receive time (loop clock, s)."""

    def __init__(self, link: SerialLink, kind: type[wire.Message], stream_hz: float) -> None:
        self._kind = kind
        self._sample: _Sample | None = None
        # A sample is served while younger than two stream periods; older, the device polls.
        self.max_age_s = 2.0 / stream_hz if stream_hz > 0 else 0.0
        link.on_sample(self._on_sample)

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
    carriage and the vacuum."""

    def __init__(self, link: SerialLink, stream_hz: float) -> None:
        self.link = link
        self._latest = _Latest(link, wire.AnalogSample, stream_hz)

    async def read(self) -> tuple[wire.Analog, float]:
        """The newest ANALOG and its stamp (loop clock, s)."""
        sample = self._latest.get(_now())
        if sample is not None and isinstance(sample.message, wire.Analog):
            return sample.message, sample.stamp_s
        reply = await self.link.request(wire.ReadAnalog(), wire.Analog)
        return reply, _now()


class SerialServos(RevoluteServos):
    """Pan and tilt step pulses from the pulse board."""

    def __init__(self, link: SerialLink, config: HarvestdConfig, counter: SerialCounter) -> None:
        self._link = link
        self._arm = config.arm
        self._counter = counter
        self._enabled = False
        link.on_restore(self._restore)

    def _restore(self) -> list[wire.Message]:
        return [wire.Enable(_ENABLE_BOTH)] if self._enabled else []

    async def _command(self, message: wire.Message) -> None:
        ack = await self._link.request(message, wire.Ack)
        check_status(self._link.name, ack.status)

    async def open(self) -> None:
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

    async def close(self) -> None:
        if not self._enabled:
            return
        self._enabled = False
        # Best effort: if the link is gone, the board's watchdog has stopped the pulses.
        with contextlib.suppress(DriverError):
            await self._link.request(wire.SetRates(0, 0), wire.Ack)
            await self._link.request(wire.Enable(0), wire.Ack)

    async def set_velocity(self, pan_rad_s: float, tilt_rad_s: float) -> None:
        rate = self._arm.max_step_rate_hz
        pan = steps_per_s(pan_rad_s, self._arm.pan, rate)
        tilt = steps_per_s(tilt_rad_s, self._arm.tilt, rate)
        await self._command(wire.SetRates(pan, tilt))

    async def stop(self) -> None:
        await self._command(wire.SetRates(0, 0))

    async def move_to(self, pan_rad: float, tilt_rad: float) -> None:
        pan_joint, tilt_joint = self._arm.pan, self._arm.tilt
        pan = max(pan_joint.min_rad, min(pan_joint.max_rad, pan_rad))
        tilt = max(tilt_joint.min_rad, min(tilt_joint.max_rad, tilt_rad))
        # The board steps to its own position register: align it with the counter's first.
        now = await self._counter.read()
        await self._command(wire.SetPosition(now.pan_counts, now.tilt_counts))
        max_sps = min(
            self._arm.max_step_rate_hz,
            pan_joint.max_velocity_rad_s * pan_joint.counts_per_rad,
            tilt_joint.max_velocity_rad_s * tilt_joint.counts_per_rad,
        )
        await self._command(
            wire.MoveTo(
                round(pan * pan_joint.counts_per_rad),
                round(tilt * tilt_joint.counts_per_rad),
                max(1, math.floor(max_sps)),
            )
        )


class SerialCounter(PulseCounter):
    """Step counts from the counter board, streamed (``stream_hz`` > 0) or polled."""

    def __init__(self, link: SerialLink, stream_hz: float) -> None:
        self._link = link
        self._stream_hz = stream_hz
        self._latest = _Latest(link, wire.CountsSample, stream_hz)
        link.on_restore(self._restore)

    def _restore(self) -> list[wire.Message]:
        if self._stream_hz <= 0:
            return []
        return [wire.Stream(round(1e6 / self._stream_hz))]

    async def open(self) -> None:
        require_features(self._link, wire.Features.COUNTS, "the pulse counter")
        for message in self._restore():
            await self._link.request(message, wire.Ack)

    async def close(self) -> None:
        if self._stream_hz > 0:
            with contextlib.suppress(DriverError):
                await self._link.request(wire.Stream(0), wire.Ack)
        self._latest.clear()

    async def read(self) -> CounterReading:
        sample = self._latest.get(_now())
        if sample is not None and isinstance(sample.message, wire.Counts):
            counts, stamp = sample.message, sample.stamp_s
        else:
            counts = await self._link.request(wire.ReadCounts(), wire.Counts)
            stamp = _now()
        return CounterReading(counts.pan_counts, counts.tilt_counts, stamp)

    async def zero(self) -> None:
        await self._link.request(wire.ZeroCounts(), wire.Ack)
        # Samples received up to the ACK predate the zero (the line keeps order).
        self._latest.clear()


class SerialPrismatic(PrismaticAxis):
    """The S2 valve command and the BTL6 reading, through the pulse board."""

    def __init__(self, inputs: PulseBoardInputs, config: HarvestdConfig) -> None:
        self._inputs = inputs
        self._link = inputs.link
        self._axis = config.arm.prismatic
        self._scale = config.drivers.transducer
        self._open = False

    @property
    def has_transducer(self) -> bool:
        return self._axis.transducer_fitted

    async def _command(self, message: wire.Message) -> None:
        await self._link.request(message, wire.Ack)

    async def open(self) -> None:
        needed = wire.Features.VALVE
        if self.has_transducer:
            needed |= wire.Features.TRANSDUCER
        require_features(self._link, needed, "the carriage")
        await self._command(wire.ValveHold())
        self._open = True

    async def close(self) -> None:
        if self._open:
            self._open = False
            with contextlib.suppress(DriverError):
                await self._command(wire.ValveHold())

    async def set_target(self, position_m: float) -> None:
        target = max(self._axis.min_m, min(self._axis.max_m, position_m))
        await self._command(wire.ValveSetpoint(round(self._scale.millivolts(target))))

    async def set_valve(self, volts: float) -> None:
        pi = self._axis.pi
        command = max(pi.output_min_v, min(pi.output_max_v, volts))
        await self._command(wire.ValveVolts(round(command * 1000.0)))

    async def hold(self) -> None:
        await self._command(wire.ValveHold())

    async def read_position(self) -> PositionReading:
        if not self.has_transducer:
            raise NotFitted("prismatic: arm.prismatic.transducer_fitted is false")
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
        self._inputs = inputs
        self._link = inputs.link
        self._config = config.pick.vacuum
        self._scale = config.drivers.pressure_sensor
        self._open = False

    @property
    def has_pressure_sensor(self) -> bool:
        return self._config.pressure_sensor_fitted

    async def open(self) -> None:
        needed = wire.Features.VACUUM
        if self.has_pressure_sensor:
            needed |= wire.Features.PRESSURE
        require_features(self._link, needed, "the vacuum")
        await self.set(self._config.safe_state == "on")
        self._open = True

    async def close(self) -> None:
        if self._open:
            self._open = False
            with contextlib.suppress(DriverError):
                await self.set(self._config.safe_state == "on")

    async def set(self, on: bool) -> None:
        await self._link.request(wire.SetVacuum(int(on)), wire.Ack)

    async def read_pressure(self) -> PressureReading:
        if not self.has_pressure_sensor:
            raise NotFitted("vacuum: pick.vacuum.pressure_sensor_fitted is false")
        analog, stamp = await self._inputs.read()
        mv = analog.pressure_mv
        if not self._scale.in_range(mv):
            raise SensorFault(
                f"vacuum: pressure sensor reads {mv} mV, outside "
                f"[{self._scale.valid_min_mv:.0f}, {self._scale.valid_max_mv:.0f}] mV"
            )
        return PressureReading(self._scale.vacuum_kpa(mv), stamp)
