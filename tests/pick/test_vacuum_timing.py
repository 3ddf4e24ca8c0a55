"""When the vacuum goes on and off for a pick, on the simulated robot. On
(``pick.vacuum.on_from``): from the approach, the plant's seal forms while the arm settles,
before the detach begins; in the paper's order, only after it. Off, holding the apple home
(``pick.vacuum.release_zone_m``): on the way, once the mouth is near home, so the apple drops
while the arm comes in, inside the zone and so in the plant's bin; with a zone of 0, only once
the arm is home. The plant's vacuum events and apples are the truth, the session's states the
robot's account."""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass

import numpy as np
import pytest

from harvestd import clock
from harvestd.drivers.sim.scene import Apple, AppleState
from harvestd.events import Event, StateEvent
from tests.pick.pickrig import config_from, rig

# Two apples in clear view and reach, far enough apart that a mouth on its way to one never
# passes within the capture distance of the other.
APPLES_M = ((1.00, 0.02, 0.12), (1.02, 0.22, -0.06))


@dataclass
class Harvest:
    """A hold-and-return harvest of the two apples: when each state was entered (loop s), the
    plant's vacuum events (kind, loop s), where each apple dropped from the mouth (its distance
    from the mouth at home, m) and whether all went to the bin."""

    entered: dict[str, list[float]]
    events: list[tuple[str, float]]
    dropped_from_home_m: list[float]
    all_binned: bool
    outcomes: list[str]


def _harvest(pick_yaml: str) -> Harvest:
    config = config_from(f"marker:\n  fitted: false\npick:\n{pick_yaml}sim:\n  seed: 3\n")
    entered: dict[str, list[float]] = {}

    def on_event(event: Event) -> None:
        if isinstance(event, StateEvent):
            entered.setdefault(event.state, []).append(asyncio.get_running_loop().time())

    async def main() -> Harvest:
        async with rig(config, on_event) as r:
            hung = [Apple(i, np.array(c), 0.04, (190, 40, 40)) for i, c in enumerate(APPLES_M)]
            world = r.robot.world
            world.replace_apples(hung)
            await r.session.home()
            summary = await r.session.harvest(len(APPLES_M))
            home = world.home_mouth
            return Harvest(
                entered,
                [(e.kind, e.t_s) for e in world.vacuum.events],
                [math.dist(a.centre_m, home) for a in hung],
                all(a.state is AppleState.HARVESTED for a in hung),
                [record.outcome for record in summary.records],
            )

    return clock.run(main(), realtime=False)


@pytest.mark.parametrize(
    ("on_from", "sealed_before_the_detach"), [("approach", True), ("detach", False)]
)
def test_the_vacuum_goes_on_when_the_config_says(
    on_from: str, sealed_before_the_detach: bool
) -> None:
    harvest = _harvest(f"  vacuum:\n    on_from: {on_from}\n")
    assert harvest.outcomes == ["picked"] * len(APPLES_M)
    seals = [t for kind, t in harvest.events if kind == "seal"]
    detaching = harvest.entered["detaching"]
    assert len(seals) == len(detaching) == len(APPLES_M)
    leads = [start - seal for seal, start in zip(seals, detaching, strict=True)]
    assert all((lead > 0.0) is sealed_before_the_detach for lead in leads), leads


@pytest.mark.parametrize(("zone_m", "dropped_on_the_way"), [(0.04, True), (0.0, False)])
def test_the_apple_is_let_go_on_the_way_home_inside_the_zone(
    zone_m: float, dropped_on_the_way: bool
) -> None:
    harvest = _harvest(f"  vacuum:\n    release_zone_m: {zone_m}\n")
    assert harvest.outcomes == ["picked"] * len(APPLES_M)
    assert harvest.all_binned  # the plant's bin: within sim.vacuum.home_radius_m of home
    drops = [t for kind, t in harvest.events if kind == "harvested"]
    home = harvest.entered["releasing"]  # the return has ended: the arm is home
    assert len(drops) == len(home) == len(APPLES_M)
    assert all(
        (drop < at_home) is dropped_on_the_way for drop, at_home in zip(drops, home, strict=True)
    )
    if dropped_on_the_way:
        assert max(harvest.dropped_from_home_m) <= zone_m
