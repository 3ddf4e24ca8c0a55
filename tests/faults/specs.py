"""The rows of the fault matrix: each fault the simulator can inject (and the operator's stop
and e-stop), where in the pick cycle it is injected, what class of fault it is, and the words
of ``docs/safety.md`` for it (how it is detected, the reaction, the recovery).

A row names the ``FaultKind``s that may end it: the tests judge a case by the kind the session
holds and records, never by a message's text (messages are for people).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, Literal

from harvestd.errors import FaultKind

Kind = Literal["fatal", "stop", "tolerable", "undetected"]

STANDARD_POINTS = ("detect", "approach", "detach", "return")
# Mid-motion points too, where the fault acts on a motion.
MOTION_POINTS = (*STANDARD_POINTS, "mid-approach", "mid-return")


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """One row of the matrix: what is injected, where, what class of fault it is, and (for the
    doc) how it is detected, the reaction and the recovery."""

    key: str
    sim_name: str | None  # the simulator's fault name; None: an operator command
    params: Mapping[str, Any]
    kind: Kind
    kinds: frozenset[FaultKind]  # the fault kinds that may end it (fatal and stop)
    detected_by: str
    reaction: str
    recovery: str
    points: tuple[str, ...] = STANDARD_POINTS
    yaml: str = ""  # added to the matrix's scenario (a row that needs another robot)
    rule: str = ""  # the row whose detection rule it shares (a row again on another path)

    @property
    def rule_key(self) -> str:
        """The key ``tests/faults/detectable.py`` finds its rule by."""
        return self.rule or self.key

    @property
    def loses_reference(self) -> bool:
        """Whether home is refused until declared after it (the counts may be off): what its
        kinds say (``FaultKind.loses_reference``); a row's kinds must agree on it."""
        lost = {kind.loses_reference for kind in self.kinds}
        if len(lost) > 1:
            raise ValueError(f"{self.key}: its kinds disagree on losing the reference")
        return lost == {True}


_SAFE = "servos stopped, carriage held, vacuum to its safe state"

FAULTS: tuple[FaultSpec, ...] = (
    FaultSpec(
        key="link-loss(pulse)",
        sim_name="link-loss",
        params={"board": "pulse"},
        kind="fatal",
        kinds=frozenset({FaultKind.LINK_LOST, FaultKind.CARRIAGE_LOST}),
        detected_by="board: its watchdog, no frame for `drivers.link.watchdog_ms`; host: a "
        "pulse-board call (`link_lost`), or the supervisor's transducer read "
        "(`carriage_lost`), gets no reply within `reply_timeout_ms` x (1 + `retries`)",
        reaction="the board's watchdog stops the pulses, holds the valve and puts the vacuum in "
        "its safe state; the host faults with `link_lost` or `carriage_lost` (its own "
        "safe-state commands cannot reach the board)",
        recovery="`reset` refused while the link is down; once it answers: reset, home, pick",
        points=MOTION_POINTS,
    ),
    FaultSpec(
        key="link-loss(counter)",
        sim_name="link-loss",
        params={"board": "counter"},
        kind="fatal",
        kinds=frozenset({FaultKind.COUNTER_LOST, FaultKind.STALE_FEEDBACK}),
        detected_by="a counter read (a control tick's in a motion, the supervisor's at "
        "`supervisor.rate_hz` always) does not come within `control.feedback_timeout_periods` "
        "periods (`stale_feedback`), or its link fails (`counter_lost`)",
        reaction=f"{_SAFE}; `faulted` with `stale_feedback` or `counter_lost`",
        recovery="`reset` refused while the link is down; then the counts may be off: home is "
        "refused until the operator puts the arm home and declares it (`home --declare`)",
        points=MOTION_POINTS,
    ),
    FaultSpec(
        key="counter-stall",
        sim_name="counter-stall",
        params={},
        kind="fatal",
        kinds=frozenset({FaultKind.TRACKING_ERROR}),
        detected_by="in a motion: the first control tick at which the counted (y, z) is more "
        "than `control.tracking_error_limit_m` off the reference; unseen while nothing moves",
        reaction=f"{_SAFE}; `faulted` with `tracking_error`",
        recovery="reset; the counts missed while stalled are lost: home is refused until the "
        "operator puts the arm home and declares it (`home --declare`)",
        points=MOTION_POINTS,
    ),
    FaultSpec(
        key="lost-steps",
        sim_name="lost-steps",
        params={"fraction": 0.3},
        kind="fatal",
        kinds=frozenset({FaultKind.MARKER_MISMATCH}),
        detected_by="the counter counts the pulses the motor missed, so no motion sees it; the "
        "home check (`pick.marker_check.home_check`, a marker fitted) before each pick: the "
        "marker at home more than `pick.marker_check.home_limit_m` from where it was when home "
        "was declared (`marker_mismatch`)",
        reaction=f"{_SAFE}; `faulted` with `marker_mismatch` before the pick moves",
        recovery="reset; home is refused until the operator puts the arm home and declares it "
        "(`home --declare`), which takes a new home reference",
        points=MOTION_POINTS,
    ),
    FaultSpec(
        key="valve-stuck",
        sim_name="valve-stuck",
        params={},
        kind="fatal",
        kinds=frozenset({FaultKind.CARRIAGE_STALLED, FaultKind.CARRIAGE_DRIFT}),
        detected_by="in a motion: the carriage not at its target by t_f + "
        "`control.settle_timeout_s` (`carriage_stalled`); while holding: the supervisor sees "
        "it move more than `supervisor.carriage_drift_m` (`carriage_drift`)",
        reaction=f"{_SAFE} (a stuck spool may not obey the hold); `faulted` with its kind",
        recovery="reset, home, pick once the valve works",
        points=MOTION_POINTS,
    ),
    FaultSpec(
        key="air-loss",
        sim_name="air-loss",
        params={},
        kind="fatal",
        kinds=frozenset({FaultKind.CARRIAGE_STALLED, FaultKind.CARRIAGE_DRIFT}),
        detected_by="as valve-stuck: `carriage_stalled` at the end of a motion, or "
        "`carriage_drift` while holding away from the stroke's end",
        reaction=f"{_SAFE} (without air it sags); `faulted` with its kind",
        recovery="reset is accepted, but homing faults (`carriage_stalled`) until the air is "
        "back; then reset, home, pick",
        points=MOTION_POINTS,
    ),
    FaultSpec(
        key="vacuum-fail",
        sim_name="vacuum-fail",
        params={},
        kind="fatal",
        kinds=frozenset({FaultKind.VACUUM_FAIL}),
        detected_by="at the end of the detach's hold (a pressure-judged detach: when no seal "
        "forms) the pressure is below `pick.vacuum.min_running_kpa`; a seal held in the "
        "detach, as the pressure falls below it after the seal's loss",
        reaction=f"{_SAFE}; `faulted` with `vacuum_fail` (a held apple falls)",
        recovery="reset, home, pick once the vacuum runs",
    ),
    FaultSpec(
        key="vacuum-fail(0.3 s)",
        sim_name="vacuum-fail",
        params={"duration_s": 0.3},
        kind="tolerable",
        kinds=frozenset(),
        detected_by="a dropout while carrying the apple: as the vacuum is let go near home, the "
        "pressure shows no apple (`slipped`)",
        reaction="the apple is retried (`pick.detach.retries`); the harvest goes on",
        recovery="none needed",
        points=("return",),
    ),
    FaultSpec(
        key="seal-leak",
        sim_name="seal-leak",
        params={},
        kind="tolerable",
        kinds=frozenset(),
        detected_by="as the vacuum is let go near home, the pressure shows no apple (`slipped`)",
        reaction="the apple is retried, then left; the harvest goes on",
        recovery="none needed",
    ),
    FaultSpec(
        key="tube-blocked",
        sim_name="tube-blocked",
        params={},
        kind="fatal",
        kinds=frozenset({FaultKind.TUBE_BLOCKED}),
        detected_by="through-tube release: the tube's pressure still at or above "
        "`pick.detach.held_kpa` `pick.tube.transit_timeout_s` after the detach's end",
        reaction=f"{_SAFE}; `faulted` with `tube_blocked` (the apple stays in the tube)",
        recovery="clear the tube (the apple goes on to the bin); reset, home, pick",
        points=("approach", "detach"),
        yaml="pick:\n  release: tube\n",
    ),
    FaultSpec(
        key="camera-timeout",
        sim_name="camera-timeout",
        params={},
        kind="fatal",
        kinds=frozenset({FaultKind.DEVICE_TIMEOUT}),
        detected_by="the next capture gets no frame within `camera.capture_timeout_s`",
        reaction="nothing is moving (detect runs with the arm home); `faulted` with "
        "`device_timeout`",
        recovery="reset, home, pick once frames arrive",
    ),
    FaultSpec(
        key="apple-sway",
        sim_name="apple-sway",
        params={},
        kind="tolerable",
        kinds=frozenset(),
        detected_by="the seal forms or not; a missed apple shows as `slipped` at home",
        reaction="a missed apple is retried, then left; the harvest goes on",
        recovery="none needed",
    ),
    FaultSpec(
        key="stop",
        sim_name=None,
        params={},
        kind="stop",
        kinds=frozenset({FaultKind.STOP}),
        detected_by="the operator's `stop` (SIGTERM to the daemon): `session.request_stop()`",
        reaction=f"the motion task is cancelled; {_SAFE}; `stopped`",
        recovery="reset, home, pick",
        points=MOTION_POINTS,
    ),
    FaultSpec(
        key="e-stop",
        sim_name=None,
        params={},
        kind="fatal",
        kinds=frozenset({FaultKind.ESTOP}),
        detected_by="the operator's `estop`: `session.request_estop()`",
        reaction=f"the motion task is cancelled; {_SAFE}; `faulted`",
        recovery="reset, home, pick",
        points=MOTION_POINTS,
    ),
)

# Through-tube release (``pick.release: tube``): the arm goes from apple to apple, and in the
# ``release`` phase the carriage pulls clear while the apple goes down the tube. The faults that
# act on the links, the vacuum and the operator's commands, again on that path.
TUBE_YAML = "pick:\n  release: tube\n"
TUBE_POINTS = ("approach", "mid-approach", "detach", "transit", "mid-transit")


def through_the_tube(spec: FaultSpec, detected_by: str = "") -> FaultSpec:
    """``spec`` again with through-tube release, at the points of that path; ``detected_by``
    is added to its words for what that path sees besides."""
    return replace(
        spec,
        key=f"{spec.key}/tube",
        points=TUBE_POINTS,
        yaml=spec.yaml + TUBE_YAML,
        rule=spec.key,
        detected_by=f"{spec.detected_by}; {detected_by}" if detected_by else spec.detected_by,
    )


_ON_THE_TUBE_PATH = {
    "link-loss(pulse)": "",
    "link-loss(counter)": "",
    "vacuum-fail": "in the transit, a reading of the tube's watch below "
    "`pick.vacuum.min_running_kpa` before the tube reads clear",
    "stop": "",
    "e-stop": "",
}
FAULTS += tuple(
    through_the_tube(spec, _ON_THE_TUBE_PATH[spec.key])
    for spec in FAULTS
    if spec.key in _ON_THE_TUBE_PATH
)
FAULTS_BY_KEY = {spec.key: spec for spec in FAULTS}


@dataclass(frozen=True, slots=True)
class InjectionPoint:
    """Inject ``offset_s`` after the start of ``phase`` (its first start in the harvest)."""

    name: str
    phase: str
    offset_s: float = 0.0


POINTS: tuple[InjectionPoint, ...] = (
    InjectionPoint("detect", "detect"),
    InjectionPoint("approach", "approach"),
    # Half a control period off the 5 ms tick grid, so the order of same-time timers is moot.
    InjectionPoint("mid-approach", "approach", 0.1525),
    InjectionPoint("detach", "detach"),
    InjectionPoint("return", "return"),
    InjectionPoint("mid-return", "return", 0.1525),
    # Through-tube release: the apple's transit, while the carriage pulls clear.
    InjectionPoint("transit", "release"),
    InjectionPoint("mid-transit", "release", 0.1025),
)
POINTS_BY_NAME = {p.name: p for p in POINTS}


def cases() -> list[tuple[str, str]]:
    """Every (fault key, injection point name) of the matrix."""
    return [(spec.key, point) for spec in FAULTS for point in spec.points]


def kind_matches(spec: FaultSpec, kind: str | None) -> bool:
    """Whether ``kind`` (a ``FaultKind`` value, as records and events carry it) is one of the
    kinds that may end ``spec``."""
    return kind is not None and kind in {str(k) for k in spec.kinds}
