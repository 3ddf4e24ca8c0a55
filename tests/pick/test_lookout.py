"""Perception beside the motion (``pick.lookout``) on the simulated robot: the tree changes while
the arm picks its first apple (an apple falls, one is knocked aside, one swings into reach),
and the plant says what is really there. With the lookout on, the frame taken as that detach
ends is what the rest of the harvest goes by; with it off, the survey's frame is."""

from __future__ import annotations

import asyncio
import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pytest

from harvestd import clock
from harvestd.drivers.sim.scene import Apple, AppleState
from harvestd.events import Event, PhaseEvent
from tests.pick.pickrig import Rig, config_from, rig

XYZ = tuple[float, float, float]
# Three apples in clear view and reach, apart; and where one hangs out of reach (pan beyond
# its 25 degrees) until it swings in.
APPLES_M: tuple[XYZ, ...] = ((1.00, 0.02, 0.12), (1.02, 0.22, -0.06), (0.98, -0.16, -0.10))
OUT_OF_REACH_M: XYZ = (0.90, 0.52, 0.10)
SWUNG_IN_M: XYZ = (1.00, -0.20, 0.00)


@dataclass
class Harvest:
    outcomes: list[str]
    attempts: list[int]
    targets: list[XYZ]  # each pick's target, base frame
    detect_s: list[float]  # each pick's share of its queue's detect phase
    apples: dict[int, AppleState]  # the plant's, at the end
    rest_m: dict[int, XYZ]  # where each apple hung at the end


def _harvest(lookout: bool, change: str) -> Harvest:
    """Harvest the tree; as the first detach starts, ``change`` it: ``fall`` (an apple not
    being picked drops), ``knock`` (one moves 3 cm sideways; ``knock_back``: and back as the
    arm sets off for it, a sway the frame caught at one end), ``swing`` (the apple out of reach
    swings in to ``SWUNG_IN_M``, clear of the others)."""
    config = config_from(
        f"marker:\n  fitted: false\npick:\n  lookout:\n    enabled: {str(lookout).lower()}\n"
        "sim:\n  seed: 3\n"
    )
    holder: list[Rig] = []
    changed: list[int] = []

    def on_event(event: Event) -> None:
        if not isinstance(event, PhaseEvent) or event.status != "start":
            return
        world = holder[0].robot.world
        aimed = holder[0].session.cycle.target_base_m
        if change == "knock_back" and len(changed) == 1 and event.phase == "approach":
            apple = next(a for a in world.scene.apples if a.apple_id == changed[0])
            if aimed is None or math.dist(aimed, tuple(apple.rest_m)) > 0.08:
                return  # a pick of another apple
            x, y, z = apple.rest_m
            world.shift_apple(apple.apple_id, (x, y - 0.03, z))  # back where it hung
            changed.append(apple.apple_id)
            return
        if changed or event.phase != "detach":
            return
        world.advance_to(asyncio.get_running_loop().time())
        sealed = world.vacuum.seal.apple.apple_id if world.vacuum.seal else None
        others = [a for a in world.scene.apples if a.apple_id not in (sealed, 3)]
        if change == "swing":
            world.shift_apple(3, SWUNG_IN_M)
            changed.append(3)
            return
        apple = next(a for a in others if a.state is AppleState.ON_TREE)
        if change == "fall":
            world.shift_apple(apple.apple_id, None)
        else:
            x, y, z = apple.rest_m
            world.shift_apple(apple.apple_id, (x, y + 0.03, z))
        changed.append(apple.apple_id)

    async def main() -> Harvest:
        async with rig(config, on_event) as r:
            holder.append(r)
            hung = [
                Apple(i, np.array(c), 0.04, (190, 40, 40))
                for i, c in enumerate((*APPLES_M, OUT_OF_REACH_M))
            ]
            r.robot.world.replace_apples(hung)
            r.session.robot = dataclasses.replace(r.robot, platform=None)  # this tree only
            await r.session.home()
            summary = await r.session.harvest(6)
            records = summary.records
            return Harvest(
                [rec.outcome for rec in records],
                [rec.attempt for rec in records],
                [rec.target_base_m for rec in records if rec.target_base_m is not None],
                [rec.phases_s.get("detect", math.nan) for rec in records],
                {a.apple_id: a.state for a in hung},
                {a.apple_id: tuple(a.rest_m) for a in hung},
            )

    result = clock.run(main(), realtime=False)
    assert len(changed) == (2 if change == "knock_back" else 1)
    return result


def _aimed_near(harvest: Harvest, where: XYZ, within_m: float = 0.08) -> int:
    """How many picks aimed at an apple hanging at ``where`` (a target is short of its centre by
    the apple's radius along the tube)."""
    return sum(math.dist(t, where) < within_m for t in harvest.targets)


@pytest.mark.parametrize("lookout", [True, False])
def test_an_apple_that_fell_is_never_approached(lookout: bool) -> None:
    harvest = _harvest(lookout, "fall")
    fell = next(i for i, state in harvest.apples.items() if state is AppleState.DROPPED)
    approached = _aimed_near(harvest, harvest.rest_m[fell])
    if lookout:
        assert approached == 0, harvest.targets
        assert harvest.outcomes == ["picked", "picked"]
    else:  # the survey's frame still shows it: the arm goes there and finds nothing
        assert approached >= 1
        assert "no_seal" in harvest.outcomes


@pytest.mark.parametrize("lookout", [True, False])
def test_an_apple_knocked_aside_is_approached_where_it_is(lookout: bool) -> None:
    harvest = _harvest(lookout, "knock")
    on_tree = [i for i, state in harvest.apples.items() if state is AppleState.ON_TREE]
    if lookout:
        assert harvest.outcomes == ["picked", "picked", "picked"]
        assert on_tree == [3]  # only the one out of reach is left
    else:  # aimed 3 cm off, past the seal's capture: missed, then found by the next survey
        assert harvest.outcomes[:3].count("picked") == 2


def test_the_next_queue_comes_from_a_look_without_a_detect_phase() -> None:
    """The apple out of reach at the survey swings into reach during the first pick: the look
    sees it, and once the survey's queue is done the next queue is planned from that look,
    its pick charged no detect time."""
    harvest = _harvest(True, "swing")
    assert harvest.apples[3] is AppleState.HARVESTED
    assert harvest.outcomes == ["picked"] * 4
    surveyed, looked = harvest.detect_s[:3], harvest.detect_s[3]
    assert all(share > 0.0 for share in surveyed)
    assert looked == 0.0


def test_a_target_re_aimed_by_a_look_is_retried_where_its_queue_had_it() -> None:
    """The look caught an apple 3 cm aside, and it swung back before the arm got there: the
    first try, aimed where the look saw it, seals nothing; the retry goes where the queue had
    it, and picks it."""
    harvest = _harvest(True, "knock_back")
    assert harvest.outcomes[:3] == ["picked", "picked", "picked"]
    assert sorted(harvest.attempts[:3]) == [1, 1, 2]
    assert all(state is not AppleState.ON_TREE for i, state in harvest.apples.items() if i != 3)
