"""Through-tube release on the simulated robot: the apple goes down the tube and the arm goes
on to the next without going home; a blocked tube, a stop and an e-stop in the transit end in
the safe state; a failed pick re-plans the rest of the tour."""

from __future__ import annotations

import asyncio
import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest

from harvestd import clock
from harvestd.config import HarvestdConfig
from harvestd.control.kinematics import ArmModel, Joints
from harvestd.drivers.sim.backend import open_sim_robot
from harvestd.drivers.sim.scene import Apple, AppleState
from harvestd.errors import LinkLost
from harvestd.events import Event, PhaseEvent
from harvestd.fsm import mermaid
from harvestd.planner import Sighting, clear_pose, order_queue, plan
from harvestd.records import PickRecord
from harvestd.tube import Opening, TubeWatch
from tests.pick.pickrig import Rig, config_from, rig

APPLES_M = ((1.00, 0.02, 0.12), (1.02, 0.22, -0.06))
GHOST_M = (0.98, 0.12, 0.02)  # a sighting with no apple there
# Half the D435i's resolution, same field of view: the frame renders faster.
# No marker plate: at home it would hide one of the two apples hung below from the camera.
TUBE_YAML = """
marker:
  fitted: false
pick:
  release: tube
sim:
  seed: 3
camera:
  intrinsics: {width_px: 640, height_px: 360, fx_px: 455.0, fy_px: 455.0, cx_px: 320.0,
               cy_px: 180.0}
"""


def _hang(r: Rig, apples: tuple[tuple[float, float, float], ...] = APPLES_M) -> list[Apple]:
    hung = [Apple(i, np.array(c), 0.04, (190, 40, 40)) for i, c in enumerate(apples)]
    r.robot.world.replace_apples(hung)
    r.robot = dataclasses.replace(r.robot, platform=None)
    r.session.robot = r.robot  # the harvest ends with the tree
    return hung


def _pulses_after(r: Rig, t_s: float) -> list[float]:
    return [
        s.t_s for s in r.robot.world.trace if s.t_s > t_s and (s.pan_pulse_hz or s.tilt_pulse_hz)
    ]


def test_the_state_machine_shows_the_tube_path() -> None:
    diagram = mermaid()
    assert "detaching --> transiting: into_tube" in diagram
    assert "transiting --> idle: tube_clear" in diagram
    assert "transiting --> faulted: fault" in diagram
    assert "transiting --> stopped: halt" in diagram


def test_a_tube_harvest_sends_each_apple_to_the_bin_and_never_goes_home_between() -> None:
    config = config_from(TUBE_YAML)

    async def main() -> tuple[Rig, list[PickRecord], list[Apple], float]:
        async with rig(config) as r:
            apples = _hang(r)
            await r.session.home()
            summary = await r.session.harvest(len(APPLES_M))
            world = r.robot.world
            await asyncio.sleep(0.05)
            world.advance_to(asyncio.get_running_loop().time())
            return r, summary.records, apples, world.now_s

    r, records, apples, _ = clock.run(main(), realtime=False)
    world = r.robot.world
    assert [rec.outcome for rec in records] == ["picked"] * 2
    assert all(a.state is AppleState.HARVESTED for a in apples)
    assert world.bin_count == 2  # what the robot counted is what the plant's bin counted
    states = r.states()
    assert "transiting" in states
    assert "returning" not in states
    assert "releasing" not in states
    for index, rec in enumerate(records, start=1):
        assert "return" not in rec.phases_s
        assert rec.phases_s["release"] > 0.0
        assert rec.pick_order in ("tour", "detection")
        assert rec.queue_index == index
    assert not world.vacuum.on  # off once the queue is done
    # Between the first detach and the last approach's end the mouth never came near home.
    marks = list(world.trace)
    first_seal = next(e.t_s for e in world.vacuum.events if e.kind == "seal")
    last_seal = [e.t_s for e in world.vacuum.events if e.kind == "seal"][-1]
    nearest = min(
        math.dist(
            world.arm.mouth(s.pan_joint_rad, s.tilt_joint_rad, s.carriage_m), world.home_mouth
        )
        for s in marks
        if first_seal <= s.t_s <= last_seal
    )
    assert nearest > 0.1


def test_the_tour_starts_from_where_the_arm_is() -> None:
    config = HarvestdConfig()
    model = ArmModel.from_config(config.arm)
    near = Joints(math.radians(20.0), math.radians(-15.0), 0.20)
    far = Joints(math.radians(-20.0), math.radians(15.0), 0.20)
    mid = Joints(0.0, 0.0, 0.20)
    sightings = [Sighting((0.0, 0.0, 0.0), _centre_for(model, q), 0.9) for q in (far, mid, near)]

    def after(q: Joints) -> Joints:
        return clear_pose(q, config.pick.tube.clear_m, config.arm.prismatic.min_m)

    from_near = plan(config, sightings, clear_pose(near, 0.1, 0.0), after)
    from_far = plan(config, sightings, clear_pose(far, 0.1, 0.0), after)
    assert "tour" in (from_near.order, from_far.order)
    first_near = from_near.queue[0].joints
    first_far = from_far.queue[0].joints
    assert first_near.pan_rad > 0.0 > first_far.pan_rad
    # A fixed release pose (the paper's: home) gives every order the same cost after the first.
    home = Joints(0.0, 0.0, 0.0)
    targets = from_near.queue
    kept = order_queue(model, targets, home, lambda q: home, config.planner.carriage_speed_m_s)
    assert len(kept) == len(targets)


def _centre_for(model: ArmModel, q: Joints, radius_m: float = 0.04) -> tuple[float, float, float]:
    from harvestd.control.kinematics import forward, tube_axis

    mouth = forward(model.links, q)
    axis = tube_axis(q)
    return (
        mouth.x_m + radius_m * axis[0],
        mouth.y_m + radius_m * axis[1],
        mouth.z_m + radius_m * axis[2],
    )


def test_a_failed_pick_re_plans_the_rest_of_the_tour_from_the_arm() -> None:
    config = config_from(TUBE_YAML)

    async def main() -> list[PickRecord]:
        async with rig(config) as r:
            _hang(r)
            await r.session.home()
            sightings = [Sighting((0.0, 0.0, 0.0), c, 0.9) for c in (GHOST_M, *APPLES_M)]
            here = Joints(0.0, 0.0, 0.0)
            queue = plan(config, sightings, here, r.session.cycle._release_after)
            ghost = next(t for t in queue.queue if t.sighting.centre_base_m == GHOST_M)
            rest = [t for t in queue.queue if t is not ghost]
            await r.session.exclusive(
                "pick", lambda: r.session.cycle.walk([ghost, *rest], {}, "tour")
            )
            return list(r.session.records)

    records = clock.run(main(), realtime=False)
    assert [rec.outcome for rec in records] == ["no_seal", "picked", "picked"]
    assert [rec.pick_order for rec in records] == ["tour", "replanned", "replanned"]
    assert [rec.queue_index for rec in records] == [1, 2, 3]


def _harvest(
    config: HarvestdConfig,
    on_event: Callable[[Event], None] | None = None,
    holder: list[Rig] | None = None,
    inject: str | None = None,
    settle_s: float = 0.3,
) -> tuple[Rig, list[PickRecord]]:
    """A harvest of the hung apples, ``inject`` (a simulator fault) once the arm is home; the
    plant advanced ``settle_s`` past its end, to show the state it was left in. The rig goes
    into ``holder`` as it opens, for ``on_event`` to act on."""

    async def main() -> tuple[Rig, list[PickRecord]]:
        async with rig(config, on_event) as r:
            if holder is not None:
                holder.append(r)
            _hang(r)
            await r.session.home()
            if inject is not None:
                r.robot.world.faults.inject(inject)
            summary = await r.session.harvest(len(APPLES_M))
            await asyncio.sleep(settle_s)
            r.robot.world.advance_to(asyncio.get_running_loop().time())
            return r, summary.records

    return clock.run(main(), realtime=False)


def _halt_in_transit(config: HarvestdConfig, how: str) -> tuple[Rig, float, list[PickRecord]]:
    holder: list[Rig] = []
    marks: list[float] = []

    def on_event(event: Event) -> None:
        transit = isinstance(event, PhaseEvent) and (event.phase, event.status) == (
            "release",
            "start",
        )
        if transit and not marks:
            marks.append(asyncio.get_running_loop().time())
            if how == "stop":
                holder[0].session.request_stop()
            else:
                holder[0].session.request_estop()

    r, records = _harvest(config, on_event, holder)
    return r, marks[0], records


def test_a_stop_during_the_transit_ends_stopped_in_the_safe_state() -> None:
    r, at_s, records = _halt_in_transit(config_from(TUBE_YAML), "stop")
    assert r.session.state == "stopped"
    assert records[-1].outcome == "stopped"
    assert not r.robot.world.vacuum.on
    assert _pulses_after(r, at_s + 2 * r.session.config.control.period_s) == []


def test_an_estop_during_the_transit_ends_faulted_in_the_safe_state() -> None:
    r, at_s, records = _halt_in_transit(config_from(TUBE_YAML), "estop")
    assert r.session.state == "faulted"
    assert records[-1].fault_kind == "estop"
    assert not r.robot.world.vacuum.on
    assert _pulses_after(r, at_s + 2 * r.session.config.control.period_s) == []


def test_a_blocked_tube_is_the_fault_tube_blocked_and_clears_to_the_bin() -> None:
    config = config_from(TUBE_YAML)

    async def main() -> tuple[Rig, list[PickRecord], list[str], int]:
        async with rig(config) as r:
            apples = _hang(r)
            await r.session.home()
            r.robot.world.faults.inject("tube-blocked")
            summary = await r.session.harvest(len(APPLES_M))
            loop = asyncio.get_running_loop()
            await asyncio.sleep(0.3)
            world = r.robot.world
            world.advance_to(loop.time())
            stuck = [a.state.value for a in apples]
            world.faults.clear("tube-blocked")
            await asyncio.sleep(1.0)
            world.advance_to(loop.time())
            return r, summary.records, stuck, world.bin_count

    r, records, stuck, binned = clock.run(main(), realtime=False)
    assert r.session.state == "faulted"
    assert r.session.fault is not None
    assert str(r.session.fault.kind) == "tube_blocked"
    assert records[-1].fault_kind == "tube_blocked"
    assert not r.robot.world.vacuum.on  # the safe state
    assert stuck.count("in_tube") == 1
    assert binned == 1  # the operator cleared the tube: the apple goes on to the bin


def test_a_blocked_tube_is_caught_at_its_own_pick_when_there_is_no_pull_clear() -> None:
    """With the carriage already clear after the detach (``clear_m`` 1 mm: no pull), the watch
    counts a fall only from the end of the detach that saw the separation, so the recovery from
    the separation's dip is no opening: the apple stuck in the tube is the fault of the pick that
    sent it there, not a pick reported done."""
    config = config_from(
        TUBE_YAML.replace("  release: tube\n", "  release: tube\n  tube: {clear_m: 0.001}\n")
    )
    r, records = _harvest(config, inject="tube-blocked", settle_s=0.1)
    assert [record.fault_kind for record in records] == ["tube_blocked"]
    assert records[0].outcome != "picked"
    assert not r.robot.world.vacuum.on  # the safe state


def test_the_opening_is_a_fall_from_the_highest_since_the_separated_detach() -> None:
    """Fed from the end of a detach that saw the separation: the recovery from the dip going on
    and the sensor's noise are no opening; a fall of ``drop_kpa`` is, from that sample on."""
    opening = Opening(1.5)
    recovery = [30.0, 33.0, 36.0, 38.0, 38.2, 38.1]
    assert not any(opening.feed(kpa) for kpa in recovery)
    assert not opening.feed(37.0)  # 1.2 below the highest
    assert opening.feed(36.6)
    assert opening.feed(38.0)  # once open, open


def test_a_sampler_that_failed_does_not_hide_the_error_that_ended_the_watch() -> None:
    """The pulse board lost while the watch samples: its next reading raises the link's loss,
    and an error the watch's body then ends with (here: one of the test's own) is the one that
    leaves the ``async with``, the sampler stopped: not the link's loss again."""
    config = config_from(TUBE_YAML)

    class Unrelated(Exception):
        pass

    async def main() -> tuple[BaseException | None, TubeWatch]:
        async with open_sim_robot(config) as robot:
            await robot.vacuum.set(True)
            await asyncio.sleep(1.0)  # the open tube's flow built up
            watch = TubeWatch(config, robot)
            try:
                async with watch:
                    watch.detach_ended(sealed=True, separated=False)
                    assert await watch.through(math.inf)  # the tube open: clear
                    robot.world.faults.inject("link-loss", board="pulse")
                    with pytest.raises(LinkLost):
                        await watch.through(math.inf)
                    raise Unrelated("the body's own error")
            except Unrelated as e:
                return e, watch
            return None, watch

    error, watch = clock.run(main(), realtime=False)
    assert isinstance(error, Unrelated)
    with pytest.raises(RuntimeError, match="outside its async with"):
        clock.run(watch.through(math.inf), realtime=False)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_an_opening_needs_a_positive_drop(bad: float) -> None:
    with pytest.raises(ValueError, match="drop_kpa"):
        Opening(bad)


def test_a_vacuum_that_fails_in_the_detach_is_the_fault_vacuum_fail_without_waiting() -> None:
    """The vacuum running on the second apple (the seal formed as the arm settled) fails as its
    detach begins: the tube reads not running by the end of the pull clear, and that is the
    fault at once, in the safe state, not once the transit's time has run out (1.5 s later)."""
    config = config_from(TUBE_YAML)
    detaches: list[float] = []
    faulted: list[float] = []
    rigs: list[Rig] = []

    def on_event(event: Event) -> None:
        state = getattr(event, "state", None)
        now = asyncio.get_running_loop().time()
        if event.kind == "state" and state == "detaching":
            detaches.append(now)
            if len(detaches) == 2:
                rigs[0].robot.world.faults.inject("vacuum-fail")
        if event.kind == "state" and state == "faulted":
            faulted.append(now)

    r, records = _harvest(config, on_event, rigs, settle_s=0.1)
    assert [record.fault_kind for record in records] == [None, "vacuum_fail"]
    assert len(faulted) == 1
    assert faulted[0] - detaches[1] < 0.5
    assert r.session.state == "faulted"
    assert not r.robot.world.vacuum.on  # the safe state


def test_the_tube_is_clear_as_its_pressure_starts_to_fall_not_once_it_has() -> None:
    """Each transit ends after its apple reached the plant's bin, and within 60 ms of it:
    the fall is seen as it starts (``pick.tube.open_drop_kpa``), where the lagging pressure
    takes about 0.1 s to reach ``detach.held_kpa``. Every apple's transit takes the plant's
    0.35 s here (no spread), longer than the 0.21 s pull clear, so the tube is what the
    transit waits for (the state ends once both are done)."""
    config = config_from(
        TUBE_YAML.replace("  seed: 3\n", "  seed: 3\n  vacuum: {transit_spread_s: 0.0}\n")
    )
    assert config.sim.vacuum.transit_spread_s == 0.0
    left_transit: list[float] = []
    states: list[str] = []

    def on_event(event: Event) -> None:
        state = getattr(event, "state", None)
        if state is None or event.kind != "state":
            return
        if states and states[-1] == "transiting" and state != "transiting":
            left_transit.append(asyncio.get_running_loop().time())
        states.append(state)

    async def main() -> list[float]:
        async with rig(config, on_event) as r:
            _hang(r)
            await r.session.home()
            await r.session.harvest(len(APPLES_M))
            world = r.robot.world
            return [e.t_s for e in world.vacuum.events if e.kind == "harvested"]

    binned = clock.run(main(), realtime=False)
    assert len(binned) == len(left_transit) == len(APPLES_M)
    for in_bin, clear in zip(binned, left_transit, strict=True):
        assert in_bin < clear < in_bin + 0.06
