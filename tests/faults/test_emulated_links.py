"""The link faults on the emulated boards: the real serial code over pseudo-ttys, wall clock.

A pick starts; 150 ms into its approach (the arm moving fast) one board's link goes dead. The
plant's trace must show the pulses stopped within two control periods of the loss being
detectable, the session faulted with a link fault's kind and a record written, the vacuum safe;
once the link is back, ``reset`` and homing recover. Real time on a shared machine: the host's
side is allowed ``JITTER_S`` of scheduling delay on top (the board's watchdog needs none: the
plant splits its integration at the watchdog's deadline).
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass

import pytest

from harvestd.config import HarvestdConfig
from harvestd.drivers.sim.emulated import EmulatedRobot, open_emulated_robot
from harvestd.errors import Fault, FaultKind, HarvestdError
from harvestd.events import Event, PhaseEvent
from harvestd.planner import Sighting
from harvestd.session import PickSession
from tests.faults.by_hand import push_home_by_hand
from tests.hardware.emulated_rig import emulated_config, wait_for
from tests.pick.test_harvest import _approach_point

# Paced by the wall clock: run after the others, among themselves (`make pytest`).
pytestmark = pytest.mark.wallclock

JITTER_S = 0.02
INTO_APPROACH_S = 0.15
# The kinds a lost link may fault with, per board: a pulse-board call's, or the supervisor's
# transducer read; the counter's link failing, or its reading not coming in time.
LINK_KINDS = {
    "pulse": {FaultKind.LINK_LOST, FaultKind.CARRIAGE_LOST},
    "counter": {FaultKind.COUNTER_LOST, FaultKind.STALE_FEEDBACK},
}


async def _no_detection(frame: object) -> list[Sighting]:
    raise AssertionError("these picks are given their target; nothing detects")


def _detectable_s(config: HarvestdConfig, board: str, cut_s: float) -> float:
    """The latest moment the loss must have been seen. The pulse board's watchdog: its last
    frame (at most the cut) + ``watchdog_ms``. The counter board, mid-approach: the next
    control tick's read (within a period) may take at most the staleness bound,
    ``feedback_timeout_periods`` periods."""
    if board == "pulse":
        return cut_s + config.drivers.link.watchdog_ms / 1000.0
    period = config.control.period_s
    return cut_s + period + config.control.feedback_timeout_periods * period


async def _recover(robot: EmulatedRobot, session: PickSession) -> None:
    """Reset once the link is back (it reconnects with back-off), then home; as an operator
    would, start again if the link drops once more on its way back (its board's watchdog can
    trip while the link comes up on a loaded machine: the fault is right, the test is about
    recovering from it)."""
    loop = asyncio.get_running_loop()
    give_up = loop.time() + 10.0
    while True:
        try:
            await session.reset()
            if session.reference_lost is not None:
                push_home_by_hand(robot)
                await session.home(declare=True)
            else:
                await session.home()
            return
        except HarvestdError:
            if loop.time() > give_up:
                raise
            await asyncio.sleep(0.1)


@dataclass
class LinkCase:
    cut_s: float
    last_pulse_s: float
    vacuum_on: bool
    state: str
    kind: FaultKind | None  # of the fault that holds the session
    reason: str | None  # the same, for people
    fault_records: list[str | None]  # the kinds of the fault records
    raised: FaultKind
    recovered: str
    home_error_m: float


async def _lose_link_mid_approach(config: HarvestdConfig, board: str) -> LinkCase:
    loop = asyncio.get_running_loop()
    async with open_emulated_robot(config) as robot:
        world = robot.world
        events: list[Event] = []
        session = PickSession(config, robot, _no_detection, on_event=events.append)
        async with session:
            await session.home()
            before = len(session.records)
            pick = asyncio.create_task(session.pick_at(_approach_point()), name="test-pick")
            await wait_for(
                lambda: any(isinstance(e, PhaseEvent) and e.phase == "approach" for e in events),
                5.0,
                "it",
            )
            await asyncio.sleep(INTO_APPROACH_S)
            world.advance_to(loop.time())
            assert world.pan.pulse_hz != 0.0 or world.tilt.pulse_hz != 0.0, "not moving"
            cut = loop.time()
            world.faults.inject("link-loss", board=board)
            with pytest.raises(Fault) as info:
                await pick
            await asyncio.sleep(0.3)  # anything still to come (a second trip) comes now
            world.advance_to(loop.time())
            moving = [
                s.t_s for s in world.trace if s.t_s >= cut and (s.pan_pulse_hz or s.tilt_pulse_hz)
            ]
            records = list(session.records)[before:]
            case = LinkCase(
                cut_s=cut,
                last_pulse_s=max(moving, default=cut),
                vacuum_on=world.trace[-1].vacuum_on,
                state=session.state,
                kind=session.fault.kind if session.fault is not None else None,
                reason=session.fault_reason,
                fault_records=[r.fault_kind for r in records if r.outcome == "fault"],
                raised=info.value.kind,
                recovered="",
                home_error_m=math.inf,
            )
            world.faults.clear("link-loss")
            await _recover(robot, session)
            case.recovered = session.state
            mouth = world.tube_mouth_m()
            case.home_error_m = math.dist((mouth.x_m, mouth.y_m, mouth.z_m), world.home_mouth)
    return case


@pytest.mark.parametrize("board", ["pulse", "counter"])
async def test_a_link_lost_mid_approach_ends_safe_named_and_recoverable(board: str) -> None:
    config = emulated_config()
    period = config.control.period_s
    try:
        case = await _lose_link_mid_approach(config, board)
    finally:
        # The serial code opens ports in the loop's default executor: let its threads go.
        await asyncio.get_running_loop().shutdown_default_executor()
    detectable = _detectable_s(config, board, case.cut_s)
    slack = 0.0 if board == "pulse" else JITTER_S
    print(
        f"\n{board} board: last pulse {(case.last_pulse_s - case.cut_s) * 1e3:.1f} ms after the "
        f"loss, detectable by {(detectable - case.cut_s) * 1e3:.1f} ms; {case.reason}"
    )
    assert case.last_pulse_s <= detectable + 2 * period + slack
    assert not case.vacuum_on
    assert case.state == "faulted"
    assert case.kind in LINK_KINDS[board], case.reason
    # One fault, one record, and the record and the pick's error say what the state says.
    assert len(case.fault_records) == 1, case.fault_records
    assert case.fault_records == [case.kind]
    assert case.raised is case.kind
    assert case.recovered == "idle"
    assert case.home_error_m < 0.02
