"""The pneumatic carriage (the prismatic joint D) on the Enfield S2 valve, and its BTL6.

Metres along the stroke from the base end; speeds m/s. The valve sets a wanted carriage speed
(flow); the carriage reaches it under an acceleration limit and stops at the stroke's ends.

- ``setpoint`` (S2 positioning): the S2 drives toward its goal at a speed proportional to the
  error, capped; it closes the valve once inside its dead band and reopens beyond twice that.
  The goal overruns the command in the direction of travel (the paper measured 0.111 / 0.208 /
  0.311 m for 0.1 / 0.2 / 0.3 m commands) by ``overrun_m(travel)``: a part that does not depend
  on speed (spool overlap, seal friction at the stop) and one proportional to the leg's peak
  speed (the exhaust side's air cushion, compressed by the carriage's momentum: a mass on an air
  spring overshoots in proportion to its speed), so short legs overrun less than long ones.
- ``volts`` (host PI): the speed follows the voltage's distance from the null, beyond a dead
  band, capped.
- ``hold``: the valve is centred; the carriage stops.

Faults: ``valve-stuck`` freezes the valve's flow where it was; ``air-loss`` ignores the valve
and lets the carriage sag at a slow drift.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from harvestd.config.sim import CarriageSimConfig
from harvestd.drivers.sim.rest import play_out

HOLD = 0
SETPOINT = 1
VOLTS = 2


class Carriage:
    """The plant. ``run(n, dt)`` integrates n substeps with the present valve command."""

    def __init__(
        self,
        config: CarriageSimConfig,
        min_m: float,
        max_m: float,
        rng: np.random.Generator,
        *,
        travel_overrun: bool = True,
    ) -> None:
        self.cfg = config
        self.travel_overrun = travel_overrun
        self.min_m = min_m
        self.max_m = max_m
        self._rng = rng
        self.mode = HOLD
        self.setpoint_m = 0.0  # the command
        self.goal_m = 0.0  # where the S2 loop really closes on (command + steady error)
        self.volts = config.null_v
        self.valve_open = False
        self.position_m = min_m
        self.speed_m_s = 0.0
        self.stuck = False
        self.air_lost = False
        self._stuck_flow_m_s = 0.0

    # --- commands (the S2's inputs) ------------------------------------------------------

    def set_setpoint(self, position_m: float) -> None:
        cfg = self.cfg
        self.mode = SETPOINT
        self.setpoint_m = float(position_m)
        travel = self.setpoint_m - self.position_m
        if abs(travel) <= cfg.s2_deadband_m:
            self.goal_m = self.setpoint_m
            self.valve_open = False
            return
        overrun = self.overrun_m(abs(travel))
        overrun += cfg.s2_overrun_spread_m * float(self._rng.uniform(-1.0, 1.0))
        self.goal_m = self.setpoint_m + math.copysign(overrun, travel)
        self.valve_open = True

    def overrun_m(self, travel_m: float) -> float:
        """The S2's mean overrun (m) past a set-point ``travel_m`` (m) away: ``s2_overrun_m`` +
        ``s2_overrun_per_speed_s`` x the leg's peak speed, min(``max_speed_m_s``,
        sqrt(``max_accel_m_s2`` x travel)) m/s (a leg accelerating half-way, braking the other
        half); without ``travel_overrun``, the full-speed value for every leg."""
        cfg = self.cfg
        speed = cfg.max_speed_m_s
        if self.travel_overrun:
            speed = min(speed, math.sqrt(cfg.max_accel_m_s2 * max(travel_m, 0.0)))
        return cfg.s2_overrun_m + cfg.s2_overrun_per_speed_s * speed

    def set_volts(self, volts: float) -> None:
        self.mode = VOLTS
        self.volts = float(volts)

    def hold(self) -> None:
        self.mode = HOLD
        self.valve_open = False

    def stick(self, stuck: bool) -> None:
        """``valve-stuck``: the spool keeps the flow it has now, whatever is commanded."""
        if stuck and not self.stuck:
            self._stuck_flow_m_s = self._valve_flow()
        self.stuck = stuck

    # --- the valve -----------------------------------------------------------------------

    def _valve_flow(self) -> float:
        """The carriage speed the valve asks for now, m/s."""
        cfg = self.cfg
        if self.mode == SETPOINT:
            error = self.goal_m - self.position_m
            if self.valve_open and abs(error) < cfg.s2_deadband_m:
                self.valve_open = False
            elif not self.valve_open and abs(error) > 2.0 * cfg.s2_deadband_m:
                self.valve_open = True
            if not self.valve_open:
                return 0.0
            return max(-cfg.max_speed_m_s, min(cfg.max_speed_m_s, cfg.s2_gain_per_s * error))
        if self.mode == VOLTS:
            beyond = abs(self.volts - cfg.null_v) - cfg.volts_deadband_v
            if beyond <= 0.0:
                return 0.0
            return math.copysign(
                min(cfg.max_speed_m_s, beyond * cfg.speed_per_volt_m_s), self.volts - cfg.null_v
            )
        return 0.0

    # --- integration ---------------------------------------------------------------------

    def run(self, n: int, dt: float, positions: list[float]) -> None:
        """Integrate ``n`` substeps, appending the carriage position (m) after each."""
        x, v = self.position_m, self.speed_m_s
        if v == 0.0 and not self.air_lost and not self.stuck and self._valve_flow() == 0.0:
            positions.extend([x] * n)
            return
        dv_max = self.cfg.max_accel_m_s2 * dt
        lo, hi = self.min_m, self.max_m
        sag = self.cfg.air_loss_sag_m_s
        for _ in range(n):
            self.position_m = x
            if self.air_lost:
                wanted = sag
            elif self.stuck:
                wanted = self._stuck_flow_m_s
            else:
                wanted = self._valve_flow()
            dv = wanted - v
            if dv > dv_max:
                dv = dv_max
            elif dv < -dv_max:
                dv = -dv_max
            v += dv
            x += v * dt
            if x < lo:
                x, v = lo, 0.0
            elif x > hi:
                x, v = hi, 0.0
            positions.append(x)
        self.position_m, self.speed_m_s = x, v

    def rest_m(self, dt: float, horizon_s: float) -> float:
        """Where the carriage comes to rest with the valve's command as it is (m): a copy run in
        substeps of ``dt`` until it is still and the valve closed (at most ``horizon_s``: under
        ``air-loss`` or ``valve-stuck`` it never is). This carriage is left as it is."""
        ghost = copy.copy(self)

        def still() -> bool:
            drifting = ghost.air_lost or ghost.stuck
            return ghost.speed_m_s == 0.0 and not drifting and ghost._valve_flow() == 0.0

        play_out(lambda n, h: ghost.run(n, h, []), still, dt, horizon_s)
        return ghost.position_m

    # --- the transducer ------------------------------------------------------------------

    def transducer_m(self) -> float:
        """A BTL6 reading of the carriage: noise, then the reading's resolution."""
        cfg = self.cfg
        reading = self.position_m + cfg.transducer_noise_m * float(self._rng.standard_normal())
        if cfg.transducer_resolution_m > 0.0:
            reading = round(reading / cfg.transducer_resolution_m) * cfg.transducer_resolution_m
        return reading
