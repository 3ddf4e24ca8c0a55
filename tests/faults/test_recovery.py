"""A fault whose cause no reset clears must still have a way back. A pan driven past its limit
leaves the counts there: the supervisor's check keeps failing, so ``reset`` is refused, and a
faulted arm does not move. The operator pushes the arm home with the drives disabled (the
counter cannot see it) and declares home from ``faulted``; the session resets on the declared
counts and picks again, aiming true."""

from __future__ import annotations

import asyncio
import dataclasses
import math

import pytest

from harvestd import clock
from harvestd.drivers.sim.backend import SimRobot, open_sim_robot
from harvestd.drivers.sim.scene import AppleState
from harvestd.errors import HarvestdError, ResetRefused
from harvestd.fsm import Event, PickSession
from harvestd.vision import PerceptionRunner
from tests.faults.by_hand import push_home_by_hand
from tests.faults.matrix import FRESH_APPLE_M, _apple, scenario_config

CONFIG = scenario_config()
RUNAWAY_DEG_S = 20.0  # a pan velocity nothing in the session commanded


def _session(robot: SimRobot, locate: PerceptionRunner) -> tuple[PickSession, asyncio.Event]:
    """A session on ``robot`` and an event set when it enters ``faulted``."""
    faulted = asyncio.Event()

    def on_event(event: Event) -> None:
        if event.get("event") == "state" and event.get("state") == "faulted":
            faulted.set()

    return PickSession(CONFIG, robot, locate, on_event=on_event), faulted


async def _drive_pan_past_its_limit(robot: SimRobot, faulted: asyncio.Event) -> None:
    """Something outside the session (a runaway, a jog) drives pan past its limit."""
    await robot.servos.set_velocity(math.radians(RUNAWAY_DEG_S), 0.0)
    limit_deg = CONFIG.arm.pan.max_deg + CONFIG.supervisor.joint_margin_deg
    async with asyncio.timeout(2.0 * limit_deg / RUNAWAY_DEG_S):
        await faulted.wait()


def test_a_pan_past_its_limit_is_declared_home_from_faulted_and_picks_again() -> None:
    async def main() -> dict[str, object]:
        seen: dict[str, object] = {}
        async with open_sim_robot(CONFIG) as sim, PerceptionRunner(CONFIG) as locate:
            robot = dataclasses.replace(sim, platform=None)
            world = sim.world
            world.replace_apples([])
            session, faulted = _session(robot, locate)
            async with session.supervised():
                await session.home()
                await _drive_pan_past_its_limit(robot, faulted)
                seen["fault"] = session.fault_reason
                seen["reference_lost"] = session.reference_lost
                await asyncio.sleep(0.2)
                reading = await robot.counter.read()
                seen["counted_pan_deg"] = math.degrees(session.feedback.joints_from(reading)[0])

                push_home_by_hand(robot)
                with pytest.raises(ResetRefused, match="joint_limit: pan") as refused:
                    await session.reset()  # the counts still say past the limit
                seen["refused"] = str(refused.value)
                with pytest.raises(HarvestdError, match="reference lost"):
                    await session.home()  # driving "home" on these counts goes elsewhere

                await session.home(declare=True)
                seen["state"], seen["homed"] = session.state, session.homed
                seen["reference_after"] = session.reference_lost
                world.advance_to(asyncio.get_running_loop().time())
                mouth = world.tube_mouth_m()
                seen["home_error_m"] = math.dist(
                    (mouth.x_m, mouth.y_m, mouth.z_m), world.home_mouth
                )
                fresh = _apple(100, FRESH_APPLE_M)
                world.replace_apples([fresh])
                summary = await session.harvest(session.session.picks_attempted + 1)
                seen["outcomes"] = [r.outcome for r in summary.records]
                seen["fresh"] = fresh.state
        return seen

    seen = clock.run(main(), realtime=False)
    fault = str(seen["fault"])
    assert fault.startswith("supervisor: joint_limit: pan"), fault
    assert seen["reference_lost"] == fault
    assert float(str(seen["counted_pan_deg"])) > CONFIG.arm.pan.max_deg
    assert "cannot reset: the fault persists" in str(seen["refused"])
    assert (seen["state"], seen["homed"], seen["reference_after"]) == ("idle", True, None)
    assert float(str(seen["home_error_m"])) < 0.005  # the declared pose is the true home
    assert seen["outcomes"] == ["picked"]
    assert seen["fresh"] is AppleState.HARVESTED


def test_declaring_home_needs_the_counter_and_moves_nothing_without_it() -> None:
    """Declaring home zeroes the counter: with the counter's link lost it is refused, the
    session stays faulted with its reference still lost, and no pulse goes out."""

    async def main() -> tuple[str, str | None, str | None, int]:
        async with open_sim_robot(CONFIG) as sim, PerceptionRunner(CONFIG) as locate:
            robot = dataclasses.replace(sim, platform=None)
            world = sim.world
            world.replace_apples([])
            session, faulted = _session(robot, locate)
            async with session.supervised():
                await session.home()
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
                return str(refused.value), session.state, session.reference_lost, pulses

    refused, state, reference_lost, pulses = clock.run(main(), realtime=False)
    assert refused.startswith("cannot reset: cannot declare home: "), refused
    assert "LinkLost" in refused or "counter" in refused, refused
    assert state == "faulted"
    assert reference_lost is not None
    assert "counter" in reference_lost
    assert pulses == 0
