"""The pick cycle, step by step: homing, a survey (detect, plan), a pick (approach, detach,
then return and release at home, or, with ``pick.release: tube``, the apple down the tube while
the carriage pulls clear; retried on a failed seal), the walk of a pick queue and a whole
harvest.

Each step fires its trigger on the session and runs as the session's motion; the session's
state refuses a step once a fault or a stop holds it. Commands reach these through the session
(``PickSession``), which admits them; nothing here checks who may run.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Coroutine, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeVar

import structlog

from harvestd.control.kinematics import Joints, Point, forward, solve
from harvestd.control.loop import LoopCounts
from harvestd.detach import DetachOutcome, DetachResult, detach, holding
from harvestd.drivers.interfaces import Frame
from harvestd.errors import (
    DriverError,
    Fault,
    NotReady,
    PickLogError,
    ResetRefused,
    UnreachableError,
)
from harvestd.lookout import Look, Lookout
from harvestd.measure import HomeReference, judge, judge_home, take_home_reference
from harvestd.motion import MotionResult, Zone, move_to
from harvestd.perception.marker import MarkerNotSeen
from harvestd.planner import (
    PickOrder,
    Plan,
    Rejected,
    Sighting,
    Target,
    clear_pose,
    plan,
    replan,
    target_for,
)
from harvestd.records import XYZ, Miss, PickRecord, SessionRecord
from harvestd.tasks import owned
from harvestd.truth import POINT_REACH_M, true_error, tube_to_apple
from harvestd.tube import TubeWatch

if TYPE_CHECKING:
    from harvestd.session import PickSession

log = structlog.get_logger(__name__)
T = TypeVar("T")


@dataclass(slots=True)
class HarvestSummary:
    """One harvest or pick command: every record it wrote (as the pick log has them, the
    attempt a fault or a stop ended included) and the planner's reasons for the targets it
    rejected."""

    session: SessionRecord
    records: list[PickRecord] = field(default_factory=list)
    rejected: list[str] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class QueuePlace:
    """A pick's place in the queue it was walked in: the queue's order, its 1-based position,
    and whether it is the queue's last (through-tube release leaves the vacuum running for the
    next)."""

    order: PickOrder
    index: int
    last: bool


class PickCycle:
    """The steps of the work, on one session."""

    def __init__(self, session: PickSession) -> None:
        self.s = session
        self._failed_at: list[tuple[float, float, float]] = []  # apples that failed a pick
        self.last_survey_s: dict[str, float] = {}  # detect and plan time of the last survey
        self.loop_timing: dict[str, float] = {}  # the control loop's, over the last move
        self.loop_counts = LoopCounts()  # the control loop's ticks and overruns, every move
        self.target_base_m: tuple[float, float, float] | None = None  # of the running pick
        self._vacuum_kept = False  # left running after a pick for the next one (tube)
        self.home_reference: HomeReference | None = None  # the marker at the declared home
        self._home_checked = False  # the home check passed since the arm last moved
        self.lookout = Lookout(session.config, session.robot, session.locate)
        self.seen_s = -math.inf  # when the frame of the last queue's plan was taken (loop s)
        self._picked: list[tuple[float, XYZ]] = []  # when each apple was picked, and where

    # -- homing and reset -----------------------------------------------------------------------

    async def home(self, *, declare: bool = False) -> None:
        """Bring the arm home. The first time, or with ``declare`` (the operator has put the arm
        at its home pose), the present pose is declared home: the pulse counter has no absolute
        reference. Otherwise the arm is driven home, which the table forbids once a fault may
        have cost counts, until home is declared again. Declared, this also leaves ``faulted``
        (a reset whose fault check sees the declared counts)."""
        s = self.s
        if declare and s.state == "faulted":
            # Counts a fault left past a joint limit hold the fault; declared, they are gone.
            await self.reset(declare_home=True)
        declaring = declare or not s.counter_zeroed
        try:
            await s.fire("declare_home" if declaring else "go_home")
        except NotReady:
            if s.reference_lost is not None:
                raise NotReady(
                    f"pan/tilt reference lost ({s.reference_lost.reason}): put the arm at its "
                    "home pose and home with declare (harvestd home --declare)",
                    s.reference_lost,
                ) from None
            raise
        async with s.ends_work():
            await s.run_motion("home", self._go_home(declaring))
        await s.fire("home_reached")

    async def _go_home(self, declaring: bool) -> None:
        s = self.s
        await s.robot.vacuum.set(s.config.pick.vacuum.safe_state == "on")
        if declaring:
            # Pan and tilt have no absolute reference: where they are now is home. The
            # carriage does: send it home and wait until it is there.
            await s.feedback.zero_at_home()
            s.counter_zeroed = True
            s.reference_lost = None
            await s.carriage.move(s.model.home.prismatic_m, s.config.control.prismatic_timeout_s)
            await self._take_home_reference()
            return
        await self._move_arm(forward(s.model.links, s.model.home))
        self._home_checked = False
        await self._check_home()

    # -- the home check (``measure``: the marker at home against the declared home's) -----------

    def _home_checking(self) -> bool:
        s = self.s
        check = s.config.marker.fitted and s.config.pick.marker_check.home_check
        return check and s.find_marker is not None

    async def _take_home_reference(self) -> None:
        s = self.s
        self.home_reference = None
        self._home_checked = False
        if not self._home_checking() or s.find_marker is None:
            return
        try:
            ref = await take_home_reference(s.config, s.robot, s.feedback, s.find_marker)
        except DriverError as exc:
            # The camera failing is the survey's fault to raise, when a survey needs it: homing
            # goes on, without the check, as for a marker not seen.
            ref = MarkerNotSeen(f"the camera failed: {type(exc).__name__}: {exc}")
        if isinstance(ref, MarkerNotSeen):
            log.warning("home_check_off", reason=f"marker not seen at home: {ref.reason}")
            return
        limit = s.config.pick.marker_check.home_limit_m
        if ref.spread_m > HOME_SPREAD_OF_LIMIT * limit:
            # Frames of the same pose disagree by a good share of the limit (a small marker in a
            # coarse picture): checks against it would trip on the finder's own noise.
            log.warning(
                "home_check_off",
                reason=f"the marker's frames at home spread {ref.spread_m * 1e3:.2f} mm, over "
                f"{HOME_SPREAD_OF_LIMIT:.0%} of pick.marker_check.home_limit_m "
                f"({limit * 1e3:.1f} mm)",
            )
            return
        self.home_reference = ref
        self._home_checked = True
        log.info("home_reference", spread_m=ref.spread_m, seen=ref.seen)

    async def _check_home(self, frame: Frame | None = None) -> None:
        """The home check on ``frame`` (else one captured now), the arm counted at home: a
        ``Fault`` (``marker_mismatch``) if the marker is off the declared home's
        (``measure.judge_home``). Nothing to check against (no marker, no reference), pan or
        tilt not at home, or the marker not seen: it passes, logged."""
        s = self.s
        ref = self.home_reference
        if ref is None or s.find_marker is None or not self._home_checking():
            return
        q = await s.feedback.read(asyncio.get_running_loop().time())
        home = s.model.home
        if max(abs(q.pan_rad - home.pan_rad), abs(q.tilt_rad - home.tilt_rad)) > _AT_HOME_RAD:
            log.info("home_check_skipped", reason="pan or tilt not at home")
            return
        found = await s.find_marker(frame if frame is not None else await s.robot.camera.capture())
        if isinstance(found, MarkerNotSeen):
            log.info("home_check_skipped", reason=found.reason)
            return
        offset = judge_home(ref, found, q.prismatic_m, s.config.pick)
        self._home_checked = True
        log.debug("home_check", offset_m=offset)

    async def reset(self, *, declare_home: bool = False) -> None:
        """From faulted or stopped to unhomed; the arm must be homed again before it picks.

        With ``declare_home`` the operator has put pan and tilt at their home pose by hand: the
        counter is zeroed there before the fault check, so counts that a fault left past a
        joint limit (or off after a lost reference) no longer hold the session faulted."""
        s = self.s
        if s.state not in ("faulted", "stopped"):
            raise NotReady(f"reset only from faulted or stopped, not {s.state}")
        if s.fault is not None and not s.fault.kind.resettable:
            raise ResetRefused(
                f"cannot reset {s.fault.kind}: restart harvestd ({s.fault.reason})", s.fault
            )
        try:
            await s.flush_unlogged()  # what the pick log could not take goes in first
        except PickLogError as exc:
            raise ResetRefused(f"cannot reset: the pick log still fails: {exc}", s.fault) from exc
        s.carriage.reset()  # the arm is homed again before it moves; so is the carriage
        self.lookout.forget()  # the tree may have changed under the fault
        if declare_home:
            try:
                await s.feedback.zero_at_home()
            except Fault as exc:
                raise ResetRefused(f"cannot reset: cannot declare home: {exc}", exc) from exc
            s.reference_lost = None
            s.counter_zeroed = False  # the next homing declares again, moving pan/tilt not
        supervisor = s.supervisor
        cause = await supervisor.check()
        if cause is not None:
            raise ResetRefused(f"cannot reset: the fault persists: {cause.reason}", cause)
        supervisor.rearm()
        s.fault = None
        await s.trigger("clear")  # not fire: that refuses anything from a halted state

    async def ready(self) -> None:
        """Refused while halted; busy unless idle; homed first if not yet."""
        s = self.s
        s.refuse_if_halted()
        if s.state == "unhomed":
            await self.home()
        if s.state != "idle":
            raise NotReady(f"busy: state is {s.state}")

    # -- a survey and a pick --------------------------------------------------------------------

    async def survey(self, look: Look | None = None) -> Plan:
        """Detect and plan from one frame: the pick queue and what was rejected. Given a
        ``look`` (``pick.lookout``), its frame is already detected: the plan is made from it,
        less the apples picked since it was taken, and the detect phase takes no time."""
        s = self.s
        await self.ready()
        loop = asyncio.get_running_loop()
        self.last_survey_s = {}
        async with s.ends_work():
            await s.fire("detect")
            t0 = loop.time()
            if look is None:
                sightings = await s.run_motion("detect", self._sight())
                checked = self.last_survey_s.get("home_check", 0.0)
                self.last_survey_s["detect"] = loop.time() - t0 - checked
            else:
                sightings = self._not_picked_since(look)
                self.seen_s = look.taken_s
                self.last_survey_s["detect"] = 0.0
            await s.fire("detected")
            t0 = loop.time()
            result = await s.run_motion("plan", self._plan(sightings))
            self.last_survey_s["plan"] = loop.time() - t0
            await s.fire("planned")
        for r in result.rejected:
            log.info("target_rejected", centre=r.sighting.centre_base_m, reason=r.reason)
        return result

    async def _sight(self) -> list[Sighting]:
        """The survey's frame, taken at home: the home check's first (``_check_home``), then
        the detector's."""
        frame = await self.s.robot.camera.capture()
        self.seen_s = asyncio.get_running_loop().time()
        if self.home_reference is not None:
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            await self._check_home(frame)
            self.last_survey_s["home_check"] = loop.time() - t0
        return await self.s.locate(frame)

    def _not_picked_since(self, look: Look) -> list[Sighting]:
        """``look``'s sightings less those of apples picked after it was taken."""
        near = self.s.config.planner.merge_distance_m
        gone = [where for t, where in self._picked if t > look.taken_s]
        return [
            s for s in look.sightings if all(math.dist(s.centre_base_m, g) >= near for g in gone)
        ]

    def _newer_look(self) -> Look | None:
        """The newest look, if it was taken after the frame of the last queue's plan."""
        look = self.lookout.latest
        return look if look is not None and look.taken_s > self.seen_s else None

    def _recheck(self, target: Target) -> tuple[Target, Target | None] | None:
        """``target`` as the newest look sees it, if one came after its queue's frame: as it
        was (seen there, or the arm hid it); re-aimed where its apple is now (moved), with the
        queue's target for the retries (a swaying apple is seen wherever the frame caught it);
        or None (gone, or moved out of reach: passed over)."""
        look = self._newer_look()
        if look is None:
            return target, None
        config = self.s.config
        verdict, now = look.check(
            target, config.pick.lookout.moved_m, config.planner.merge_distance_m
        )
        was = target.sighting.centre_base_m
        if verdict == "gone":
            log.info("target_gone", centre=was)
            return None
        if verdict != "moved":
            return target, None
        moved = target_for(config, self.s.model, now)
        if isinstance(moved, Rejected):
            log.info("target_moved_out_of_reach", centre=now.centre_base_m, reason=moved.reason)
            return None
        log.info("target_moved", was=was, now=now.centre_base_m)
        return moved, target

    async def _plan(self, sightings: list[Sighting]) -> Plan:
        here = await self.s.feedback.read(asyncio.get_running_loop().time())
        return plan(self.s.config, sightings, here, self._release_after)

    def _release_after(self, q: Joints) -> Joints:
        """Where the arm goes after a pick whose approach ended at ``q``: clear of the canopy
        with through-tube release, else home to release."""
        config = self.s.config
        if config.pick.release == "tube":
            return clear_pose(q, config.pick.tube.clear_m, config.arm.prismatic.min_m)
        home = self.s.model.home
        keep = config.pick.release_carriage != "home"
        return Joints(home.pan_rad, home.tilt_rad, q.prismatic_m if keep else home.prismatic_m)

    async def pick_at(
        self,
        point: Point,
        *,
        target: Target | None = None,
        shared_s: Mapping[str, float] = {},
        place: QueuePlace | None = None,
        retry: Target | None = None,
    ) -> PickRecord:
        """Pick with the tube mouth sent to ``point`` (base frame). Raises ``UnreachableError``
        before anything moves (its record written); a fault ends in ``faulted`` with a record
        written. ``shared_s``: phase times this pick is charged from a survey that served
        several; ``place``: its place in a walked queue; ``retry``: where the retries go
        instead (the queue's estimate of an apple a look saw elsewhere)."""
        s = self.s
        record = s.new_record("fault")
        record.target_base_m = (point.x_m, point.y_m, point.z_m)
        record.phases_s.update(shared_s)
        if place is not None:
            record.pick_order, record.queue_index = place.order, place.index
        if target is not None:
            record.target_camera_m = target.sighting.centre_camera_m
            record.detection_score = target.sighting.score
        try:
            solve(s.model, point)  # refuse before anything moves (and before homing)
        except UnreachableError as exc:
            record.outcome, record.fault = "unreachable", str(exc)
            await s.write(record)
            raise
        await self.ready()
        self.target_base_m = record.target_base_m
        try:
            with structlog.contextvars.bound_contextvars(pick_id=record.pick_id):
                async with s.ends_work(record):
                    last = place is None or place.last
                    aims = [(point, self._aimed_at(point, target))]
                    if retry is not None:
                        aims.append((retry.point, self._aimed_at(retry.point, retry)))
                    await self._attempts(aims, record, last)
                    await s.write(record)
        finally:
            self.target_base_m = None
        return record

    def _aimed_at(self, point: Point, target: Target | None) -> tuple[XYZ, float]:
        """The apple's centre as the planner estimated it (else the point sent to), and how far
        its true centre may be from that (``truth.py``), metres."""
        near = self.s.config.planner.merge_distance_m
        if target is not None:
            return target.sighting.centre_base_m, near
        return (point.x_m, point.y_m, point.z_m), near + POINT_REACH_M

    async def _timed(self, record: PickRecord, phase: str, work: Coroutine[Any, Any, T]) -> T:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        try:
            return await self.s.run_motion(phase, work)
        finally:
            record.phases_s[phase] = record.phases_s.get(phase, 0.0) + loop.time() - t0

    async def _move_arm(
        self, target: Point, *, trace: bool = False, zone: Zone | None = None
    ) -> MotionResult:
        s = self.s
        motion = await move_to(
            s.config,
            s.robot,
            s.feedback,
            s.carriage,
            target,
            record_trace=trace,
            counts=self.loop_counts,
            zone=zone,
        )
        self.loop_timing = motion.timing
        return motion

    async def _attempts(
        self, aims: list[tuple[Point, tuple[XYZ, float]]], record: PickRecord, last: bool = True
    ) -> None:
        """Approach and detach until the apple is picked or the retries are spent. ``aims``:
        where the first attempt goes, and where the retries go if they differ; each with the
        apple's estimated centre and how far off it may be (``_aimed_at``). ``last``: no pick
        follows in the queue (through-tube release switches the vacuum off after it)."""
        s = self.s
        tube = s.config.pick.release == "tube"
        traces = s.record_traces
        retries = s.config.pick.detach.retries
        for attempt in range(1, retries + 2):
            point, aimed_at = aims[min(attempt, len(aims)) - 1]
            record.attempt = attempt
            record.target_base_m = self.target_base_m = (point.x_m, point.y_m, point.z_m)
            await s.fire("approach")
            if attempt == 1 and not self._home_checked and self.home_reference is not None:
                await self._timed(record, "home_check", self._check_home())
            self._home_checked = False  # the arm moves now
            vacuum_on_s = None
            if s.config.pick.vacuum.on_from == "approach":
                await s.robot.vacuum.set(True)
                vacuum_on_s = asyncio.get_running_loop().time()
            motion = await self._timed(record, "approach", self._move_arm(point, trace=traces))
            record.joints_target = _joints_tuple(motion.joints_target)
            record.joints_final = _joints_tuple(motion.joints_final)
            record.approach_error_m = motion.error_m
            record.trace = motion.trace
            if s.config.pick.measure != "off":
                await self._timed(record, "marker", self._marker_check(point, record))
            await s.fire("arrived")
            if s.truth is not None:  # the detach starts now
                record.true_error = true_error(s.truth, (point.x_m, point.y_m, point.z_m))
                standoff = s.config.planner.standoff_m
                record.tube_to_apple = tube_to_apple(s.truth, s.model, standoff, *aimed_at)
            async with TubeWatch(s.config, s.robot) if tube else contextlib.nullcontext() as watch:
                # The frame is taken while the arm stands at the apple for the detach.
                self.lookout.look(motion.joints_final)
                result = await self._timed(
                    record, "detach", detach(s.config, s.robot, s.carriage, vacuum_on_s)
                )
                outcome: DetachOutcome = result.outcome
                if watch is None and outcome == "no_seal" and attempt <= retries:
                    await s.fire("unsealed")  # nothing to carry home
                elif watch is None:
                    outcome = await self._hold_and_return(record, result)
                else:
                    at = motion.joints_target
                    outcome = await self._down_the_tube(record, watch, at, result, last)
            if outcome == "detached":
                record.outcome = "picked"
                self._picked.append((asyncio.get_running_loop().time(), aimed_at[0]))
                return
            record.outcome = outcome  # no_seal or slipped
            log.info("pick_retry", outcome=outcome, attempt=attempt)

    async def _marker_check(self, point: Point, record: PickRecord) -> None:
        """``pick.measure``: the tube mouth by the marker, its error against ``point`` into
        ``record``, then ``measure.judge``'s verdict: a fault, a final move, or nothing. A
        marker not seen (a leaf in front of it) leaves the error unknown and the pick going."""
        found = await self.s.measure_tube()
        if isinstance(found, MarkerNotSeen):
            log.info("marker_not_seen", reason=found.reason)
            return
        wanted = (point.x_m, point.y_m, point.z_m)
        record.marker_error = Miss.between(found.by_marker_m, wanted)
        shifted = judge(found, wanted, self.s.config.pick)
        if shifted is not None:
            await self._move_arm(Point(*shifted))

    async def _hold_and_return(self, record: PickRecord, result: DetachResult) -> DetachOutcome:
        """The paper's path: carry the apple home at the mouth and release it there."""
        s = self.s
        await s.fire("detach_done")
        release = self._release_after(Joints(0.0, 0.0, result.carriage_m))
        held, off_s = await self._timed(record, "return", self._return(release))
        await s.fire("returned")
        outcome = result.outcome
        if outcome == "detached" and held is False:
            outcome = "slipped"
        await self._timed(record, "release", self._release(off_s))
        await s.fire("released")
        return outcome

    async def _return(self, release: Joints) -> tuple[bool | None, float]:
        """The move to joints ``release`` with the apple at the mouth, the vacuum switched off
        on the way once the mouth is within ``pick.vacuum.release_zone_m`` of it, else on
        arrival: whether the tube held an apple just before (``holding``), and when it went off
        (loop s). The mouth only comes nearer from there, so the apple drops within the zone."""
        zone = Zone(self.s.config.pick.vacuum.release_zone_m)
        async with owned(self._let_go(zone.entered), "harvestd-let-go") as letting_go:
            await self._move_arm(forward(self.s.model.links, release), zone=zone)
            zone.entered.set()  # arrived: now at the latest
            return await letting_go

    async def _let_go(self, now: asyncio.Event) -> tuple[bool | None, float]:
        await now.wait()
        held = await holding(self.s.config, self.s.robot)
        await self.s.robot.vacuum.set(False)
        return held, asyncio.get_running_loop().time()

    async def _release(self, off_s: float) -> None:
        """The apple's drop: ``pick.vacuum.release_s`` from the vacuum going off at ``off_s``
        (loop s), of which the return may have spent some or all."""
        left = off_s + self.s.config.pick.vacuum.release_s - asyncio.get_running_loop().time()
        await asyncio.sleep(max(0.0, left))

    async def _down_the_tube(
        self, record: PickRecord, watch: TubeWatch, at: Joints, result: DetachResult, last: bool
    ) -> DetachOutcome:
        """Through-tube release, after a detach with the mouth at joints ``at``: the carriage
        pulls clear while the apple goes down the tube; the tube's pressure (``TubeWatch``)
        says whether one went (``detached``) or none (``no_seal``). The vacuum stays running
        for the next pick unless ``last``. Timed as the pick's ``release`` phase."""
        s = self.s
        watch.detach_ended(result.outcome != "no_seal", result.separated)
        await s.fire("into_tube")
        deadline = asyncio.get_running_loop().time() + s.config.pick.tube.transit_timeout_s
        went = await self._timed(
            record, "release", self._transit(watch, at, result, deadline, last)
        )
        await s.fire("tube_clear")
        return "detached" if went else "no_seal"

    async def _transit(
        self, watch: TubeWatch, at: Joints, result: DetachResult, deadline_s: float, last: bool
    ) -> bool:
        s = self.s
        await s.robot.vacuum.set(True)  # it carries the apple; and the tube is watched with it
        self._vacuum_kept = True
        clear = self._release_after(at).prismatic_m
        if clear < result.carriage_m:  # a pressure detach may have pulled back further
            await s.carriage.pull_to(
                clear, s.config.control.prismatic_timeout_s, s.config.pick.tube.pull_lead_m
            )
        went = await watch.through(deadline_s)
        if last:
            await self._vacuum_off()
        return went

    async def _vacuum_off(self) -> None:
        await self.s.robot.vacuum.set(False)
        self._vacuum_kept = False

    # -- queues and harvests --------------------------------------------------------------------

    async def walk(
        self, queue: list[Target], share: Mapping[str, float], order: PickOrder = "detection"
    ) -> None:
        """Pick every target of ``queue`` in order (an unreachable one is recorded and passed
        over), each checked first against the newest look (``_recheck``); a fault or a stop ends
        the walk by raising. ``order``: the queue's (``plan``).
        With through-tube release each pick starts where the last one left the arm, so after
        a failed pick the rest is re-ordered from the arm's pose (``planner.replan``)."""
        s = self.s
        left = list(queue)
        index = 0
        while left:
            checked = self._recheck(left.pop(0))
            if checked is None:
                continue
            target, retry = checked
            index += 1
            place = QueuePlace(order, index, last=not left)
            try:
                record = await self.pick_at(
                    target.point, target=target, shared_s=share, place=place, retry=retry
                )
            except UnreachableError as exc:
                log.info("target_unreachable", reason=str(exc))
                continue
            if record.outcome != "picked":
                self._failed_at.append(target.sighting.centre_base_m)
                if left and s.config.pick.release == "tube":
                    replanned = await self._replan(left)
                    left, order = replanned.queue, replanned.order
        if self._vacuum_kept:  # its last pick was passed over
            async with s.ends_work():
                await s.run_motion("release", self._vacuum_off())

    async def _replan(self, left: list[Target]) -> Plan:
        """The rest of the queue re-ordered from where the arm is now."""
        s = self.s
        async with s.ends_work():
            here = await s.run_motion("plan", s.feedback.read(asyncio.get_running_loop().time()))
        return replan(s.config, left, here, self._release_after)

    async def pick_seen(self, summary: HarvestSummary) -> None:
        """One survey, then every target of its queue in the planner's order; raises
        ``UnreachableError`` if apples are in view but none is reachable."""
        survey = await self.survey()
        summary.rejected.extend(r.reason for r in survey.rejected)
        if not survey.queue and survey.rejected:
            first = survey.rejected[0].reason
            raise UnreachableError(
                "target", None, "a reachable apple", f"{len(survey.rejected)} in view: {first}"
            )
        await self.walk(survey.queue, self.survey_share(len(survey.queue)), survey.order)

    def survey_share(self, picks: int) -> dict[str, float]:
        """Each of ``picks`` picks' share of the last survey's detect and plan time (s)."""
        return {p: t / picks for p, t in self.last_survey_s.items()} if picks else {}

    def _tries_at(self, target: Target) -> int:
        """Failed picks so far at this apple (sightings within the merge distance)."""
        near = self.s.config.planner.merge_distance_m
        centre = target.sighting.centre_base_m
        return sum(math.dist(where, centre) < near for where in self._failed_at)

    async def harvest(self, summary: HarvestSummary, limit: int) -> None:
        """Detect, plan and pick until nothing reachable is left or ``limit`` attempts; a
        section with nothing left to pick is left for the next (the platform advances once)."""
        s = self.s
        advanced = False
        tries = s.config.pick.max_attempts_per_apple
        while s.session.picks_attempted < limit:
            look = self._newer_look()
            survey = await self.survey(look)
            fresh = [t for t in survey.queue if self._tries_at(t) < tries]
            if not fresh and look is not None:
                # The look saw nothing left, and the arm stood in front of part of the tree:
                # a survey of its own sees all of it.
                survey = await self.survey()
                fresh = [t for t in survey.queue if self._tries_at(t) < tries]
            summary.rejected.extend(r.reason for r in survey.rejected)
            if not fresh:
                if s.robot.platform is None or advanced:
                    return
                advanced = True
                if s.config.pick.release == "tube":
                    await self.home()  # the arm is where its last pick left it
                await s.robot.platform.advance()  # what is left here cannot be picked
                self._failed_at.clear()
                self._picked.clear()  # only picks after a look's frame count, and none is left
                self.lookout.forget()
                continue
            advanced = False
            queue = fresh[: limit - s.session.picks_attempted]
            # One survey served them, in its order (a part of a tour keeps the tour's order).
            await self.walk(queue, self.survey_share(len(queue)), survey.order)


# A home reference whose frames spread more than this share of the home check's limit is too
# noisy to check against (the check is left off, and says so).
HOME_SPREAD_OF_LIMIT = 0.5
_AT_HOME_RAD = math.radians(0.05)  # counted pan and tilt this close to home: the arm is home


def _joints_tuple(q: Joints) -> tuple[float, float, float]:
    return (math.degrees(q.pan_rad), math.degrees(q.tilt_rad), q.prismatic_m)


__all__ = ["HarvestSummary", "PickCycle", "QueuePlace"]
