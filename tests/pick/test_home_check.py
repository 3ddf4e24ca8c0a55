"""The home check on the simulated robot (``pick.marker_check.home_check``, on by default): the
marker at home before each pick against where it was when home was declared."""

from __future__ import annotations

from harvestd import clock
from harvestd.errors import FaultKind
from harvestd.events import Event, PhaseEvent
from harvestd.records import PickRecord
from tests.faults.by_hand import push_home_by_hand
from tests.pick.pickrig import Rig, config_from, rig

SEED = "sim:\n  seed: 3\n"


def test_steps_lost_in_one_approach_fault_before_the_next_pick_moves() -> None:
    """Steps lost in the second pick's approach only (5 % of its pulses): the arm comes home
    short of the declared home; the check before the third pick's approach faults, and the
    third pick never moves. Home declared again, the harvest goes on."""

    async def main() -> tuple[list[PickRecord], str, bool, list[PickRecord]]:
        holder: list[Rig] = []
        approaches = 0

        def on_event(event: Event) -> None:
            nonlocal approaches
            if not isinstance(event, PhaseEvent) or event.phase != "approach":
                return
            faults = holder[0].robot.world.faults
            if event.status == "start":
                approaches += 1
                if approaches == 2:
                    faults.inject("lost-steps", fraction=0.05)
            elif faults.active("lost-steps"):
                faults.clear("lost-steps")

        async with rig(config_from(SEED), on_event, truth=True) as r:
            holder.append(r)
            await r.session.harvest(6)  # a fault ends it, with the state faulted
            records = list(r.session.records)
            state, lost = r.session.state, r.session.reference_lost is not None
            push_home_by_hand(r.robot)
            await r.session.home(declare=True)
            after = (await r.session.harvest(r.session.session.picks_attempted + 2)).records
            return records, state, lost, after

    records, state, lost, after = clock.run(main(), realtime=False)
    assert state == "faulted"
    assert lost  # marker_mismatch loses the reference: home must be declared
    assert [r.outcome for r in records[:2]] == ["picked", "picked"]
    third = records[2]
    assert len(records) == 3
    assert third.fault_kind == str(FaultKind.MARKER_MISMATCH)
    assert "approach" not in third.phases_s  # refused before it moved
    assert third.phases_s["home_check"] > 0.0
    assert [r.outcome for r in after] == ["picked", "picked"]


def test_without_a_fault_every_pick_is_checked_and_none_trips() -> None:
    async def main() -> tuple[list[PickRecord], str]:
        async with rig(config_from(SEED), truth=True) as r:
            summary = await r.session.harvest(8)
            return summary.records, r.session.state

    records, state = clock.run(main(), realtime=False)
    assert state == "idle"
    assert len(records) == 8
    assert all(r.fault_kind is None for r in records)
    assert all(r.phases_s.get("home_check", 0.0) > 0.0 for r in records)


def test_the_check_is_off_when_switched_off_or_no_marker_is_fitted() -> None:
    lost = "  faults: [{name: lost-steps, fraction: 0.3}]\n"

    async def main(yaml_text: str) -> tuple[str, list[PickRecord]]:
        async with rig(config_from(yaml_text)) as r:
            summary = await r.session.harvest(3)
            return r.session.state, summary.records

    for off in ("pick:\n  marker_check:\n    home_check: false\n", "marker:\n  fitted: false\n"):
        state, records = clock.run(main(SEED + lost + off), realtime=False)
        assert state == "idle", off
        assert len(records) == 3
        assert all("home_check" not in r.phases_s for r in records), off


def test_the_check_is_off_where_the_marker_is_too_coarse_to_check_to_its_limit() -> None:
    """A quarter-size picture: the marker's home frames spread a good share of the 2 mm limit,
    so a check would trip on the finder's noise; it is left off, and picks go on."""
    coarse = (
        "camera:\n  intrinsics: {width_px: 320, height_px: 180, fx_px: 227.5, fy_px: 227.5, "
        "cx_px: 160.0, cy_px: 90.0}\nperception:\n  detector: colour\n"
    )

    async def main() -> tuple[bool, str, list[PickRecord]]:
        async with rig(config_from(SEED + coarse)) as r:
            summary = await r.session.harvest(2)
            return r.session.cycle.home_reference is None, r.session.state, summary.records

    off, state, records = clock.run(main(), realtime=False)
    assert off
    assert state == "idle"
    assert records
    assert all("home_check" not in r.phases_s for r in records)
