"""Which device backends drive the robot, and how the serial boards are reached and scaled.

The serial protocol itself is ``docs/protocol.md``. Analog quantities cross the wire in millivolts
at the board's pins; the scalings below turn them into metres and kPa on the host, so a new sensor
is a YAML change, not a firmware change.
"""

from __future__ import annotations

from typing import Literal, Self

from pydantic import Field, model_validator

from harvestd.config.base import Section


class PortConfig(Section):
    """One serial port to one board."""

    path: str = Field(min_length=1, description="device path; use a /dev/serial/by-id/ link")
    baud: int = Field(115200, ge=9600, le=4_000_000, description="line rate, bits/s")
    wait_ready: bool = Field(
        description="the board resets when the port opens and announces itself with READY"
    )
    ready_timeout_s: float = Field(
        2.5, gt=0.0, le=30.0, description="longest wait for READY after opening (Uno: ~2 s boot)"
    )
    stream_hz: float = Field(
        0.0, ge=0.0, le=2000.0, description="rate the board pushes its readings at; 0 = polled"
    )


class PulseBoardPortConfig(PortConfig):
    """The Arduino Uno: step pulses, servo enables, S2 valve command, BTL6, vacuum relay."""

    path: str = Field(
        "/dev/serial/by-id/usb-Arduino__www.arduino.cc__0043_00000000000000000000-if00",
        min_length=1,
    )
    wait_ready: bool = True
    stream_hz: float = Field(100.0, ge=0.0, le=2000.0, description="ANALOG samples pushed, Hz")


class CounterBoardPortConfig(PortConfig):
    """The Teensy: counts the step pulses (native USB: no reset on open, baud is nominal)."""

    path: str = Field("/dev/serial/by-id/usb-Teensyduino_USB_Serial_0000000-if00", min_length=1)
    wait_ready: bool = False
    stream_hz: float = Field(200.0, ge=0.0, le=2000.0, description="COUNTS samples pushed, Hz")


class LinkConfig(Section):
    """Request/reply timing, retries, reconnection and the boards' watchdog."""

    reply_timeout_ms: float = Field(25.0, gt=0.0, le=5000.0, description="per attempt")
    retries: int = Field(2, ge=0, le=10, description="resends after a timeout before LinkLost")
    handshake_timeout_s: float = Field(
        1.0, gt=0.0, le=30.0, description="HELLO and CONFIGURE, all attempts together"
    )
    watchdog_ms: int = Field(
        100, ge=10, le=10000, description="a board goes safe after this long without a command"
    )
    heartbeat_ms: int = Field(
        25, ge=1, le=5000, description="PING sent when nothing else was sent for this long"
    )
    backoff_initial_s: float = Field(0.1, gt=0.0, le=60.0, description="first reconnect delay")
    backoff_max_s: float = Field(2.0, gt=0.0, le=600.0, description="reconnect delay ceiling")
    backoff_factor: float = Field(2.0, ge=1.0, le=10.0, description="delay growth per failure")
    ring_frames: int = Field(64, ge=1, le=10000, description="frames kept for the fault log")

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if self.heartbeat_ms * 2 > self.watchdog_ms:
            raise ValueError(
                f"heartbeat_ms ({self.heartbeat_ms}) must be at most half of watchdog_ms "
                f"({self.watchdog_ms}), or an idle host trips the boards' watchdog"
            )
        if self.backoff_initial_s > self.backoff_max_s:
            raise ValueError(
                f"backoff_initial_s ({self.backoff_initial_s}) exceeds backoff_max_s "
                f"({self.backoff_max_s})"
            )
        return self


class _AnalogSensor(Section):
    """An analog sensor read in millivolts, linear between its valid limits (outside them the
    sensor is faulted, not reading)."""

    valid_min_mv: float = Field(
        200.0, ge=-10000.0, le=10000.0, description="below this the sensor is faulted"
    )
    valid_max_mv: float = Field(
        4800.0, ge=-10000.0, le=10000.0, description="above this the sensor is faulted"
    )

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.valid_min_mv >= self.valid_max_mv:
            raise ValueError(
                f"valid_min_mv ({self.valid_min_mv}) must be below valid_max_mv "
                f"({self.valid_max_mv})"
            )
        return self

    def in_range(self, mv: float) -> bool:
        return self.valid_min_mv <= mv <= self.valid_max_mv


class TransducerConfig(_AnalogSensor):
    """The BTL6 analog output at the pulse board, and the S2 set-point on the same scale.

    ``position_m = (mv - zero_mv) / mv_per_m``. The S2 compares its set-point input with the same
    BTL6 signal, so a set-point is sent as the millivolts the BTL6 reads at the target.
    """

    zero_mv: float = Field(500.0, ge=-10000.0, le=10000.0, description="reading at 0 m")
    mv_per_m: float = Field(14754.0, gt=0.0, le=1e6, description="slope, 9 V over 0.61 m")
    valid_max_mv: float = Field(
        9800.0, ge=-10000.0, le=10000.0, description="above this the BTL6 is faulted"
    )

    def position_m(self, mv: float) -> float:
        """Carriage position for a reading, metres along the stroke."""
        return (mv - self.zero_mv) / self.mv_per_m

    def millivolts(self, position_m: float) -> float:
        """The reading (and S2 set-point) at ``position_m``."""
        return self.zero_mv + position_m * self.mv_per_m


class PressureSensorConfig(_AnalogSensor):
    """The vacuum sensor at the tube: ``vacuum_kpa = (mv - zero_mv) / mv_per_kpa``."""

    zero_mv: float = Field(500.0, ge=-10000.0, le=10000.0, description="reading at no vacuum")
    mv_per_kpa: float = Field(40.0, gt=0.0, le=1e5, description="slope, 4 V over 100 kPa")

    def vacuum_kpa(self, mv: float) -> float:
        """kPa below ambient for a reading."""
        return (mv - self.zero_mv) / self.mv_per_kpa

    def millivolts(self, vacuum_kpa: float) -> float:
        return self.zero_mv + vacuum_kpa * self.mv_per_kpa


class EmulatorConfig(Section):
    """The emulated boards of ``kind: emulated`` (they speak the protocol over pseudo-ttys)."""

    boot_s: float = Field(
        0.3, ge=0.0, le=10.0, description="pulse board's reset-on-open until READY (a Uno: ~2 s)"
    )
    tick_s: float = Field(
        0.001, gt=0.0, le=0.1, description="how often the boards advance the plant and watchdog"
    )
    max_step_rate_hz: int = Field(
        50000, ge=1, le=500000, description="pulse rate the emulated Uno reports and accepts"
    )


class FirmwareSimConfig(Section):
    """``kind: firmware``: the Uno's own image on simavr, the counter core built for the host.

    Each board behind a pseudo-tty (``firmware/``, docs/firmware.md). Relative paths are from
    the working directory, else from the source tree."""

    elf: str = Field("firmware/build/pulse_board.elf", min_length=1, description="Uno image")
    harness: str = Field(
        "firmware/build/avr_harness", min_length=1, description="the simavr harness binary"
    )
    boot_s: float = Field(
        0.3, ge=0.0, le=10.0, description="reset-on-open until the firmware starts (a Uno: ~2 s)"
    )
    tick_s: float = Field(
        0.001, gt=0.0, le=0.1, description="how often the plant takes the AVR's pulses"
    )


class DriversConfig(Section):
    """``sim``: the in-process simulated robot; ``serial``: the boards; ``emulated``: the serial
    code against emulated boards over pseudo-ttys; ``firmware``: the serial code against the
    real firmware (the Uno's on simavr)."""

    kind: Literal["sim", "serial", "emulated", "firmware"] = Field("sim")
    pulse_board: PulseBoardPortConfig = PulseBoardPortConfig()
    counter_board: CounterBoardPortConfig = CounterBoardPortConfig()
    link: LinkConfig = LinkConfig()
    transducer: TransducerConfig = TransducerConfig()
    pressure_sensor: PressureSensorConfig = PressureSensorConfig()
    emulator: EmulatorConfig = EmulatorConfig()
    firmware: FirmwareSimConfig = FirmwareSimConfig()
