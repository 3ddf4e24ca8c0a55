"""What a pick attempt and a harvest session leave behind, as plain data.

``PickRecord`` is written for every attempt, whatever its outcome. Positions are metres, in the
frame each field names; joint values are degrees (pan, tilt) and metres (prismatic).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

Outcome = Literal[
    "picked",  # detached, carried home and released
    "no_seal",  # the vacuum never sealed on the apple
    "slipped",  # sealed, but the apple came off the tube before home
    "timeout",  # a phase ran out of time
    "unreachable",  # refused before anything moved
    "fault",  # a fault ended the attempt (see ``fault``)
    "stopped",  # stopped by the operator (stop, SIGTERM)
]

PHASES = ("detect", "plan", "approach", "detach", "return", "release")

XYZ = tuple[float, float, float]


@dataclass(slots=True)
class Trace:
    """The approach's tracking, one entry per control tick (loop clock seconds, metres, rad/s)."""

    t_s: list[float] = field(default_factory=list)
    y_m: list[float] = field(default_factory=list)
    z_m: list[float] = field(default_factory=list)
    y_ref_m: list[float] = field(default_factory=list)
    z_ref_m: list[float] = field(default_factory=list)
    pan_rad_s: list[float] = field(default_factory=list)
    tilt_rad_s: list[float] = field(default_factory=list)

    def append(
        self, t: float, y: float, z: float, y_ref: float, z_ref: float, w_pan: float, w_tilt: float
    ) -> None:
        self.t_s.append(t)
        self.y_m.append(y)
        self.z_m.append(z)
        self.y_ref_m.append(y_ref)
        self.z_ref_m.append(z_ref)
        self.pan_rad_s.append(w_pan)
        self.tilt_rad_s.append(w_tilt)


@dataclass(slots=True)
class PickRecord:
    """One attempt at one apple."""

    pick_id: str
    session_id: str
    wall_time: float  # Unix time the attempt started
    outcome: Outcome
    attempt: int = 1
    law: str = "lyapunov"
    target_camera_m: XYZ | None = None
    target_base_m: XYZ | None = None
    detection_score: float | None = None
    joints_target: XYZ | None = None  # pan_deg, tilt_deg, prismatic_m
    joints_final: XYZ | None = None
    approach_error_m: float | None = None  # tube mouth to target at the end of the approach
    phases_s: dict[str, float] = field(default_factory=dict)
    fault: str | None = None
    trace: Trace | None = None

    @property
    def cycle_s(self) -> float:
        return sum(self.phases_s.values())


@dataclass(slots=True)
class SessionRecord:
    """One harvest session (a ``harvestd sim`` run, or a daemon's life)."""

    session_id: str
    wall_time: float
    config_source: str
    law: str
    seed: int | None = None
    ended_wall_time: float | None = None
    picks_attempted: int = 0
    picked: int = 0
    fault: str | None = None
