"""Gearbox backlash on the host side: where a revolute joint is, given the counted angle.

The pulse counter counts step pulses, so it reports the motor side of the gearbox (the counted
angle, radians on the joint scale). The tube side follows it through a dead zone of the
backlash b: while the motor side turns one way, the joint trails it by b / 2; on a reversal the
motor side crosses the whole gap before the joint moves again; at rest the joint sits b / 2
behind the counted angle on the side it was last driven from. That is the play (hysteresis)
operator, and ``play`` is one step of it: pure, rate-independent, exact at rest once the motor
side has caught up with the pulses.
"""

from __future__ import annotations

from dataclasses import dataclass


def play(counted_rad: float, joint_rad: float, backlash_rad: float) -> float:
    """The joint angle (rad) after the motor side moves to ``counted_rad`` from a state where
    the joint was at ``joint_rad``: it moves only as far as the gap, ``backlash_rad`` wide and
    centred on the counted angle, pushes it."""
    half = 0.5 * backlash_rad
    if counted_rad - joint_rad > half:
        return counted_rad - half
    if joint_rad - counted_rad > half:
        return counted_rad + half
    return joint_rad


@dataclass(frozen=True, slots=True)
class BacklashEstimate:
    """The (pan, tilt) joint angles believed (rad), tracked from counted angle to counted angle.

    ``joints`` is None before the first reading; the first puts each joint on its counted
    angle, the middle of the gap: the least wrong guess while the last drive direction is
    unknown. Each later reading moves it by ``play``."""

    pan_backlash_rad: float
    tilt_backlash_rad: float
    joints: tuple[float, float] | None = None

    def update(self, counted_pan_rad: float, counted_tilt_rad: float) -> BacklashEstimate:
        """The estimate after a reading of the counted angles (rad)."""
        if self.joints is None:
            believed = (counted_pan_rad, counted_tilt_rad)
        else:
            pan, tilt = self.joints
            believed = (
                play(counted_pan_rad, pan, self.pan_backlash_rad),
                play(counted_tilt_rad, tilt, self.tilt_backlash_rad),
            )
        return BacklashEstimate(self.pan_backlash_rad, self.tilt_backlash_rad, believed)

    @property
    def believed(self) -> tuple[float, float]:
        """(pan, tilt) believed, rad; ValueError before the first reading."""
        if self.joints is None:
            raise ValueError("no counter reading yet")
        return self.joints
