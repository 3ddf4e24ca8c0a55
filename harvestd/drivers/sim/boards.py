"""What the two microcontrollers' firmware offers, acting on the simulated plant.

These are the calls the board emulators (over a pseudo-tty) and the in-process sim devices
make. Each acts at the world's present time: advance the world to the loop's time first. Units
are the firmware's: step pulses per second, step counts, metres of carriage, volts of valve
command, kPa of vacuum.

The pulse board's watchdog: once it has received a first frame, if no frame (any call here,
including ``ping``) arrives for ``watchdog_ms``, it stops the pulses, holds the valve and puts
the vacuum in its safe state. The next frame re-arms it. The counter board only counts.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from harvestd.drivers.sim.world import World


class PulseBoard:
    """The Arduino Uno: step pulses for pan and tilt, the S2 valve, the BTL6, the vacuum."""

    def __init__(self, world: World, watchdog_ms: float, vacuum_safe_on: bool) -> None:
        self._world = world
        self.watchdog_ms = float(watchdog_ms)
        self.vacuum_safe_on = vacuum_safe_on
        self.last_frame_s: float | None = None
        self.watchdog_trips = 0
        self._armed = False

    def _frame(self) -> None:
        self.last_frame_s = self._world.now_s
        self._armed = True

    # --- watchdog ------------------------------------------------------------------------

    def ping(self) -> None:
        """A keepalive frame: does nothing but re-arm the watchdog."""
        self._frame()

    def set_watchdog_ms(self, watchdog_ms: float) -> None:
        """The host's configured comms timeout (sent at the handshake)."""
        self._frame()
        self.watchdog_ms = float(watchdog_ms)

    def watchdog_deadline_s(self) -> float | None:
        """When the watchdog trips if nothing arrives, or None when disarmed."""
        if not self._armed or self.last_frame_s is None:
            return None
        return self.last_frame_s + self.watchdog_ms / 1000.0

    def trip_watchdog(self) -> None:
        """The watchdog's action: safe state, disarmed until the next frame."""
        world = self._world
        world.pan.stop()
        world.tilt.stop()
        world.carriage.hold()
        world.vacuum.on = self.vacuum_safe_on
        self._armed = False
        self.watchdog_trips += 1

    # --- servos --------------------------------------------------------------------------

    def set_step_rates(self, pan_steps_s: float, tilt_steps_s: float) -> None:
        """Velocity mode: signed pulse rates (the timer produces the nearest it can)."""
        self._frame()
        self._world.pan.set_rate(pan_steps_s)
        self._world.tilt.set_rate(tilt_steps_s)

    def move_to_counts(self, pan_counts: int, tilt_counts: int) -> None:
        """Positioning mode: ramp each axis's pulses to this value of its step register."""
        self._frame()
        self._world.pan.move_to(pan_counts)
        self._world.tilt.move_to(tilt_counts)

    def stop_pulses(self) -> None:
        self._frame()
        self._world.pan.stop()
        self._world.tilt.stop()

    def position_counts(self) -> tuple[int, int]:
        """The board's own step registers (pulses it generated, signed)."""
        self._frame()
        return self._world.pan.generated, self._world.tilt.generated

    # --- carriage ------------------------------------------------------------------------

    def set_valve_setpoint(self, position_m: float) -> None:
        """S2 positioning mode: the valve's own loop drives the carriage to ``position_m``."""
        self._frame()
        self._world.carriage.set_setpoint(position_m)

    def set_valve_volts(self, volts: float) -> None:
        """Raw valve command, volts (the null holds)."""
        self._frame()
        self._world.carriage.set_volts(volts)

    def valve_hold(self) -> None:
        self._frame()
        self._world.carriage.hold()

    def read_transducer_m(self) -> float:
        """The BTL6: carriage position, metres (noisy, quantised)."""
        self._frame()
        return self._world.carriage.transducer_m()

    # --- vacuum --------------------------------------------------------------------------

    def set_vacuum(self, on: bool) -> None:
        self._frame()
        self._world.vacuum.on = bool(on)

    def read_vacuum_kpa(self) -> float:
        """The pressure sensor at the tube, kPa below ambient."""
        self._frame()
        return self._world.vacuum.read_kpa()


class CounterBoard:
    """The Teensy: counts the step pulses per axis (step/direction)."""

    def __init__(self, world: World) -> None:
        self._world = world

    def read_counts(self) -> tuple[int, int]:
        return self._world.pan.counted, self._world.tilt.counted

    def zero_counts(self) -> None:
        self._world.pan.zero_count()
        self._world.tilt.zero_count()
