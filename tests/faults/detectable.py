"""When each fault became detectable: the latest moment the design's own rule must have seen it,
from the configuration, the session's events and the plant's trace (loop seconds).

The rules, one per fault, are listed in ``docs/safety.md`` ("How detectable is defined").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harvestd import feedback
from harvestd.carriage import CARRIAGE_STILL_M, CARRIAGE_STILL_WINDOW_S
from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import ArmModel, Joints, Point, forward, solve
from harvestd.control.laws import tracking_error
from harvestd.control.trajectory import QuinticYZ
from harvestd.drivers.sim.world import World
from harvestd.events import Event, PhaseEvent
from harvestd.motion import reference_for
from tests.faults.specs import FaultSpec

_MOTION_PHASES = ("home", "approach", "return")


@dataclass(slots=True)
class Mark:
    """One session event, when it happened, and the plant then: the counted steps and the
    true joints."""

    t_s: float
    event: Event
    counts: tuple[int, int]
    truth: Joints


def counted_joints(config: HarvestdConfig, counts: tuple[int, int]) -> tuple[float, float]:
    """pan, tilt (rad) the host computes from counter counts: the product's own rule."""
    return feedback.counted_joints(config.arm, *counts)


def pose_error_m(config: HarvestdConfig, mark: Mark) -> float:
    """How far the true tube mouth is from where the counted pan and tilt put it, metres."""
    links = ArmModel.from_config(config.arm).links
    pan, tilt = counted_joints(config, mark.counts)
    true = forward(links, mark.truth)
    counted = forward(links, Joints(pan, tilt, mark.truth.prismatic_m))
    return math.dist((true.x_m, true.y_m, true.z_m), (counted.x_m, counted.y_m, counted.z_m))


@dataclass(frozen=True, slots=True)
class Motion:
    """An approach or a return: when it started (and ended normally, or None), the counted
    steps at its start, and where it went (tube mouth, base frame; carriage, m)."""

    phase: str
    start_s: float
    end_s: float | None
    start_counts: tuple[int, int]
    target: Point
    carriage_target_m: float


def motions_of(config: HarvestdConfig, marks: list[Mark], targets: list[Point]) -> list[Motion]:
    """The approach and return motions of the run, from the phase marks. ``targets`` are the
    approach targets in the order of the approaches."""
    model = ArmModel.from_config(config.arm)
    release = forward(model.links, model.home)
    out: list[Motion] = []
    opened: Mark | None = None
    target = release
    approaches = 0
    for mark in marks:
        if not (
            is_phase(mark, ("approach", "return"), "start")
            or is_phase(mark, ("approach", "return"), "end")
        ):
            continue
        assert isinstance(mark.event, PhaseEvent)
        if mark.event.status == "start":
            if opened is not None:
                out.append(_motion(opened, None, target, model))
            if mark.event.phase == "approach":
                target = targets[min(approaches, len(targets) - 1)]
                approaches += 1
            else:
                # pick.release_carriage: home (the default) returns the whole arm home.
                target = release
            opened = mark
        elif opened is not None:
            out.append(_motion(opened, mark.t_s, target, model))
            opened = None
    if opened is not None:
        out.append(_motion(opened, None, target, model))
    return out


def _motion(mark: Mark, end_s: float | None, target: Point, model: ArmModel) -> Motion:
    assert isinstance(mark.event, PhaseEvent)
    return Motion(
        mark.event.phase,
        mark.t_s,
        end_s,
        mark.counts,
        target,
        solve(model, target).prismatic_m,
    )


def _reference(config: HarvestdConfig, motion: Motion) -> QuinticYZ:
    """The quintic the motion tracked, as ``move_to`` builds it (``reference_for``)."""
    model = ArmModel.from_config(config.arm)
    pan, tilt = counted_joints(config, motion.start_counts)
    return reference_for(config, model, pan, tilt, motion.target)


def _first_motion_at_or_after(motions: list[Motion], t_s: float) -> Motion | None:
    """The motion running at ``t_s`` (started at or before, not ended), else the next one."""
    for motion in motions:
        if motion.start_s <= t_s and (motion.end_s is None or motion.end_s > t_s):
            return motion
        if motion.start_s >= t_s:
            return motion
    return None


def _in_motion(motions: list[Motion], t_s: float) -> bool:
    return any(m.start_s <= t_s and (m.end_s is None or m.end_s > t_s) for m in motions)


def detectable_s(
    spec: FaultSpec,
    config: HarvestdConfig,
    inject_s: float,
    inject_counts: tuple[int, int],
    marks: list[Mark],
    motions: list[Motion],
    world: World,
) -> float | None:
    """The latest moment the design's rule for ``spec`` must have seen the fault (loop s), or
    None if nothing in this run could see it (it never mattered, or it cannot be seen)."""
    period = config.control.period_s
    supervisor_period = 1.0 / config.supervisor.rate_hz
    link = config.drivers.link
    budget = link.reply_timeout_ms / 1000.0 * (1 + link.retries)
    key = spec.rule_key
    if spec.kind == "stop" or key == "e-stop":
        return inject_s
    if key == "link-loss(counter)":
        # One staleness bound for every reader of the counter (``Feedback``): a read that does
        # not come within ``feedback_timeout_periods`` control periods is stale, and one whose
        # link fails sooner (the reply budget) is lost. In a motion the next tick reads within
        # a period; otherwise the supervisor's next round does.
        stale_s = config.control.feedback_timeout_periods * period
        next_read_s = period if _in_motion(motions, inject_s) else supervisor_period
        return inject_s + next_read_s + min(budget, stale_s)
    if key == "link-loss(pulse)":
        # Only the board can act on its own link's loss: its watchdog, from the last frame.
        last = world.pulse_board.last_frame_s
        return None if last is None else last + link.watchdog_ms / 1000.0
    if key == "camera-timeout":
        # The next capture: a survey's, or a pick's home check (the arm back home).
        captures = ("detect", "home_check")
        starts = [m.t_s for m in marks if is_phase(m, captures, "start") and m.t_s >= inject_s]
        return starts[0] + config.camera.capture_timeout_s if starts else None
    if key == "counter-stall":
        return _stall_seen_s(config, inject_s, inject_counts, motions)
    if key == "vacuum-fail":
        return _vacuum_fail_seen_s(config, inject_s, marks, world)
    if key == "tube-blocked":
        # Judged each control period from the transit's start, the detach's end.
        starts = [m.t_s for m in marks if is_phase(m, ("release",), "start") and m.t_s >= inject_s]
        return starts[0] + config.pick.tube.transit_timeout_s + period if starts else None
    if key == "lost-steps":
        return _home_check_seen_s(config, inject_s, marks)
    if key in ("valve-stuck", "air-loss"):
        return _carriage_fault_seen_s(config, inject_s, marks, motions, world)
    return None


def _vacuum_fail_seen_s(
    config: HarvestdConfig, inject_s: float, marks: list[Mark], world: World
) -> float | None:
    """The vacuum stops. Watched as it stops, the next read after the plant's pressure crosses a
    running vacuum's floor sees it: a pressure detach under way with a seal held (it reads the
    seal lost, then, ``detach.lost``, the floor each control period), or through the tube in
    the transit (the ``release`` phase: ``TubeWatch.through`` reads each period). Otherwise the
    next detach's check: when its hold ends (open loop) or its wait for a seal runs out
    (``seal_timeout_s`` from the vacuum going on, which with ``on_from: approach`` is as the
    approach sets off, but at least ``seal_least_s`` into the detach), at its next tick."""
    pick = config.pick
    detach = pick.detach
    period = config.control.period_s
    before = [e for e in world.vacuum.events if e.t_s <= inject_s]
    sealed = bool(before) and before[-1].kind in ("seal", "detach")
    floor = pick.vacuum.min_running_kpa
    crossed = next((s.t_s for s in world.trace if s.t_s >= inject_s and s.vacuum_kpa < floor), None)
    if detach.mode == "pressure" and sealed and _in_phase(marks, "detach", inject_s):
        return None if crossed is None else crossed + period
    if pick.release == "tube" and _in_phase(marks, "release", inject_s) and crossed is not None:
        # The watch judges until the tube reads clear, which a failing vacuum's fall passes
        # through on its way down: past that, the next detach finds it.
        ends = [m.t_s for m in marks if is_phase(m, ("release",), "end") and m.t_s >= inject_s]
        if not ends or crossed + period <= ends[0]:
            return crossed + period
    later = [m.t_s for m in marks if is_phase(m, ("detach",), "start") and m.t_s >= inject_s]
    if not later:
        return None
    start = later[0]
    if detach.mode == "open_loop":
        return start + detach.hold_s
    seal_by = start + detach.seal_timeout_s
    if pick.vacuum.on_from == "approach":
        set_off = [m.t_s for m in marks if is_phase(m, ("approach",), "start") and m.t_s <= start]
        seal_by = max(set_off[-1] + detach.seal_timeout_s, start + detach.seal_least_s)
    return seal_by + period


def _in_phase(marks: list[Mark], phase: str, t_s: float) -> bool:
    """Whether the session was in ``phase`` at ``t_s`` (its last start at or before, no end
    after that start yet)."""
    starts = [m.t_s for m in marks if is_phase(m, (phase,), "start") and m.t_s <= t_s]
    ends = [m.t_s for m in marks if is_phase(m, (phase,), "end") and m.t_s <= t_s]
    return bool(starts) and (not ends or ends[-1] < starts[-1])


def _home_check_seen_s(config: HarvestdConfig, inject_s: float, marks: list[Mark]) -> float | None:
    """The home check (``cycle.PickCycle._check_home``) runs at the start of a survey's
    ``detect`` and of a pick's ``home_check``, the arm at home: the first one that starts with
    the true mouth off the counted one by more than the limit sees it within one capture.
    (Lost steps out and back largely cancel, so the offset grows slowly and can sit near the
    limit; the finder's repeatability, 0.3 mm median at home, decides the trip there.)"""
    limit = config.pick.marker_check.home_limit_m
    for mark in marks:
        if mark.t_s < inject_s or not is_phase(mark, ("detect", "home_check"), "start"):
            continue
        if pose_error_m(config, mark) > limit:
            return mark.t_s + config.camera.capture_timeout_s
    return None


def _stall_seen_s(
    config: HarvestdConfig,
    inject_s: float,
    frozen: tuple[int, int],
    motions: list[Motion],
) -> float | None:
    """The first control tick, in the first motion from the stall on, at which the counted
    (frozen) (y, z) is beyond the tracking-error limit from the reference."""
    motion = _first_motion_at_or_after(motions, inject_s)
    if motion is None:
        return None
    model = ArmModel.from_config(config.arm)
    reference = _reference(config, motion)
    pan, tilt = counted_joints(config, frozen)
    period = config.control.period_s
    limit = config.control.tracking_error_limit_m
    horizon = reference.duration_s + config.control.settle_timeout_s
    for k in range(1, math.ceil(horizon / period) + 2):
        t = motion.start_s + k * period
        if t < inject_s:
            continue
        e_y, e_z = tracking_error(model.links, pan, tilt, reference.sample(k * period))
        if math.hypot(e_y, e_z) > limit:
            return t
    return None


def _carriage_fault_seen_s(
    config: HarvestdConfig,
    inject_s: float,
    marks: list[Mark],
    motions: list[Motion],
    world: World,
) -> float | None:
    """A carriage that does not obey. In a motion from the fault on whose carriage never came to
    rest within the most lenient arrival the motion accepts (3 x ``prismatic_tolerance_m``,
    plus the transducer's error): one tick after t_f + ``settle_timeout_s``. While holding: one
    supervisor period after the true carriage has moved more than ``carriage_drift_m`` plus
    the transducer's error (two readings) from where it stopped. The earliest of these."""
    control = config.control
    sim = config.sim.carriage
    sensor_error = 3.0 * sim.transducer_noise_m + sim.transducer_resolution_m / 2.0
    candidates: list[float] = []
    for motion in motions:
        if motion.end_s is not None and motion.end_s <= inject_s:
            continue
        give_up = motion.start_s + _reference(config, motion).duration_s + control.settle_timeout_s
        near = 3.0 * control.prismatic_tolerance_m + sensor_error
        window = [
            (s.t_s, s.carriage_m)
            for s in world.trace
            if max(motion.start_s, inject_s) - CARRIAGE_STILL_WINDOW_S <= s.t_s <= give_up
        ]
        if not _came_to_rest_near(window, motion.carriage_target_m, near, sensor_error):
            candidates.append(give_up + control.period_s)
            break
    bound = config.supervisor.carriage_drift_m + 2.0 * sensor_error
    supervisor_period = 1.0 / config.supervisor.rate_hz
    for begin, end in _hold_intervals(marks):
        held = _carriage_at(world, begin)
        if held is None or (end is not None and end <= inject_s):
            continue
        for sample in world.trace:
            if sample.t_s < max(begin, inject_s) or (end is not None and sample.t_s >= end):
                continue
            if abs(sample.carriage_m - held) > bound:
                candidates.append(sample.t_s + supervisor_period)
                break
    return min(candidates, default=None)


def _came_to_rest_near(
    samples: list[tuple[float, float]], target_m: float, near_m: float, sensor_error_m: float
) -> bool:
    """Whether the true carriage (``(t, position)`` samples) came to rest within ``near_m`` of
    the target, as leniently as the motion could have judged it from its readings (spread under
    ``CARRIAGE_STILL_M``, plus the sensor's error, over ``CARRIAGE_STILL_WINDOW_S``): the most
    lenient arrival a motion accepts. Passing through at speed is not arriving."""
    if not samples:
        return False
    times = np.array([t for t, _ in samples])
    positions = np.array([p for _, p in samples])
    still_m = CARRIAGE_STILL_M + sensor_error_m
    first = np.searchsorted(times, times - CARRIAGE_STILL_WINDOW_S)
    for i in np.flatnonzero(np.abs(positions - target_m) <= near_m):
        if times[i] - times[0] < CARRIAGE_STILL_WINDOW_S:
            continue  # not a whole window of samples yet
        span = positions[first[i] : i + 1]
        if span.max() - span.min() < still_m:
            return True
    return False


def _hold_intervals(marks: list[Mark]) -> list[tuple[float, float | None]]:
    """Where the carriage must hold: from the end of each motion (homing included) to the start
    of the next one."""
    ends = [m.t_s for m in marks if is_phase(m, _MOTION_PHASES, "end")]
    starts = [m.t_s for m in marks if is_phase(m, _MOTION_PHASES, "start")]
    out: list[tuple[float, float | None]] = []
    for end in ends:
        later = [s for s in starts if s > end]
        out.append((end, min(later) if later else None))
    return out


def is_phase(mark: Mark, phases: tuple[str, ...], status: str) -> bool:
    ev = mark.event
    return isinstance(ev, PhaseEvent) and ev.phase in phases and ev.status == status


def _carriage_at(world: World, t_s: float) -> float | None:
    for sample in world.trace:
        if sample.t_s >= t_s:
            return sample.carriage_m
    return None
