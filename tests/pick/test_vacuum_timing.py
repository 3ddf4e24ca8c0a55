"""When the vacuum goes on for a pick (``pick.vacuum.on_from``), on the simulated robot: from the
approach, the plant's seal forms while the arm settles, before the detach begins; in the paper's
order, only after it. The plant's vacuum events are the truth, the session's states the robot's
account."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from harvestd import clock
from harvestd.drivers.sim.scene import Apple
from harvestd.events import Event, StateEvent
from tests.pick.pickrig import config_from, rig

# Two apples in clear view and reach, far enough apart that a mouth on its way to one never
# passes within the capture distance of the other.
APPLES_M = ((1.00, 0.02, 0.12), (1.02, 0.22, -0.06))


def _seal_leads(on_from: str) -> tuple[list[float], bool]:
    """For each detach of a hold-and-return harvest of the two apples: how long before the
    detach began (s) the plant's seal formed; and whether every apple was picked."""
    config = config_from(
        f"marker:\n  fitted: false\npick:\n  vacuum:\n    on_from: {on_from}\nsim:\n  seed: 3\n"
    )
    detaching: list[float] = []

    def on_event(event: Event) -> None:
        if isinstance(event, StateEvent) and event.state == "detaching":
            detaching.append(asyncio.get_running_loop().time())

    async def main() -> tuple[list[float], list[str]]:
        async with rig(config, on_event) as r:
            hung = [Apple(i, np.array(c), 0.04, (190, 40, 40)) for i, c in enumerate(APPLES_M)]
            r.robot.world.replace_apples(hung)
            await r.session.home()
            summary = await r.session.harvest(len(APPLES_M))
            seals = [e.t_s for e in r.robot.world.vacuum.events if e.kind == "seal"]
            return seals, [record.outcome for record in summary.records]

    seals, outcomes = clock.run(main(), realtime=False)
    assert len(seals) == len(detaching) == len(APPLES_M)
    leads = [start - seal for seal, start in zip(seals, detaching, strict=True)]
    return leads, outcomes == ["picked"] * len(APPLES_M)


@pytest.mark.parametrize(
    ("on_from", "sealed_before_the_detach"), [("approach", True), ("detach", False)]
)
def test_the_vacuum_goes_on_when_the_config_says(
    on_from: str, sealed_before_the_detach: bool
) -> None:
    leads, all_picked = _seal_leads(on_from)
    assert all_picked
    assert all((lead > 0.0) is sealed_before_the_detach for lead in leads), leads
