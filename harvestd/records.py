"""What a pick attempt and a harvest session leave behind, as plain data.

``PickRecord`` is written for every attempt, whatever its outcome. Positions are metres, in the
frame each field names; joint values are degrees (pan, tilt) and metres (prismatic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Literal, NamedTuple, get_args

from harvestd.errors import Fault

Outcome = Literal[
    "picked",  # detached, and carried home and released, or sent down the tube
    "no_seal",  # the vacuum never sealed on the apple
    "slipped",  # sealed, but the apple came off the tube before home (hold_and_return)
    "timeout",  # a phase ran out of time
    "unreachable",  # refused before anything moved
    "fault",  # a fault ended the attempt (see ``fault``)
    "stopped",  # stopped by the operator (stop, SIGTERM)
]

PHASES = ("detect", "plan", "approach", "detach", "return", "release")
# Phases only some attempts run: the marker seen at home before a pick, and the marker check
# after the approach (``pick.marker_check``, ``pick.measure``).
OPTIONAL_PHASES = ("home_check", "marker")

XYZ = tuple[float, float, float]


class Miss(NamedTuple):
    """How far the tube mouth is from where it should be, metres: in all, in (y, z) (what pan
    and tilt place: the hypot of the y and z differences) and in x (what the carriage places,
    |dx|)."""

    total_m: float
    yz_m: float
    x_m: float

    @classmethod
    def between(cls, mouth: XYZ, wanted: XYZ) -> Miss:
        dx, dy, dz = (m - w for m, w in zip(mouth, wanted, strict=True))
        return cls(math.hypot(dx, dy, dz), math.hypot(dy, dz), abs(dx))


@dataclass(slots=True)
class Trace:
    """The approach's tracking, one entry per control tick: loop clock seconds; the tube mouth
    (x, y, z) and the (y, z) reference in metres, base frame; pan and tilt in radians (the
    counter's); the carriage in metres (its transducer's reading, else its set-point, as
    ``MotionResult.error_m`` takes it); the pan and tilt velocity commands in rad/s.

    The series are stored in this order (``TRACE_SERIES``); new ones are only ever added at the
    end, so a log's older, shorter traces still read (``picklog.decode_trace``)."""

    t_s: list[float] = field(default_factory=list)
    y_m: list[float] = field(default_factory=list)
    z_m: list[float] = field(default_factory=list)
    y_ref_m: list[float] = field(default_factory=list)
    z_ref_m: list[float] = field(default_factory=list)
    pan_rad_s: list[float] = field(default_factory=list)
    tilt_rad_s: list[float] = field(default_factory=list)
    # Pick log schema version 3.
    x_m: list[float] = field(default_factory=list)
    pan_rad: list[float] = field(default_factory=list)
    tilt_rad: list[float] = field(default_factory=list)
    carriage_m: list[float] = field(default_factory=list)

    def append(
        self,
        t: float,
        *,
        mouth: tuple[float, float, float],
        ref_yz: tuple[float, float],
        joints: tuple[float, float, float],
        w_pan: float,
        w_tilt: float,
    ) -> None:
        """One tick: the tube ``mouth`` (x, y, z), the reference (y, z), the ``joints`` (pan,
        tilt, carriage) and the velocity commands."""
        self.t_s.append(t)
        self.x_m.append(mouth[0])
        self.y_m.append(mouth[1])
        self.z_m.append(mouth[2])
        self.y_ref_m.append(ref_yz[0])
        self.z_ref_m.append(ref_yz[1])
        self.pan_rad.append(joints[0])
        self.tilt_rad.append(joints[1])
        self.carriage_m.append(joints[2])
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
    # Measured, the robot's belief: the counter's and transducer's mouth to the target, at the
    # end of the approach.
    approach_error_m: float | None = None
    # True, from the plant (simulation only, else None): the mouth at rest to the target, and
    # the mouth to where it should be on the true apple when the detach starts.
    true_error: Miss | None = None
    tube_to_apple: Miss | None = None
    # Measured by the end-effector's marker (``pick.measure``: check or correct), on the real
    # robot as in simulation: the mouth by the camera to the target, after the approach and
    # before any correction; None when not measured or the marker was not seen.
    marker_error: Miss | None = None
    phases_s: dict[str, float] = field(default_factory=dict)
    # The order of the queue it was picked from (``planner.PickOrder``: detection, tour,
    # replanned) and its 1-based place there; None for a pick sent to a point.
    pick_order: str | None = None
    queue_index: int | None = None
    fault: str | None = None  # what ended it, for people
    fault_kind: str | None = None  # a ``FaultKind`` value: what ended it, for programs
    trace: Trace | None = None

    @property
    def cycle_s(self) -> float:
        return sum(self.phases_s.values())

    def set_fault(self, fault: Fault) -> None:
        self.fault = fault.reason
        self.fault_kind = str(fault.kind)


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


# --- plain-JSON forms (the pick log's trace column, the control socket's records) -------------


TRACE_SERIES: tuple[str, ...] = tuple(f.name for f in fields(Trace))


def trace_to_dict(trace: Trace) -> dict[str, list[float]]:
    """The trace as a mapping of equal-length lists (JSON-ready)."""
    return {name: list(getattr(trace, name)) for name in TRACE_SERIES}


def trace_from_dict(data: dict[str, list[float]]) -> Trace:
    """Inverse of ``trace_to_dict``; raises ValueError if a series is missing or lengths differ."""
    names = TRACE_SERIES
    missing = [name for name in names if name not in data]
    if missing:
        raise ValueError(f"trace lacks {', '.join(missing)}")
    lengths = {len(data[name]) for name in names}
    if len(lengths) > 1:
        raise ValueError(f"trace series differ in length: {sorted(lengths)}")
    return Trace(**{name: [float(v) for v in data[name]] for name in names})


def _list(value: XYZ | None) -> list[float] | None:
    return None if value is None else list(value)


def miss_fields(name: str, miss: Miss | None) -> dict[str, float | None]:
    """``miss`` as ``NAME_m``, ``NAME_yz_m`` and ``NAME_x_m`` (all None when it is)."""
    total, yz, x = (None, None, None) if miss is None else miss
    return {f"{name}_m": total, f"{name}_yz_m": yz, f"{name}_x_m": x}


def miss_from(total: float | None, yz: float | None, x: float | None) -> Miss | None:
    """Inverse of ``miss_fields``' values: None unless all three are there."""
    if total is None or yz is None or x is None:
        return None
    return Miss(float(total), float(yz), float(x))


def pick_to_dict(record: PickRecord, *, include_trace: bool = True) -> dict[str, object]:
    """Every field of ``record`` as JSON-ready values; tuples become lists."""
    out: dict[str, object] = {
        "pick_id": record.pick_id,
        "session_id": record.session_id,
        "wall_time": record.wall_time,
        "outcome": record.outcome,
        "attempt": record.attempt,
        "law": record.law,
        "target_camera_m": _list(record.target_camera_m),
        "target_base_m": _list(record.target_base_m),
        "detection_score": record.detection_score,
        "joints_target": _list(record.joints_target),
        "joints_final": _list(record.joints_final),
        "approach_error_m": record.approach_error_m,
        **miss_fields("true_error", record.true_error),
        **miss_fields("tube_to_apple", record.tube_to_apple),
        **miss_fields("marker_error", record.marker_error),
        "phases_s": dict(record.phases_s),
        "cycle_s": record.cycle_s,
        "pick_order": record.pick_order,
        "queue_index": record.queue_index,
        "fault": record.fault,
        "fault_kind": record.fault_kind,
    }
    if include_trace:
        out["trace"] = trace_to_dict(record.trace) if record.trace is not None else None
    return out


# Every outcome, in the order reports list them.
OUTCOMES: tuple[Outcome, ...] = get_args(Outcome)
