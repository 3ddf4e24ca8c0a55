"""A fault whose cause no reset clears must still have a way back. A pan driven past its limit
leaves the counts there: the supervisor's check keeps failing, so ``reset`` is refused, and a
faulted arm does not move. The operator pushes the arm home with the drives disabled (the
counter cannot see it) and declares home from ``faulted``; the session resets on the declared
counts and picks again, aiming true."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
from collections.abc import AsyncIterator
from dataclasses import dataclass

import pytest

from harvestd import clock
from harvestd.drivers.sim.backend import SimRobot, open_sim_robot
from harvestd.drivers.sim.scene import AppleState
from harvestd.errors import Fault, FaultKind, NotReady, ResetRefused
from harvestd.events import Event, StateEvent
from harvestd.session import PickSession
from harvestd.vision import PerceptionRunner
from tests.faults.by_hand import push_home_by_hand
from tests.faults.matrix import FRESH_APPLE_M, _apple, scenario_config

CONFIG = scenario_config()
RUNAWAY_DEG_S = 20.0  # a pan velocity nothing in the session commanded


@contextlib.asynccontextmanager
async def _homed_session() -> AsyncIterator[tuple[SimRobot, PickSession, asyncio.Event]]:
    """A supervised, homed session on an empty tree, and an event set when it faults."""
    faulted = asyncio.Event()

    def on_event(event: Event) -> None:
        if isinstance(event, StateEvent) and event.state == "faulted":
            faulted.set()

    async with open_sim_robot(CONFIG) as sim, PerceptionRunner(CONFIG) as locate:
        robot = dataclasses.replace(sim, platform=None)
        robot.world.replace_apples([])
        session = PickSession(CONFIG, robot, locate, on_event=on_event)
        async with session:
            await session.home()
            yield robot, session, faulted


async def _drive_pan_past_its_limit(robot: SimRobot, faulted: asyncio.Event) -> None:
    """Something outside the session (a runaway, a jog) drives pan past its limit."""
    await robot.servos.set_velocity(math.radians(RUNAWAY_DEG_S), 0.0)
    limit_deg = CONFIG.arm.pan.max_deg + CONFIG.supervisor.joint_margin_deg
    async with asyncio.timeout(2.0 * limit_deg / RUNAWAY_DEG_S):
        await faulted.wait()


@dataclass
class Recovery:
    fault: Fault | None
    reference_lost: Fault | None
    counted_pan_deg: float
    persisting: Fault | None  # what the refused reset's check still found
    home_refused_with: Fault | None  # the lost reference that refused a driven home
    state: str
    homed: bool
    reference_after: Fault | None
    home_error_m: float
    outcomes: list[str]
    fresh: AppleState


def test_a_pan_past_its_limit_is_declared_home_from_faulted_and_picks_again() -> None:
    async def main() -> Recovery:
        async with _homed_session() as (robot, session, faulted):
            world = robot.world
            await _drive_pan_past_its_limit(robot, faulted)
            fault, reference_lost = session.fault, session.reference_lost
            await asyncio.sleep(0.2)
            counted_pan_rad, _ = session.feedback.joints_from(await robot.counter.read())

            push_home_by_hand(robot)
            with pytest.raises(ResetRefused):
                await session.reset()  # the counts still say past the limit
            persisting = await session.supervisor.check()
            with pytest.raises(NotReady):
                await session.home()  # driving "home" on these counts goes elsewhere
            home_refused_with = session.reference_lost

            await session.home(declare=True)
            state, homed, reference_after = session.state, session.homed, session.reference_lost
            world.advance_to(asyncio.get_running_loop().time())
            mouth = world.tube_mouth_m()
            home_error_m = math.dist((mouth.x_m, mouth.y_m, mouth.z_m), world.home_mouth)
            fresh = _apple(100, FRESH_APPLE_M)
            world.replace_apples([fresh])
            summary = await session.harvest(session.session.picks_attempted + 1)
            return Recovery(
                fault,
                reference_lost,
                math.degrees(counted_pan_rad),
                persisting,
                home_refused_with,
                state,
                homed,
                reference_after,
                home_error_m,
                [r.outcome for r in summary.records],
                fresh.state,
            )

    seen = clock.run(main(), realtime=False)
    assert seen.fault is not None
    assert (seen.fault.kind, seen.fault.by) == (FaultKind.JOINT_LIMIT, "supervisor")
    assert seen.reference_lost is seen.fault
    assert seen.counted_pan_deg > CONFIG.arm.pan.max_deg
    assert seen.persisting is not None
    assert seen.persisting.kind is FaultKind.JOINT_LIMIT
    assert seen.home_refused_with is seen.fault
    assert (seen.state, seen.homed, seen.reference_after) == ("idle", True, None)
    assert seen.home_error_m < 0.005  # the declared pose is the true home
    assert seen.outcomes == ["picked"]
    assert seen.fresh is AppleState.HARVESTED


def test_declaring_home_needs_the_counter_and_moves_nothing_without_it() -> None:
    """Declaring home zeroes the counter: with the counter's link lost it is refused, the
    session stays faulted with its reference still lost, and no pulse goes out."""

    async def main() -> tuple[BaseException | None, str, Fault | None, int]:
        async with _homed_session() as (robot, session, faulted):
            world = robot.world
            world.faults.inject("link-loss", board="counter")
            async with asyncio.timeout(1.0):
                await faulted.wait()
            world.advance_to(asyncio.get_running_loop().time())
            before = world.pan.generated + world.tilt.generated
            with pytest.raises(ResetRefused) as refused:
                await session.home(declare=True)
            await asyncio.sleep(0.2)
            world.advance_to(asyncio.get_running_loop().time())
            pulses = world.pan.generated + world.tilt.generated - before
            return refused.value.__cause__, session.state, session.reference_lost, pulses

    cause, state, reference_lost, pulses = clock.run(main(), realtime=False)
    # Refused because declaring home could not zero the counter: its link is lost.
    assert isinstance(cause, Fault), cause
    assert cause.kind is FaultKind.COUNTER_LOST
    assert state == "faulted"
    assert reference_lost is not None
    assert reference_lost.kind in (FaultKind.COUNTER_LOST, FaultKind.STALE_FEEDBACK)
    assert pulses == 0


def test_a_counter_lost_while_already_faulted_still_forbids_driving_home() -> None:
    """An e-stop faults the arm with its counts good; the counter's link then drops while it is
    faulted. The e-stop stays the cause, but the lost reference is known: once the link is back
    the reset passes and leaves the arm unhomed, for home to be declared, never driven."""

    async def main() -> tuple[Fault | None, Fault | None, str]:
        async with _homed_session() as (robot, session, _):
            await session.estop("operator e-stop")
            held = session.fault
            robot.world.faults.inject("link-loss", board="counter")
            await asyncio.sleep(0.5)  # many times the feedback bound
            lost_while_faulted = session.reference_lost
            robot.world.faults.clear("link-loss")
            await asyncio.sleep(1.0)  # the link is back; the supervisor sees readings again
            await session.reset(then_home=True)
            assert session.reference_lost is lost_while_faulted  # a reset does not forget it
            return held, lost_while_faulted, session.state

    held, reference_lost, state = clock.run(main(), realtime=False)
    assert held is not None
    assert held.kind is FaultKind.ESTOP
    assert reference_lost is not None
    assert reference_lost.kind in (FaultKind.COUNTER_LOST, FaultKind.STALE_FEEDBACK)
    assert state == "unhomed"  # reset, but not driven home on counts that may be wrong
