"""Each outcome of a pick reaches the right state and record, judged against the plant."""

from __future__ import annotations

import asyncio

import pytest

from harvestd import clock
from harvestd.control.kinematics import ArmModel, Point
from harvestd.drivers.sim.scene import AppleState
from harvestd.errors import Fault
from harvestd.events import Event, StateEvent
from harvestd.planner import mouth_target
from tests.pick.pickrig import config_from, rig

PRESSURE = "pick:\n  detach:\n    mode: pressure\n"
OPEN_LOOP = "pick:\n  detach:\n    mode: open_loop\n"


def _first_reachable(robot_world: object, config_text: str) -> tuple[Point, int]:
    config = config_from(config_text)
    model = ArmModel.from_config(config.arm)
    for apple in robot_world.scene.apples:  # type: ignore[attr-defined]
        found = mouth_target(model, tuple(apple.rest_m), apple.radius_m, 0.0)
        if not isinstance(found, str):
            return found.point, apple.apple_id
    raise AssertionError("the seeded scene has no reachable apple")


def _pick(config_text: str, fault: dict[str, object] | None) -> tuple[str, int, str, str, bool]:
    config = config_from(config_text)

    async def main() -> tuple[str, int, str, str, bool]:
        async with rig(config) as r:
            world = r.robot.world
            point, apple_id = _first_reachable(world, config_text)
            if fault is not None:
                world.faults.inject(**fault)
            record = await r.session.pick_at(point)
            apple = next(a for a in world.scene.apples if a.apple_id == apple_id)
            return (
                record.outcome,
                record.attempt,
                r.session.state,
                apple.state.value,
                world.trace[-1].vacuum_on,
            )

    return clock.run(main(), realtime=False)


def test_pressure_confirmed_pick_lands_the_apple_in_the_bin() -> None:
    outcome, attempt, state, apple, vacuum_on = _pick(PRESSURE, None)
    assert (outcome, attempt, state) == ("picked", 1, "idle")
    assert apple == AppleState.HARVESTED.value
    assert not vacuum_on


def test_a_tube_that_finds_no_apple_is_no_seal_after_the_retries() -> None:
    """Nothing seals: the retry sets off from the apple, not from home (there is nothing to
    carry there), and each wait for a seal is cut short by the vacuum's running since the
    approach. Only after the last attempt does the arm go home."""
    config = config_from(PRESSURE)
    rules = config.pick.detach

    detaching: list[float] = []

    def on_event(event: Event) -> None:
        if isinstance(event, StateEvent) and event.state == "detaching":
            detaching.append(asyncio.get_running_loop().time())

    async def main() -> tuple[str, int, str, bool, list[str], float, float]:
        async with rig(config, on_event) as r:
            world = r.robot.world
            world.replace_apples([])  # the sighting was wrong: nothing hangs there
            from tests.pick.test_harvest import _approach_point

            record = await r.session.pick_at(_approach_point())
            first, second = detaching
            between = [s.carriage_m for s in world.trace if first <= s.t_s <= second]
            return (
                record.outcome,
                record.attempt,
                r.session.state,
                world.trace[-1].vacuum_on,
                r.states(),
                min(between),
                record.phases_s["detach"],
            )

    outcome, attempt, state, vacuum_on, states, lowest_m, detach_s = clock.run(
        main(), realtime=False
    )
    assert (outcome, attempt, state) == ("no_seal", 2, "idle")
    assert not vacuum_on
    first_try = states[states.index("detaching") :][:3]
    assert first_try == ["detaching", "idle", "approaching"]
    assert lowest_m > 0.2  # the plant's carriage stayed out at the apple (0.25 m)
    assert states[-3:] == ["returning", "releasing", "idle"]
    assert detach_s < 2 * rules.seal_least_s + 0.1 < 2 * rules.seal_timeout_s


def test_a_vacuum_that_does_not_run_is_a_named_fault() -> None:
    config = config_from(PRESSURE)

    async def main() -> tuple[str, str | None, str, bool]:
        async with rig(config) as r:
            world = r.robot.world
            point, _ = _first_reachable(world, PRESSURE)
            world.faults.inject("vacuum-fail")
            with pytest.raises(Fault):
                await r.session.pick_at(point)
            await asyncio.sleep(0.05)  # the relay's command latency
            record = r.session.records[-1]
            return record.outcome, record.fault, r.session.state, world.trace[-1].vacuum_on

    outcome, fault, state, vacuum_on = clock.run(main(), realtime=False)
    assert (outcome, state) == ("fault", "faulted")
    assert fault is not None
    assert fault.startswith("vacuum_fail:")
    assert not vacuum_on


def test_a_leaking_seal_lets_the_apple_slip() -> None:
    leak = {"name": "seal-leak", "leak_fraction": 0.3, "slip_rate_per_s": 50.0}
    # No retry: the apple came off the tree before it slipped, so a retry would find none.
    outcome, attempt, state, apple, vacuum_on = _pick(PRESSURE + "    retries: 0\n", leak)
    assert outcome == "slipped"
    assert (attempt, state) == (1, "idle")
    assert apple in (AppleState.DROPPED.value, AppleState.ON_TREE.value)
    assert not vacuum_on


def test_open_loop_pick_judges_at_home_from_the_pressure_sensor() -> None:
    outcome, _, state, apple, _ = _pick(OPEN_LOOP, None)
    assert (outcome, state, apple) == ("picked", "idle", AppleState.HARVESTED.value)
    leak = {"name": "seal-leak", "leak_fraction": 0.3, "slip_rate_per_s": 50.0}
    outcome, _, _, apple, _ = _pick(OPEN_LOOP, leak)
    assert outcome == "slipped"  # nothing held at home: open loop cannot say more
    assert apple in (AppleState.DROPPED.value, AppleState.ON_TREE.value)


@pytest.mark.parametrize("law", ["lyapunov", "open_loop", "position"])
def test_every_law_picks(law: str) -> None:
    outcome, _, state, apple, _ = _pick(f"control:\n  law: {law}\n", None)
    assert (outcome, state, apple) == ("picked", "idle", AppleState.HARVESTED.value)
