"""One revolute axis of the simulated arm: pulse train -> ClearPath shaft -> gearbox -> joint.

Three quantities are kept apart, as on the robot:

- ``generated``: step pulses the pulse board sent (its own step register), and ``counted``:
  what the counter board counted of them (they differ under ``counter-stall``);
- ``shaft_rad``: the motor shaft, which follows the pulses it *received* (fewer than generated
  under ``lost-steps``) with a lag, an acceleration limit and a speed limit;
- ``joint_rad``: the tube-side joint, which follows ``offset + shaft_rad / gear_ratio`` through the
  gearbox's backlash (a dead zone of ``backlash_rad``).

Pulse rates are what the Uno's timers make, as the firmware sets them up
(``sim.servos.pulse_timers: uno``, firmware/avr/main.cpp): pan on Timer1 (16-bit), tilt on
Timer2 (8-bit), each at the smallest prescaler whose period fits and past the last one a
software postscaler; a period is a whole number of ticks. ``one_timer``: the older model, one
16-bit timer at a fixed prescaler for both (slower requests produce nothing). Rates are capped.
The inner loop is plain floats: it runs once per substep.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from harvestd.config.sim import ServoSimConfig
from harvestd.drivers.sim.rest import play_out

VELOCITY = 0
POSITION = 1


def producible_rate(requested_hz: float, tick_hz: float, max_ticks: int, cap_hz: float) -> float:
    """The signed pulse rate a timer with ``tick_hz`` ticks/s and at most ``max_ticks`` ticks
    per period really produces for ``requested_hz`` (0 when slower than the timer can count)."""
    magnitude = abs(requested_hz)
    if magnitude == 0.0:
        return 0.0
    magnitude = min(magnitude, cap_hz)
    ticks = max(1, round(tick_hz / magnitude))
    if tick_hz / ticks > cap_hz:
        ticks += 1
    if ticks > max_ticks:
        return 0.0
    return math.copysign(tick_hz / ticks, requested_hz)


@dataclass(frozen=True, slots=True)
class PulseTimer:
    """One of the Uno's pulse timers as the firmware sets it up: ``prescalers`` in the order it
    tries them, ``max_ticks`` per period (its width); past the last prescaler, a postscaler."""

    prescalers: tuple[int, ...]
    max_ticks: int
    clock_hz: int = 16_000_000

    def rate(self, steps_s: int) -> float:
        """The rate the timer makes for a requested ``steps_s`` > 0 (firmware's ``plan``)."""
        for div in self.prescalers:
            ticks = (self.clock_hz // div + steps_s // 2) // steps_s
            if ticks <= self.max_ticks:
                return self.clock_hz / div / max(ticks, 2)
        base = self.clock_hz // self.prescalers[-1]
        total = (base + steps_s // 2) // steps_s
        post = -(-total // self.max_ticks)
        ticks = (total + post // 2) // post
        return self.clock_hz / self.prescalers[-1] / (max(ticks, 2) * post)


PAN_TIMER = PulseTimer((1, 8, 64, 256, 1024), 65536)  # Timer1, 16-bit
TILT_TIMER = PulseTimer((1, 8, 32, 64, 128, 256, 1024), 256)  # Timer2, 8-bit


def uno_rate(requested_hz: float, timer: PulseTimer, cap_hz: float) -> float:
    """The signed pulse rate ``timer`` makes for ``requested_hz``: the board takes whole steps
    a second, capped at ``cap_hz``."""
    steps_s = round(min(abs(requested_hz), cap_hz))
    if steps_s == 0:
        return 0.0
    return math.copysign(min(timer.rate(steps_s), cap_hz), requested_hz)


class ServoAxis:
    """The plant of one axis. ``run(n, dt)`` integrates n substeps with the present command."""

    def __init__(
        self,
        config: ServoSimConfig,
        *,
        counts_per_rev: int,
        gear_ratio: float,
        backlash_rad: float,
        move_rate_hz: float,
        move_accel_hz_s: float,
        rng: np.random.Generator,
        joint_offset_rad: float = 0.0,
        timer: PulseTimer | None = None,
    ) -> None:
        self.tick_hz = config.timer_hz / config.timer_prescaler
        self.max_ticks = 2**config.timer_bits
        self.cap_hz = config.max_rate_hz
        self.timer = timer  # the Uno's timer of this axis; None: the one-timer model
        self.rad_per_pulse = 2.0 * math.pi / counts_per_rev  # motor side
        self.gear_ratio = gear_ratio
        self.half_backlash_rad = 0.5 * backlash_rad
        self.lag_s = config.follow_lag_s
        self.accel_limit = config.shaft_accel_limit_rev_s2 * 2.0 * math.pi
        self.speed_limit = config.shaft_speed_limit_rpm * 2.0 * math.pi / 60.0
        self.move_rate_hz = min(move_rate_hz, self.cap_hz)
        self.move_accel_hz_s = move_accel_hz_s
        # Slowest rate the positioning ramp uses, so that a move always finishes.
        one_timer_min = 1.01 * self.tick_hz / self.max_ticks
        self.move_min_hz = max(100.0, one_timer_min if timer is None else 0.0)
        self._rng = rng
        # Command (at the board).
        self.mode = VELOCITY
        self.commanded_hz = 0.0  # requested rate (velocity mode)
        self.pulse_hz = 0.0  # rate the timer produces now, signed
        self.target_counts = 0  # position mode, in the ``generated`` register
        self._ramp_hz = 0.0  # position mode's unquantised ramp
        self._phase = 0.0  # fraction of a pulse carried to the next substep
        # Pulses.
        self.generated = 0
        self.counted = 0
        self.received = 0
        # Mechanics.
        self.shaft_rad = 0.0
        self.shaft_rad_s = 0.0
        self.joint_offset_rad = joint_offset_rad  # joint angle at shaft 0 (power-up at home)
        self.joint_rad = joint_offset_rad
        # Faults.
        self.counter_stalled = False
        self.lost_fraction = 0.0

    # --- commands ------------------------------------------------------------------------

    def set_rate(self, steps_s: float) -> None:
        """Velocity mode: a pulse train of (the producible version of) ``steps_s``."""
        self.mode = VELOCITY
        self.commanded_hz = float(steps_s)
        self.pulse_hz = self._producible(self.commanded_hz)

    def move_to(self, counts: int) -> None:
        """Position mode: ramp the pulse train to put ``generated`` at ``counts``."""
        if self.mode == VELOCITY:
            self._ramp_hz = self.pulse_hz
        self.mode = POSITION
        self.target_counts = int(counts)

    def stop(self) -> None:
        self.set_rate(0.0)

    def zero_count(self) -> None:
        self.counted = 0

    def move_by_hand(self, joint_rad: float) -> None:
        """The drive disabled, the joint pushed to ``joint_rad`` and the drive enabled again:
        no pulse is generated or counted, and the drive holds its new shaft angle."""
        self.joint_offset_rad += joint_rad - self.joint_rad
        self.joint_rad = joint_rad

    # --- truth ---------------------------------------------------------------------------

    def is_idle(self) -> bool:
        """No pulses, and the shaft at rest on the pulses it received."""
        return (
            self.pulse_hz == 0.0
            and (self.mode == VELOCITY or self.generated == self.target_counts)
            and self.shaft_rad_s == 0.0
            and self.shaft_rad == self.received * self.rad_per_pulse
        )

    def rest_joint_rad(self, dt: float, horizon_s: float) -> float:
        """Where the joint comes to rest once the pulses stop (rad): a copy of the axis, its
        pulses stopped, run in substeps of ``dt`` until idle (at most ``horizon_s``). The shaft
        plays out its lag and the joint its backlash; this axis is left as it is."""
        ghost = copy.copy(self)
        ghost.stop()
        play_out(lambda n, h: ghost.run(n, h, [], [], []), ghost.is_idle, dt, horizon_s)
        return ghost.joint_rad

    # --- integration ---------------------------------------------------------------------

    def run(
        self, n: int, dt: float, rates: list[float], shaft_vels: list[float], joints: list[float]
    ) -> None:
        """Integrate ``n`` substeps of ``dt`` seconds, appending per-substep pulse rate (Hz),
        shaft velocity (motor rad/s) and joint angle (rad) to the lists."""
        if self.is_idle():
            rates.extend([0.0] * n)
            shaft_vels.extend([0.0] * n)
            joints.extend([self.joint_rad] * n)
            return
        rad_per_pulse = self.rad_per_pulse
        # The step moves the shaft after the error is taken: tau + dt leaves a lag of v * tau.
        inv_lag = 1.0 / (self.lag_s + dt)
        two_a = 2.0 * self.accel_limit
        dv_max = self.accel_limit * dt
        vmax = self.speed_limit
        inv_gear = 1.0 / self.gear_ratio
        offset = self.joint_offset_rad
        hb = self.half_backlash_rad
        lost = self.lost_fraction
        stalled = self.counter_stalled
        position_mode = self.mode == POSITION
        rate = self.pulse_hz
        phase = self._phase
        generated, counted, received = self.generated, self.counted, self.received
        shaft, vel, joint = self.shaft_rad, self.shaft_rad_s, self.joint_rad
        sqrt = math.sqrt
        # Below this error the linear chase is the binding limit (no sqrt, no min needed).
        linear_up_to = min(vmax / inv_lag, two_a / (inv_lag * inv_lag))
        add_rate, add_vel, add_joint = rates.append, shaft_vels.append, joints.append
        for _ in range(n):
            if position_mode:
                rate = self._ramp(generated, dt)
            if rate != 0.0:
                pulses, phase, rate = self._step(rate, phase, generated, dt, position_mode)
                if pulses:
                    generated += pulses
                    if not stalled:
                        counted += pulses
                    if lost > 0.0:
                        dropped = int(self._rng.binomial(abs(pulses), lost))
                        received += pulses - dropped if pulses > 0 else pulses + dropped
                    else:
                        received += pulses
            # ClearPath: chase the received pulse position, able to stop within the error.
            error = received * rad_per_pulse - shaft
            if error != 0.0 or vel != 0.0:
                magnitude = abs(error)
                if magnitude <= linear_up_to:
                    wanted = magnitude * inv_lag
                else:
                    wanted = min(magnitude * inv_lag, sqrt(two_a * magnitude), vmax)
                if error < 0.0:
                    wanted = -wanted
                dv = wanted - vel
                if dv > dv_max:
                    dv = dv_max
                elif dv < -dv_max:
                    dv = -dv_max
                vel += dv
                shaft += vel * dt
                if abs(error) < 1e-9 and abs(vel) < 1e-7:
                    shaft = received * rad_per_pulse
                    vel = 0.0
                # Gearbox: the joint moves only once the shaft has crossed the backlash.
                side = offset + shaft * inv_gear
                if side - joint > hb:
                    joint = side - hb
                elif joint - side > hb:
                    joint = side + hb
            add_rate(rate)
            add_vel(vel)
            add_joint(joint)
        self.pulse_hz = rate
        self._phase = phase
        self.generated, self.counted, self.received = generated, counted, received
        self.shaft_rad, self.shaft_rad_s, self.joint_rad = shaft, vel, joint

    def _step(
        self, rate: float, phase: float, generated: int, dt: float, position_mode: bool
    ) -> tuple[int, float, float]:
        """The pulses of one substep at ``rate`` Hz from ``phase``: (pulses, phase, rate); a
        positioning move ends on its target count."""
        phase += rate * dt
        pulses = int(phase)
        phase -= pulses
        if position_mode:
            remaining = self.target_counts - generated
            if (pulses > 0 and pulses >= remaining) or (pulses < 0 and pulses <= remaining):
                pulses, phase = remaining, 0.0
                rate = self._ramp_hz = 0.0
        return pulses, phase, rate

    def _ramp(self, generated: int, dt: float) -> float:
        """Position mode: the next producible rate of a trapezoidal ramp to the target."""
        remaining = self.target_counts - generated
        ramp = self._ramp_hz
        if remaining == 0:
            self._ramp_hz = 0.0
            return 0.0
        direction = 1.0 if remaining > 0 else -1.0
        dv = self.move_accel_hz_s * dt
        if ramp * direction < 0.0:  # moving away: brake first
            ramp += direction * dv
        elif ramp * ramp / (2.0 * self.move_accel_hz_s) >= abs(remaining):
            ramp -= direction * dv
        else:
            ramp += direction * dv
        if abs(ramp) > self.move_rate_hz:
            ramp = direction * self.move_rate_hz
        if ramp * direction >= 0.0 and abs(ramp) < self.move_min_hz:
            ramp = direction * self.move_min_hz
        self._ramp_hz = ramp
        return self._producible(ramp)

    def _producible(self, requested_hz: float) -> float:
        if self.timer is None:
            return producible_rate(requested_hz, self.tick_hz, self.max_ticks, self.cap_hz)
        return uno_rate(requested_hz, self.timer, self.cap_hz)
